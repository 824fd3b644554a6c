// The HDF5 session file (docs/session-format.md, "Session file").
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <mutex>
#include <utility>

#include "session/session.h"
#include "common/error.h"
#include "common/h5.h"
#include "common/time.h"
#include "nailforce/version.h"

namespace nf::session {

namespace {

constexpr const char* kFormat = "nailforce-session";
constexpr int64_t kFormatVersion = 1;

// HDF5's serial library is not thread-safe: every call through a frame store is serialised.
// Recursive: copying an HDF5 session (`nailforce import S.h5 -o T.h5`) reads its frames
// while the write holds the lock.
std::recursive_mutex& h5_mutex() {
  static std::recursive_mutex m;
  return m;
}

class H5FrameStore final : public FrameStore {
 public:
  // n: the frames the session has (read_session_h5), never more than /frames/images has.
  H5FrameStore(h5::File f, size_t n, int w, int h, int c, int bits)
      : f_(std::move(f)), n_(n), w_(w), h_(h), c_(c), bits_(bits) {
    ds_ = h5::open_dataset(f_, "frames/images");
  }
  size_t size() const override { return n_; }
  cv::Mat read(size_t i) const override {
    if (i >= n_) throw Error(f_.path + ": frame " + std::to_string(i) + " out of range");
    cv::Mat m(h_, w_, CV_MAKETYPE(bits_ == 16 ? CV_16U : CV_8U, c_));
    std::lock_guard lock(h5_mutex());
    h5::read_rows(ds_, bits_ == 16 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8, i, 1, m.data);
    return m;
  }

