// The daemon's configuration loader on arbitrary TOML text: a syntax error or any
// refused key or value must be an exception with a message, never a crash.
#include <string_view>

#include <toml++/toml.h>

#include "daemon/runtime/config.h"
#include "common/error.h"
#include "daemon/sim/rig_world.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  try {
    const toml::table t = toml::parse(text, std::string_view("fuzz.toml"));
    static const nf::drivers::SimWorldKind sim = nf::sim::rig_world_kind();  // as nailforced's main
    (void)nf::rt::parse_config(t, "fuzz.toml", sim);
  } catch (const toml::parse_error&) {
  } catch (const nf::Error&) {
  }
  return 0;
}
