#pragma once
// The recorder thread: writes an HDF5 session file (docs/session-format.md base schema,
// plus the datasets docs/daemon.md lists: frame ids, pairing, predictions, events).
// The file is opened in SWMR mode (HDF5 1.10) and flushed at least every
// flush_interval_ms, so a crash or power loss leaves a file readable up to the last
// flush. It is the only thread that touches its file. A write or flush failure (disk
// full) ends the recording cleanly and is reported; the live pipeline is unaffected,
// because frames and samples reach the recorder only through drop-counting queues.
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "daemon/runtime/config.h"
#include "daemon/runtime/frame_result.h"
#include "daemon/runtime/spsc_ring.h"
#include "common/clock.h"

namespace nf::rt {

struct RecorderFile;  // recorder_file.h

struct RecordingInfo {
  bool active = false;
  std::string path;
  uint64_t frames = 0, samples = 0, events = 0;
  uint64_t dropped_frames = 0;   // frames the disk could not keep up with
  uint64_t dropped_samples = 0;  // force samples lost to a full ring
  int64_t started_t_ns = 0;
  // What the last flush (H5Fflush + fsync) made durable: a crash leaves at least this.
  uint64_t flushes = 0, flushed_frames = 0, flushed_samples = 0, flushed_events = 0;
  int64_t last_flush_t_ns = 0;
  // Frame copies the recorder holds (queued or spare, reused across recordings): the most
  // that were ever waiting for the disk at once, at most recorder.frame_queue.
  uint64_t buffers = 0, buffer_bytes = 0;
  std::string last_error;        // why the last recording ended early ("" when it did not)

  nlohmann::json to_json() const;
};

class Recorder {
 public:
  // Called on the recorder thread when a command completes: ok, or the error message.
  using Done = std::function<void(bool ok, const nlohmann::json& result)>;
  // Called on the recorder thread when a recording ends by itself (write failure).
  using Failed = std::function<void(const std::string& message)>;

  Recorder(Clock& clock, SpscRing<ForceSample>& forces, const RecorderConfig& cfg, Failed on_failure);
  ~Recorder();
  void start();
  void stop();  // ends a recording in progress (flushed and closed)

  // Any thread. The file is created at the first frame after start (it needs the frame
  // size); `done` is called then, or with an error if no frame comes within 2 s. The file
  // must not exist (error code "exists"): a recording never overwrites one. Its force rows
  // start at the first frame's pairing window, which may begin before the request: the
  // recorder keeps the last kHistoryNs of samples for that.
  // append: reopen an existing session file (e.g. one a killed daemon left, readable up to
  // its last flush) and add to its datasets; meta is then not rewritten.
  void request_start(const std::filesystem::path& file, nlohmann::json meta, Done done, bool append = false);
  void request_stop(Done done);

  bool recording() const { return recording_.load(std::memory_order_acquire); }
  // Estimator thread: a frame for the file (copied into a recycled buffer). Dropped and
  // counted when the queue is full; never waits.
  void offer_frame(const FrameResult& r, const cv::Mat& image);
  // Any thread: an event line for /events (e.g. tare, model load, client command).
  void event(int64_t t_ns, const nlohmann::json& e);

  RecordingInfo info() const;

  static constexpr int64_t kHistoryNs = 2'000'000'000;  // force samples kept while idle

  // Any thread (SIGHUP reload): flush_interval_ms now, deflate from the next recording.
  // session_dir and frame_queue are not taken from here.
  void set_tuning(int flush_interval_ms, int deflate);

 private:
  struct Item {
    FrameResult r;
    cv::Mat image;
  };
  struct Command {
    bool start = false;
    std::filesystem::path path;
    nlohmann::json meta;
    Done done;
    int64_t requested_ns = 0;
    bool append = false;
  };
  void run();
  void open_file(const Command& c, const Item& first);
  void close_file(const std::string& error);
  void drain_ring();  // the ring into history_, trimmed to kHistoryNs
  void write_pending();
  void flush_file();  // throws nf::Error on failure
  void recycle(std::deque<Item>& items);  // their images back to spare_ (mu_ held)

  Clock& clock_;
  SpscRing<ForceSample>& ring_;
  RecorderConfig cfg_;
  Failed on_failure_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> recording_{false};  // accepting frames (pending start or open)

  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Command> commands_;
  std::deque<Item> frames_;
  std::vector<cv::Mat> spare_;  // recycled frame buffers
  uint64_t buffers_ = 0;        // frame buffers allocated (queued + in writing + spare)
  uint64_t buffer_bytes_ = 0;   // bytes of one
  std::deque<std::pair<int64_t, std::string>> events_;
  RecordingInfo info_;

  // Recorder thread only.
  std::deque<ForceSample> history_;  // the newest samples, kHistoryNs of them
  std::unique_ptr<RecorderFile> file_;
  std::unique_ptr<Command> pending_start_;
  int64_t last_flush_ns_ = 0;
};

}  // namespace nf::rt