 private:
  h5::File f_;
  h5::Handle ds_;
  size_t n_ = 0;
  int w_, h_, c_, bits_;
};

// The recorder's per-frame datasets besides /frames/t_ns and /frames/images (docs/daemon.md
// "Recorded datasets"); a file without them (an import) has only those two.
constexpr const char* kPerFrame[] = {"frames/frame_id",   "pairing/wrench",          "pairing/n_samples",
                                     "pairing/covered",   "predictions/seq",         "predictions/publish_t_ns",
                                     "predictions/force", "predictions/cov",         "predictions/quality",
                                     "predictions/flags"};

// The rows every dataset of a group has; a warning naming the file and every count when
// they differ (what a recording cut off by a full disk or a crash leaves).
size_t common_prefix(const std::string& file, const char* what, const std::vector<std::pair<std::string, size_t>>& rows,
                     std::vector<std::string>& warnings) {
  size_t n = rows.front().second;
  for (const auto& r : rows) n = std::min(n, r.second);
  bool differ = false;
  for (const auto& r : rows) differ |= r.second != n;
  if (!differ) return n;
  std::string w = file + ": a cut-off recording: its datasets disagree on how many " + what + " it has (";
  for (size_t i = 0; i < rows.size(); ++i) {
    if (rows[i].second == n && rows[i].first != rows.front().first) continue;
    w += (w.back() == '(' ? "" : ", ") + rows[i].first + " " + std::to_string(rows[i].second);
  }
  w += "); reading the first " + std::to_string(n) + ", which all of them have";
  warnings.push_back(w);
  return n;
}

}  // namespace

void write_session_h5(const Session& s, const std::filesystem::path& file, const Progress& progress) {
  if (!s.frames || s.frames->size() != s.frame_t_ns.size()) {
    throw Error("write_session_h5: session has no frames or a frame count mismatch");
  }
  // HDF5's serial library is not thread-safe: the whole write holds the lock. The temporary
  // is removed on errors (after abandon(): a full disk) and on SIGINT/SIGTERM.
  std::lock_guard lock(h5_mutex());
  h5::write_atomically(file, [&](h5::File& f) {
    h5::set_attr(f, "format", std::string(kFormat));
    h5::set_attr(f, "format_version", kFormatVersion);
    h5::set_attr(f, "software_version", std::string(NF_VERSION));
    h5::set_attr(f, "created_utc", utc_timestamp());
    h5::set_attr(f, "source", s.source.string());
    h5::set_attr(f, "meta_json", s.meta.dump());
    h5::set_attr(f, "force_frame",
                 std::string("docs/force-frame.md: +fx lateral toward image right, +fy toward "
                             "the fingertip, +fz normal pressing (fz >= 0)"));
    h5::set_attr(f, "clock", std::string("CLOCK_MONOTONIC"));

    h5::Handle frames = h5::create_group(f, "frames");
    h5::set_attr(frames, "width", int64_t{s.width});
    h5::set_attr(frames, "height", int64_t{s.height});
    h5::set_attr(frames, "channels", int64_t{s.channels});
    h5::set_attr(frames, "bit_depth", int64_t{s.depth_bits});
    h5::set_attr(frames, "channel_order", std::string(s.channels == 3 ? "RGB" : "gray"));
    h5::write_vector(frames, "t_ns", s.frame_t_ns);
    {
      h5::Handle t = h5::open_dataset(frames, "t_ns");
      h5::set_attr(t, "units", std::string("ns"));
      h5::set_attr(t, "meaning", std::string("mid-exposure time, host CLOCK_MONOTONIC"));
    }
    const hsize_t n = s.frame_t_ns.size();
    const hsize_t h = hsize_t(s.height), w = hsize_t(s.width), c = hsize_t(s.channels);
    const hid_t type = s.depth_bits == 16 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
    h5::Handle images = h5::create_chunked(frames, "images", type, {0, h, w, c}, {1, h, w, c}, 3);
    h5::set_attr(images, "dims", std::string("frame, row, column, channel"));
    for (hsize_t i = 0; i < n; ++i) {
      cv::Mat m = s.frames->read(i);
      if (!m.isContinuous()) m = m.clone();
      h5::write_rows(images, type, i, 1, m.data);
      if (progress) progress(i + 1, n);
    }

    h5::Handle forces = h5::create_group(f, "forces");
    std::vector<int64_t> t(s.forces.size());
    Eigen::MatrixXd wr(s.forces.size(), 6);
    for (size_t i = 0; i < s.forces.size(); ++i) {
      t[i] = s.forces[i].t_ns;
      for (int k = 0; k < 6; ++k) wr(Eigen::Index(i), k) = s.forces[i].w[size_t(k)];
    }
    h5::write_vector(forces, "t_ns", t);
    h5::write_matrix(forces, "wrench", wr);
    h5::Handle wd = h5::open_dataset(forces, "wrench");
    h5::set_attr(wd, "columns", std::string("fx,fy,fz,tx,ty,tz"));
    h5::set_attr(wd, "units", std::string("N,N,N,N*m,N*m,N*m"));

    if (!s.labels.empty()) {
      h5::Handle labels = h5::create_group(f, "labels");
      std::vector<int64_t> fr;
      std::vector<std::string> subj, dir;
      for (const auto& l : s.labels) fr.push_back(l.frame), subj.push_back(l.subject), dir.push_back(l.direction);
      h5::write_vector(labels, "frame", fr);
      h5::write_vector(labels, "subject", subj);
      h5::write_vector(labels, "direction", dir);
    }
  }, h5::Build::on_disk);
}

Session read_session_h5(const std::filesystem::path& file) {
  std::unique_lock lock(h5_mutex());
  h5::File f = h5::File::open_read(file);
  const std::string p = file.string();
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != kFormat) {
    throw Error(p + ": not a nailforce session file (attribute 'format' is not '" + kFormat + "')");
  }
  const int64_t version = h5::get_attr_int(f, "format_version");
  if (version != kFormatVersion) {
    throw Error(p + ": session format_version " + std::to_string(version) + "; this build reads " +
                std::to_string(kFormatVersion));
  }
  Session s;
  s.source = file;
  try {
    s.meta = nlohmann::json::parse(h5::get_attr_string(f, "meta_json"));
  } catch (const nlohmann::json::exception& e) {
    throw Error(p + ": attribute 'meta_json' is not JSON: " + e.what());
  }
  h5::Handle frames = h5::open_group(f, "frames");
  s.width = int(h5::get_attr_int(frames, "width"));
  s.height = int(h5::get_attr_int(frames, "height"));
  s.channels = int(h5::get_attr_int(frames, "channels"));
  s.depth_bits = int(h5::get_attr_int(frames, "bit_depth"));
  if (s.width <= 0 || s.height <= 0 || (s.channels != 1 && s.channels != 3) ||
      (s.depth_bits != 8 && s.depth_bits != 16)) {
    throw Error(p + ": /frames attributes describe " + std::to_string(s.width) + "x" +
                std::to_string(s.height) + "x" + std::to_string(s.channels) + " at " +
                std::to_string(s.depth_bits) + " bits; expected positive sizes, 1 or 3 channels, 8 or 16 bits");
  }
  s.frame_t_ns = h5::read_int_vector(frames, "t_ns");
  size_t n_frames = s.frame_t_ns.size();
  {
    h5::Handle images = h5::open_dataset(frames, "images");
    const auto d = h5::dims(images);
    if (d.size() != 4 || d[1] != hsize_t(s.height) || d[2] != hsize_t(s.width) || d[3] != hsize_t(s.channels)) {
      throw Error(p + ": /frames/images has a shape that disagrees with the frame attributes (expected frames of " +
                  std::to_string(s.height) + "x" + std::to_string(s.width) + "x" + std::to_string(s.channels) + ")");
    }
    // A recording cut off (full disk, crash) can leave one dataset of a frame longer than
    // another: read the frames every per-frame dataset has, and say so.
    std::vector<std::pair<std::string, size_t>> rows = {{"/frames/t_ns", n_frames}, {"/frames/images", size_t(d[0])}};
    for (const char* k : kPerFrame)
      if (h5::exists(f, k)) rows.emplace_back(std::string("/") + k, size_t(h5::dims(h5::open_dataset(f, k))[0]));
    n_frames = common_prefix(p, "frames", rows, s.warnings);
    s.frame_t_ns.resize(n_frames);
  }
  for (size_t i = 1; i < s.frame_t_ns.size(); ++i) {
    if (s.frame_t_ns[i] <= s.frame_t_ns[i - 1]) {
      throw Error(p + ": /frames/t_ns[" + std::to_string(i) + "] = " + std::to_string(s.frame_t_ns[i]) +
                  " is not after the previous " + std::to_string(s.frame_t_ns[i - 1]));
    }
  }
  h5::Handle forces = h5::open_group(f, "forces");
  const auto t = h5::read_int_vector(forces, "t_ns");
  const Eigen::MatrixXd wr = h5::read_matrix(forces, "wrench");
  if (wr.cols() != 6) {
    throw Error(p + ": /forces/wrench is " + std::to_string(wr.rows()) + "x" + std::to_string(wr.cols()) +
                ", expected " + std::to_string(t.size()) + "x6 to match /forces/t_ns");
  }
  const size_t n_samples =
      common_prefix(p, "force samples", {{"/forces/t_ns", t.size()}, {"/forces/wrench", size_t(wr.rows())}}, s.warnings);
  s.forces.resize(n_samples);
  for (size_t i = 0; i < n_samples; ++i) {
    s.forces[i].t_ns = t[i];
    for (int k = 0; k < 6; ++k) s.forces[i].w[size_t(k)] = wr(Eigen::Index(i), k);
    if (i > 0 && t[i] <= t[i - 1]) {
      throw Error(p + ": /forces/t_ns[" + std::to_string(i) + "] is not after the previous sample");
    }
  }
  if (h5::exists(f, "labels")) {
    h5::Handle labels = h5::open_group(f, "labels");
    const auto fr = h5::read_int_vector(labels, "frame");
    const auto subj = h5::read_string_vector(labels, "subject");
    const auto dir = h5::read_string_vector(labels, "direction");
    if (subj.size() != fr.size() || dir.size() != fr.size()) {
      throw Error(p + ": /labels datasets have different lengths");
    }
    for (size_t i = 0; i < fr.size(); ++i) s.labels.push_back({fr[i], subj[i], dir[i]});
  }
  lock.unlock();
  s.frames = std::make_shared<H5FrameStore>(std::move(f), n_frames, s.width, s.height, s.channels, s.depth_bits);
  for (const std::string& w : s.warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
  return s;
}

}  // namespace nf::session
