// The HDF5 session file (docs/session-format.md, "Session file").
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <mutex>
#include <utility>

#include "common/error.h"
#include "common/h5.h"
#include "session/format.h"
#include "session/session.h"
#include "session/session_file.h"

namespace nf::session {

namespace {

using format::kDatasets;

std::string slash(format::Id id) { return std::string("/") + kDatasets[id].path; }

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
    ds_ = h5::open_dataset(f_, kDatasets[format::kImages].path);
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
    write_root_attrs(f, s.source.string(), s.meta);
    h5::Handle frames = h5::create_group(f, "frames");
    write_frames_attrs(frames, s.width, s.height, s.channels, s.depth_bits);
    h5::write_vector(f, kDatasets[format::kFrameT].path, s.frame_t_ns);
    write_dataset_attrs(h5::open_dataset(f, kDatasets[format::kFrameT].path), format::kFrameT);
    const hsize_t n = s.frame_t_ns.size();
    const hsize_t h = hsize_t(s.height), w = hsize_t(s.width), c = hsize_t(s.channels);
    const hid_t type = native_type(format::Elem::pixel, s.depth_bits);
    h5::Handle images = h5::create_chunked(f, kDatasets[format::kImages].path, type, {0, h, w, c}, {1, h, w, c},
                                           format::kImportDeflate);
    write_dataset_attrs(images, format::kImages);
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
    h5::write_vector(f, kDatasets[format::kForceT].path, t);
    h5::write_matrix(f, kDatasets[format::kForceWrench].path, wr);
    write_dataset_attrs(h5::open_dataset(f, kDatasets[format::kForceWrench].path), format::kForceWrench);

    if (!s.labels.empty()) {
      h5::Handle labels = h5::create_group(f, format::kLabels);
      std::vector<int64_t> fr;
      std::vector<std::string> subj, dir;
      for (const auto& l : s.labels) fr.push_back(l.frame), subj.push_back(l.subject), dir.push_back(l.direction);
      h5::write_vector(f, format::kLabelFrame, fr);
      h5::write_vector(f, format::kLabelSubject, subj);
      h5::write_vector(f, format::kLabelDirection, dir);
    }
  }, h5::Build::on_disk);
}

Session read_session_h5(const std::filesystem::path& file) {
  std::unique_lock lock(h5_mutex());
  // Also a recording still being written, or left open by a recorder that was killed:
  // readable up to its last flush.
  h5::File f = open_session_file(file);
  const std::string p = file.string();
  check_format(f);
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
  s.frame_t_ns = h5::read_int_vector(f, kDatasets[format::kFrameT].path);
  size_t n_frames = s.frame_t_ns.size();
  {
    h5::Handle images = h5::open_dataset(f, kDatasets[format::kImages].path);
    const auto d = h5::dims(images);
    if (d.size() != 4 || d[1] != hsize_t(s.height) || d[2] != hsize_t(s.width) || d[3] != hsize_t(s.channels)) {
      throw Error(p + ": /frames/images has a shape that disagrees with the frame attributes (expected frames of " +
                  std::to_string(s.height) + "x" + std::to_string(s.width) + "x" + std::to_string(s.channels) + ")");
    }
    // A recording cut off (full disk, crash) can leave one dataset of a frame longer than
    // another: read the frames every per-frame dataset has, and say so.
    // The recorder's per-frame datasets besides these two (docs/daemon.md "Recorded
    // datasets") are counted when present; an import has only these two.
    std::vector<std::pair<std::string, size_t>> rows = {{slash(format::kFrameT), n_frames},
                                                        {slash(format::kImages), size_t(d[0])}};
    for (size_t i = 0; i < format::kDatasetCount; ++i) {
      const char* k = kDatasets[i].path;
      if (kDatasets[i].rows != format::Rows::frames || i == format::kFrameT || i == format::kImages) continue;
      if (h5::exists(f, k)) rows.emplace_back(slash(format::Id(i)), size_t(h5::dims(h5::open_dataset(f, k))[0]));
    }
    n_frames = common_prefix(p, "frames", rows, s.warnings);
    s.frame_t_ns.resize(n_frames);
  }
  for (size_t i = 1; i < s.frame_t_ns.size(); ++i) {
    if (s.frame_t_ns[i] <= s.frame_t_ns[i - 1]) {
      throw Error(p + ": /frames/t_ns[" + std::to_string(i) + "] = " + std::to_string(s.frame_t_ns[i]) +
                  " is not after the previous " + std::to_string(s.frame_t_ns[i - 1]));
    }
  }
  const auto t = h5::read_int_vector(f, kDatasets[format::kForceT].path);
  const Eigen::MatrixXd wr = h5::read_matrix(f, kDatasets[format::kForceWrench].path);
  if (wr.cols() != 6) {
    throw Error(p + ": /forces/wrench is " + std::to_string(wr.rows()) + "x" + std::to_string(wr.cols()) +
                ", expected " + std::to_string(t.size()) + "x6 to match /forces/t_ns");
  }
  const size_t n_samples =
      common_prefix(p, "force samples", {{slash(format::kForceT), t.size()}, {slash(format::kForceWrench), size_t(wr.rows())}},
                    s.warnings);
  s.forces.resize(n_samples);
  for (size_t i = 0; i < n_samples; ++i) {
    s.forces[i].t_ns = t[i];
    for (int k = 0; k < 6; ++k) s.forces[i].w[size_t(k)] = wr(Eigen::Index(i), k);
    if (i > 0 && t[i] <= t[i - 1]) {
      throw Error(p + ": /forces/t_ns[" + std::to_string(i) + "] is not after the previous sample");
    }
  }
  if (h5::exists(f, format::kLabels)) {
    const auto fr = h5::read_int_vector(f, format::kLabelFrame);
    const auto subj = h5::read_string_vector(f, format::kLabelSubject);
    const auto dir = h5::read_string_vector(f, format::kLabelDirection);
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
