// Reading the import format (docs/session-format.md, "Import directory").
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include "session/csv.h"
#include "session/image_io.h"
#include "session/session.h"
#include "common/error.h"

namespace nf::session {

namespace {

std::filesystem::path frame_path(const std::filesystem::path& dir, size_t i) {
  char name[32];
  std::snprintf(name, sizeof name, "%06zu.png", i);
  return dir / "frames" / name;
}

class PngFrameStore final : public FrameStore {
 public:
  PngFrameStore(std::filesystem::path dir, size_t n, int w, int h, int type)
      : dir_(std::move(dir)), n_(n), w_(w), h_(h), type_(type) {}
  size_t size() const override { return n_; }
  cv::Mat read(size_t i) const override {
    if (i >= n_) throw Error(dir_.string() + ": frame " + std::to_string(i) + " out of range");
    const auto file = frame_path(dir_, i);
    cv::Mat m = read_png(file);
    if (m.cols != w_ || m.rows != h_ || m.type() != type_) {
      throw Error(file.string() + ": " + describe(m) + ", expected " + std::to_string(w_) + "x" +
                  std::to_string(h_) + " " + describe_format(type_) + " like " +
                  frame_path(dir_, 0).filename().string());
    }
    return m;
  }

 private:
  std::filesystem::path dir_;
  size_t n_;
  int w_, h_, type_;
};

}  // namespace

Session read_import_dir(const std::filesystem::path& dir, double max_force_n) {
  if (!std::filesystem::is_directory(dir)) throw Error(dir.string() + ": not a directory");
  Session s;
  s.source = dir;

  // meta.json: a JSON object, free-form.
  const auto meta_path = dir / "meta.json";
  {
    std::ifstream in(meta_path);
    if (!in) throw Error(meta_path.string() + ": missing (expected a JSON object of metadata)");
    std::stringstream ss;
    ss << in.rdbuf();
    try {
      s.meta = nlohmann::json::parse(ss.str());
    } catch (const nlohmann::json::parse_error& e) {
      throw Error(meta_path.string() + ": not valid JSON at byte " + std::to_string(e.byte) + ": " +
                  e.what());
    }
    if (!s.meta.is_object()) throw Error(meta_path.string() + ": expected a JSON object");
  }

  // frames.csv: frame numbers 0..N-1 in order, strictly increasing mid-exposure times.
  const CsvTable frames = read_csv(dir / "frames.csv", {"frame", "t_ns"});
  if (frames.rows.empty()) throw Error(frames.path + ": no frames");
  for (size_t r = 0; r < frames.rows.size(); ++r) {
    const int64_t f = frames.integer(r, 0, "frame numbers 0, 1, 2, ...");
    if (f != int64_t(r)) {
      frames.fail(r, 0, "frame " + std::to_string(f) + " where frame " + std::to_string(r) +
                            " was expected (frames are numbered from 0 without gaps)");
    }
    const int64_t t = frames.integer(r, 1, "integer nanoseconds");
    if (r > 0 && t <= s.frame_t_ns.back()) {
      frames.fail(r, 1, "t_ns " + std::to_string(t) + " is not after the previous frame's " +
                            std::to_string(s.frame_t_ns.back()) + " (expected strictly increasing)");
    }
    s.frame_t_ns.push_back(t);
  }

  // forces.csv: strictly increasing times, finite values.
  const CsvTable forces = read_csv(dir / "forces.csv", {"t_ns", "fx", "fy", "fz", "tx", "ty", "tz"});
  if (forces.rows.empty()) throw Error(forces.path + ": no force samples");
  s.forces.reserve(forces.rows.size());
  for (size_t r = 0; r < forces.rows.size(); ++r) {
    ForceSample fs;
    fs.t_ns = forces.integer(r, 0, "integer nanoseconds");
    if (r > 0 && fs.t_ns <= s.forces.back().t_ns) {
      forces.fail(r, 0, "t_ns " + std::to_string(fs.t_ns) + " is not after the previous sample's " +
                            std::to_string(s.forces.back().t_ns) + " (expected strictly increasing)");
    }
    for (size_t k = 0; k < 6; ++k) fs.w[k] = forces.number(r, k + 1, k < 3 ? "newtons" : "newton-metres");
    for (size_t k = 0; k < 3; ++k) {
      if (std::abs(fs.w[k]) > max_force_n) {
        char lim[32];
        std::snprintf(lim, sizeof lim, "%g", max_force_n);
        forces.fail(r, k + 1, "value '" + forces.rows[r][k + 1] + "' is outside the force sensor's range (|" +
                                  forces.header[k + 1] + "| <= " + lim +
                                  " N expected: a unit or export error?); --max-force raises the limit");
      }
    }
    s.forces.push_back(fs);
  }

  // Every frame file must exist; frame 0 sets the size and format the others must match.
  for (size_t i = 0; i < s.frame_t_ns.size(); ++i) {
    const auto p = frame_path(dir, i);
    if (!std::filesystem::exists(p)) {
      throw Error(p.string() + ": missing (frames.csv line " + std::to_string(frames.line[i]) +
                  " lists frame " + std::to_string(i) + ")");
    }
  }
  const cv::Mat first = read_png(frame_path(dir, 0));
  s.width = first.cols, s.height = first.rows, s.channels = first.channels();
  s.depth_bits = first.depth() == CV_16U ? 16 : 8;
  s.frames = std::make_shared<PngFrameStore>(dir, s.frame_t_ns.size(), first.cols, first.rows, first.type());

  // labels.csv (optional).
  const auto labels_path = dir / "labels.csv";
  if (std::filesystem::exists(labels_path)) {
    const CsvTable labels = read_csv(labels_path, {"frame", "subject", "direction"});
    for (size_t r = 0; r < labels.rows.size(); ++r) {
      Label l;
      l.frame = labels.integer(r, 0, "a frame number from frames.csv");
      if (l.frame < 0 || l.frame >= int64_t(s.frame_t_ns.size())) {
        labels.fail(r, 0, "frame " + std::to_string(l.frame) + " is not in frames.csv (0.." +
                              std::to_string(s.frame_t_ns.size() - 1) + ")");
      }
      l.subject = labels.rows[r][1];
      if (l.subject.empty()) labels.fail(r, 1, "empty subject");
      l.direction = labels.rows[r][2];
      if (std::find_if(std::begin(kDirections), std::end(kDirections),
                       [&](const char* d) { return l.direction == d; }) == std::end(kDirections)) {
        labels.fail(r, 2, "direction '" + l.direction + "' is not one of +fx -fx +fy -fy -fz zero");
      }
      s.labels.push_back(std::move(l));
    }
  }
  return s;
}

}  // namespace nf::session
