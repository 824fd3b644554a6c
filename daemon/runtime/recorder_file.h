#pragma once
// The recorder's open session file (recorder.h): its datasets, how many rows each holds,
// and the writes that keep them consistent with one another. Recorder thread only.
//
// Order of writes (what a reader of a cut-off file relies on, docs/session-format.md):
// force samples before the frames they pair with; within a frame the image first and
// /frames/t_ns last; /forces/t_ns before /forces/wrench and /events/t_ns before
// /events/json. A write error cuts every dataset back to what the last flush made durable
// (cut_back_to_durable), so the file never holds a row the disk may not have kept.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "daemon/runtime/frame_result.h"
#include "common/error.h"
#include "common/force.h"
#include "common/h5.h"

namespace nf::rt {

// record_start on a name that exists: a recording never overwrites a file.
class FileExists : public Error {
 public:
  using Error::Error;
};

struct RecorderFile {
  h5::File f;
  h5::Handle images, frame_t, frame_id, forces_t, wrench, pair_w, pair_n, pair_cov, pred_seq, pred_pub, pred_f,
      pred_cov, pred_q, pred_flags, ev_t, ev_json;
  hid_t image_type = H5T_NATIVE_UINT8;
  h5::Handle ev_type;
  hsize_t n_frames = 0, n_samples = 0, n_events = 0;
  // What the last flush made durable (on opening: what the file already had).
  hsize_t durable_frames = 0, durable_samples = 0, durable_events = 0;
  uint64_t ring_drops_at_start = 0;
  int64_t last_t_ns = INT64_MIN;  // the newest force sample written
  // Force rows start at the first frame's pairing window (docs/daemon.md): samples before
  // first_lo_ns are held back, the newest of them kept as the window's left bracket.
  int64_t first_lo_ns = INT64_MIN;
  bool forces_started = false;
  std::optional<ForceSample> bracket;
  std::vector<int64_t> t_buf;
  std::vector<double> w_buf;

  // A new file at PATH, which must not exist (FileExists otherwise; nf::Error with the
  // system's reason when it cannot be created). On any failure nothing is left at PATH.
  static std::unique_ptr<RecorderFile> create(const std::filesystem::path& path, const nlohmann::json& meta,
                                              const cv::Mat& first, int deflate);
  // An existing session (e.g. one a killed daemon left) reopened to add to it.
  static std::unique_ptr<RecorderFile> append(const std::filesystem::path& path, const cv::Mat& first);

  // Samples are buffered by add_sample and written by write_samples.
  void add_sample(const ForceSample& s);
  void write_samples();
  void write_frame(const FrameResult& r, cv::Mat& image);
  void write_event(int64_t t_ns, const std::string& json);
  // H5Fflush, then fsync; throws nf::Error on failure.
  void flush();
  // After a failed write or flush: every dataset cut back to the durable rows, then
  // flushed. "" when that worked, else why not (the reader then takes the rows every
  // dataset has, session_h5.cpp).
  std::string cut_back_to_durable() noexcept;
};

}  // namespace nf::rt
