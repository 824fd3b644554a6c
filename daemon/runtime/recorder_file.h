#pragma once
// The recorder's open session file (recorder.h): the session format's streaming writer
// (session/stream_writer.h, which owns the file, its datasets, the order of writes and the
// cut back to the last flush) plus the recorder's rules for what goes in: force rows start
// at the first frame's pairing window, and a FrameResult becomes a frame row. Recorder
// thread only.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "common/force.h"
#include "daemon/runtime/frame_result.h"
#include "session/stream_writer.h"

namespace nf::rt {

using session::FileExists;

struct RecorderFile {
  std::unique_ptr<session::StreamWriter> w;
  uint64_t ring_drops_at_start = 0;
  int64_t last_t_ns = INT64_MIN;  // the newest force sample written or buffered
  // Force rows start at the first frame's pairing window (docs/daemon.md): samples before
  // first_lo_ns are held back, the newest of them kept as the window's left bracket.
  int64_t first_lo_ns = INT64_MIN;
  bool forces_started = false;
  std::optional<ForceSample> bracket;
  std::vector<ForceSample> buf;

  // StreamWriter::create / append (FileExists when PATH exists; nothing left at PATH on a
  // failed create).
  static std::unique_ptr<RecorderFile> create(const std::filesystem::path& path, const nlohmann::json& meta,
                                              const cv::Mat& first, int deflate);
  static std::unique_ptr<RecorderFile> append(const std::filesystem::path& path, const cv::Mat& first);

  // Samples are buffered by add_sample and written by write_samples.
  void add_sample(const ForceSample& s);
  void write_samples();
  void write_frame(const FrameResult& r, cv::Mat& image);
  void write_event(int64_t t_ns, const std::string& json) { w->append_event(t_ns, json); }
};

}  // namespace nf::rt
