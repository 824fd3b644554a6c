#pragma once
// The validation report: `nailforce report` and the end of a calibration run.
#include <filesystem>
#include <string>

#include "daemon/offline/pipeline.h"
#include "daemon/offline/resolution.h"

namespace nf::offline {

// Refuses (nf::Error) a DIR write_report would refuse; for checking before the long work.
void check_report_dir(const std::filesystem::path& dir);

// The RMS table as printed on a terminal (and in report.md).
std::string rms_table(const Validation& v, const std::string& title);

// Writes DIR/{index.html, report.md, rms.json, fx.png, fy.png, fz.png, scatter.png}; with a
// calibration run's tick log (SESSION.ticks.csv, daemon/offline/tracking.h) also its force
// tracking: the table, tracking.json, tracking.png, tracking_zoom.png, setpoints.png. A tick
// log that cannot be read is reported in the report, not thrown.
// With a resolution study (daemon/offline/resolution.h) also its section: the table,
// resolution.json, resolution.png.
// Builds it in "DIR.tmp-<pid>" and swaps it into place. DIR must be new, empty, or hold only
// an earlier report (its marker file ".nailforce-report" and the report's own files); any
// other DIR is refused (nf::Error naming it and why) and nothing in it is deleted. An
// interrupted or failed write leaves DIR as it was and no temporary.
void write_report(const std::filesystem::path& dir, const ModelFile& model, const Validation& v,
                  const std::string& session_path, const std::string& model_path,
                  const std::filesystem::path& tick_log = {}, const ResolutionStudy* resolution = nullptr);

}  // namespace nf::offline
