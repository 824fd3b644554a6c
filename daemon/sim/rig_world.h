#pragma once
// The sim rig as the daemon's simulated world (drivers/sim_world.h): the [sim] table's
// scripted profile (sim_rig.h), switched to the haptic plant's force during a calibration run
// (plant_contact.h), pressing the phantom finger. daemon/runtime/main.cpp hands it to the
// daemon; nothing in daemon/runtime includes this folder (scripts/layers.txt).
#include <cstdint>
#include <memory>

#include "daemon/sim/sim_rig.h"
#include "drivers/sim_world.h"

namespace nf::sim {

// What a [sim] table builds (parse_rig_settings; the script starts at the daemon's start).
drivers::SimWorldKind rig_world_kind();

// The world of settings s whose force outside a calibration run is `script` (null: zero).
std::unique_ptr<drivers::SimWorld> make_rig_world(const RigSettings& s, std::shared_ptr<const ContactForce> script);

}  // namespace nf::sim
