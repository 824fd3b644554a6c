// Reading a calibration run's session file back: its calib_setpoint events (the resume
// count, the fit frames' hold windows), and the probe child's check of a file to resume.
#include <cstring>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/runtime/calibration_run.h"
#include "common/error.h"
#include "common/h5.h"

namespace nf::rt {

namespace fs = std::filesystem;

namespace {

// Read-only, also when the writer was killed (the file is then still marked open for
// SWMR writing).
h5::File open_session_read(const fs::path& path) {
  if (!fs::exists(path)) throw Error(path.string() + ": no such file");
  hid_t id = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (id < 0) id = H5Fopen(path.c_str(), H5F_ACC_RDONLY | H5F_ACC_SWMR_READ, H5P_DEFAULT);
  if (id < 0) throw Error(path.string() + ": cannot open HDF5 file");
  return h5::File{h5::Handle(id, H5Fclose), path.string()};
}

}  // namespace

namespace calib {

std::vector<HoldWindow> read_hold_windows(const fs::path& path) {
  std::vector<HoldWindow> out;
  h5::File f = open_session_read(path);
  if (!h5::exists(f, "events")) return out;
  h5::Handle ds = h5::open_dataset(f, "events/json");
  const auto d = h5::dims(ds);
  if (d.empty() || d.front() == 0) return out;
  h5::Handle ft(H5Dget_type(ds), H5Tclose);
  const size_t sz = H5Tget_size(ft);
  const size_t rows = size_t(d.front());
  std::vector<char> buf(rows * sz + 1, 0);
  h5::Handle mt(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(mt, sz);
  H5Tset_strpad(mt, H5T_STR_NULLPAD);
  H5Tset_cset(mt, H5Tget_cset(ft));
  if (H5Dread(ds, mt, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data()) < 0)
    throw Error(path.string() + ": cannot read /events/json");
  for (size_t i = 0; i < rows; ++i) {
    std::string s(buf.data() + i * sz, strnlen(buf.data() + i * sz, sz));
    auto j = nlohmann::json::parse(s, nullptr, false);
    if (j.is_discarded() || j.value("event", "") != "calib_setpoint") continue;
    HoldWindow w;
    const std::string ph = j.value("phase", "");
    w.phase = ph == "validation" ? CalPhase::validation : CalPhase::calibration;
    w.index = j.value("index", 0);
    w.start_ns = j.value("hold_start_t_ns", int64_t{0});
    w.end_ns = j.value("hold_end_t_ns", int64_t{0});
    out.push_back(w);
  }
  return out;
}

}  // namespace calib

void read_calibration_session(const std::filesystem::path& path) {
  {
    // What the recorder's append (recorder.cpp open_append) reads before it writes.
    h5::File f = open_session_read(path);
    if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != "nailforce-session")
      throw Error(path.string() + ": not a nailforce session file");
    for (const char* d : {"frames/images", "frames/t_ns", "frames/frame_id", "forces/t_ns", "forces/wrench",
                          "pairing/wrench", "pairing/n_samples", "pairing/covered", "predictions/seq",
                          "predictions/publish_t_ns", "predictions/force", "predictions/cov", "predictions/quality",
                          "predictions/flags", "events/t_ns", "events/json"})
      (void)h5::dims(h5::open_dataset(f, d));
  }
  (void)calib::read_hold_windows(path);
}

}  // namespace nf::rt
