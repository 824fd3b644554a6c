#include "daemon/runtime/recorder_file.h"

#include <utility>

namespace nf::rt {

namespace {

std::unique_ptr<RecorderFile> wrap(std::unique_ptr<session::StreamWriter> w) {
  auto file = std::make_unique<RecorderFile>();
  file->last_t_ns = w->last_force_t_ns();
  file->w = std::move(w);
  return file;
}

}  // namespace

std::unique_ptr<RecorderFile> RecorderFile::create(const std::filesystem::path& path, const nlohmann::json& meta,
                                                   const cv::Mat& first, int deflate) {
  return wrap(session::StreamWriter::create(path, meta, first, deflate));
}

std::unique_ptr<RecorderFile> RecorderFile::append(const std::filesystem::path& path, const cv::Mat& first) {
  return wrap(session::StreamWriter::append(path, first));
}

void RecorderFile::add_sample(const ForceSample& s) {
  if (s.t_ns <= last_t_ns) return;  // /forces/t_ns is strictly increasing
  if (!forces_started) {
    if (s.t_ns < first_lo_ns) {
      bracket = s;  // the newest sample before the window: pairing's coverage looks at it
      return;
    }
    forces_started = true;
    if (bracket) add_sample(*std::exchange(bracket, std::nullopt));
  }
  last_t_ns = s.t_ns;
  buf.push_back(s);
}

void RecorderFile::write_samples() {
  if (buf.empty()) return;
  w->append_forces(buf);
  buf.clear();
}

void RecorderFile::write_frame(const FrameResult& r, cv::Mat& image) {
  session::FrameRow row;
  row.t_ns = r.frame_t_ns;
  row.frame_id = int64_t(r.frame_id);
  row.pair_wrench = r.paired.mean.w;
  row.pair_n = r.paired.n_samples;
  row.covered = r.paired.covered;
  row.seq = int64_t(r.seq);
  row.publish_t_ns = r.publish_t_ns;
  for (int k = 0; k < 3; ++k) row.force[size_t(k)] = r.force[k];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) row.cov[size_t(3 * i + j)] = r.cov(i, j);  // row-major
  row.quality = r.quality;
  row.flags = int64_t(r.flags);
  w->append_frame(row, image);
}

}  // namespace nf::rt
