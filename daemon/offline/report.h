#pragma once
// The validation report: `nailforce report` and the end of a calibration run.
#include <filesystem>
#include <string>

#include "daemon/offline/pipeline.h"
#include "daemon/offline/resolution.h"

namespace nf::offline {

// The RMS table as printed on a terminal (and in report.md).
std::string rms_table(const Validation& v, const std::string& title);

// Writes DIR/{index.html, report.md, rms.json, fx.png, fy.png, fz.png, scatter.png}; with a
// calibration run's tick log (SESSION.ticks.csv, daemon/offline/tracking.h) also its force
// tracking: the table, tracking.json, tracking.png, tracking_zoom.png, setpoints.png. A tick
// log that cannot be read is reported in the report, not thrown.
// With a resolution study (daemon/offline/resolution.h) also its section: the table,
// resolution.json, resolution.png.
// Builds it in "DIR.tmp-<pid>" and renames it into place (replacing an older report).
void write_report(const std::filesystem::path& dir, const ModelFile& model, const Validation& v,
                  const std::string& session_path, const std::string& model_path,
                  const std::filesystem::path& tick_log = {}, const ResolutionStudy* resolution = nullptr);

}  // namespace nf::offline
