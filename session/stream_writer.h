#pragma once
// The streaming writer of session files: what the daemon's recorder writes while it
// records (docs/daemon.md "Recorded datasets", docs/session-format.md). The file is HDF5
// 1.10 in SWMR mode: a reader may open it while it grows, and a crash or power loss leaves
// it readable up to the last flush. One thread only. The schema is session/format.h.
//
// Order of writes (what a reader of a cut-off file relies on): within a frame the image
// first and /frames/t_ns last; /forces/t_ns before /forces/wrench and /events/t_ns before
// /events/json. The caller writes force samples before the frames they pair with. A write
// error leaves rows the disk may not have kept: cut_back_to_durable then cuts every
// dataset back to what the last flush made durable.
#include <array>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "common/error.h"
#include "common/force.h"
#include "common/h5.h"
#include "session/format.h"

namespace nf::session {

// create() on a name that exists: a recording never overwrites a file.
class FileExists : public Error {
 public:
  using Error::Error;
};

inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// One frame's rows besides its image: the pairing and prediction the daemon made of it.
struct FrameRow {
  int64_t t_ns{};                  // mid-exposure, host CLOCK_MONOTONIC. Unit: [ns]
  int64_t frame_id{};              // the device's frame counter
  std::array<double, 6> pair_wrench{};  // mean sensor wrench over the exposure window. Unit: [N], [N*m]
  int64_t pair_n{};                // samples in the window
  bool covered{};
  int64_t seq{}, publish_t_ns{};   // as published
  std::array<double, 3> force{kNaN, kNaN, kNaN};  // NaN without prediction. Unit: [N]
  std::array<double, 9> cov{kNaN, kNaN, kNaN, kNaN, kNaN, kNaN, kNaN, kNaN, kNaN};  // row-major 3x3. Unit: [N²]
  double quality = kNaN;
  int64_t flags{};                 // format::kRecorderFlags bits
};

// Rows per count (format::Rows).
struct RowCounts {
  uint64_t frames = 0, samples = 0, events = 0;
};

class StreamWriter {
 public:
  // A new file at PATH, which must not exist (FileExists otherwise; nf::Error with the
  // system's reason when it cannot be created: permission, read-only, no space). Frames
  // are FIRST's size and format; /frames/images is compressed with DEFLATE (0: none). On
  // any failure nothing is left at PATH.
  static std::unique_ptr<StreamWriter> create(const std::filesystem::path& path, const nlohmann::json& meta,
                                              const cv::Mat& first, int deflate);
  // An existing session (e.g. one a killed recorder left) reopened to add to it; its
  // frames must be FIRST's size and format. Datasets of one count left at different
  // lengths (a crash) are cut back to the rows all of them have.
  static std::unique_ptr<StreamWriter> append(const std::filesystem::path& path, const cv::Mat& first);
  ~StreamWriter();
  StreamWriter(const StreamWriter&) = delete;
  StreamWriter& operator=(const StreamWriter&) = delete;

  const std::string& path() const { return f_.path; }
  RowCounts rows() const { return rows_; }        // written
  RowCounts durable() const { return durable_; }  // made durable by the last flush (on opening: what the file had)
  // The newest force sample's time; INT64_MIN when there is none.
  int64_t last_force_t_ns() const { return last_force_t_ns_; }

  // Force samples, strictly increasing t_ns and newer than last_force_t_ns() (nf::Error
  // otherwise, nothing written).
  void append_forces(const std::vector<ForceSample>& samples);
  // IMAGE must have the file's frame size and format; it is made continuous in place.
  void append_frame(const FrameRow& row, cv::Mat& image);
  // An event row (events.h).
  void append_event(int64_t t_ns, std::string_view json);
  // H5Fflush, then fsync; throws nf::Error on failure.
  void flush();
  // After a failed write or flush: every dataset cut back to the durable rows, then
  // flushed. "" when that worked, else why not (readers then take the rows every dataset
  // has, session_h5.cpp).
  std::string cut_back_to_durable() noexcept;

 private:
  StreamWriter() = default;
  void open_all();  // ds_ from the file (append)

  h5::File f_;
  h5::Handle ds_[format::kDatasetCount];
  hid_t image_type_ = H5T_NATIVE_UINT8;
  h5::Handle event_type_;
  int rows_img_ = 0, cols_img_ = 0, channels_img_ = 0;
  RowCounts rows_, durable_;
  int64_t last_force_t_ns_ = std::numeric_limits<int64_t>::min();
  int64_t durable_last_force_t_ns_ = std::numeric_limits<int64_t>::min();
};

}  // namespace nf::session
