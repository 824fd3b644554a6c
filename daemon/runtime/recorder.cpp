#include "daemon/runtime/recorder.h"

#include <pthread.h>
#include <unistd.h>

#include <algorithm>
#include <iterator>
#include <optional>

#include "daemon/runtime/log.h"
#include "daemon/runtime/recorder_file.h"
#include "common/error.h"
#include "session/stream_writer.h"

namespace nf::rt {

nlohmann::json RecordingInfo::to_json() const {
  return {{"active", active},           {"path", path},
          {"frames", frames},           {"samples", samples},
          {"events", events},           {"dropped_frames", dropped_frames},
          {"dropped_samples", dropped_samples}, {"flushes", flushes},
          {"flushed_frames", flushed_frames}, {"flushed_samples", flushed_samples},
          {"flushed_events", flushed_events}, {"last_flush_t_ns", last_flush_t_ns},
          {"buffers", buffers}, {"buffer_bytes", buffer_bytes},
          {"last_error", last_error}};
}

Recorder::Recorder(Clock& clock, SpscRing<ForceSample>& forces, const RecorderConfig& cfg, Failed on_failure)
    : clock_(clock), ring_(forces), cfg_(cfg), on_failure_(std::move(on_failure)) {}

Recorder::~Recorder() { stop(); }

void Recorder::start() {
  stop_ = false;
  thread_ = std::thread([this] { run(); });
  pthread_setname_np(thread_.native_handle(), "nf-recorder");
}

void Recorder::stop() {
  {
    std::lock_guard lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Recorder::set_tuning(int flush_interval_ms, int deflate) {
  std::lock_guard lock(mu_);
  cfg_.flush_interval_ms = flush_interval_ms;
  cfg_.deflate = deflate;
}

void Recorder::flush_file() {
  session::StreamWriter& f = *file_->w;
  f.flush();
  const int64_t now = clock_.now_ns();
  last_flush_ns_ = now;
  std::lock_guard lock(mu_);
  ++info_.flushes;
  info_.flushed_frames = f.durable().frames;
  info_.flushed_samples = f.durable().samples;
  info_.flushed_events = f.durable().events;
  info_.last_flush_t_ns = now;
}

void Recorder::request_start(const std::filesystem::path& file, nlohmann::json meta, Done done, bool append) {
  {
    std::lock_guard lock(mu_);
    commands_.push_back(Command{true, file, std::move(meta), std::move(done), clock_.now_ns(), append});
  }
  cv_.notify_all();
}

void Recorder::request_stop(Done done) {
  {
    std::lock_guard lock(mu_);
    commands_.push_back(Command{false, {}, {}, std::move(done), clock_.now_ns()});
  }
  cv_.notify_all();
}

void Recorder::offer_frame(const FrameResult& r, const cv::Mat& image) {
  if (!recording()) return;
  cv::Mat copy;
  {
    std::lock_guard lock(mu_);
    if (frames_.size() >= size_t(cfg_.frame_queue)) {
      ++info_.dropped_frames;
      return;
    }
    if (!spare_.empty()) {
      copy = std::move(spare_.back());
      spare_.pop_back();
    } else {
      ++buffers_;
    }
  }
  image.copyTo(copy);  // into a recycled buffer: no allocation once the pool has its size
  {
    std::lock_guard lock(mu_);
    buffer_bytes_ = copy.total() * copy.elemSize();
    if (frames_.size() >= size_t(cfg_.frame_queue)) {  // filled up meanwhile
      ++info_.dropped_frames;
      spare_.push_back(std::move(copy));
      return;
    }
    frames_.push_back(Item{r, std::move(copy)});
  }
  cv_.notify_all();
}

void Recorder::recycle(std::deque<Item>& items) {
  // Caller holds mu_.
  for (Item& it : items)
    if (!it.image.empty()) spare_.push_back(std::move(it.image));
  items.clear();
}

void Recorder::event(int64_t t_ns, const nlohmann::json& e) {
  if (!recording()) return;
  {
    std::lock_guard lock(mu_);
    events_.emplace_back(t_ns, e.dump());
  }
  cv_.notify_all();
}

RecordingInfo Recorder::info() const {
  std::lock_guard lock(mu_);
  RecordingInfo i = info_;
  i.buffers = buffers_;
  i.buffer_bytes = buffers_ * buffer_bytes_;
  i.dropped_samples = file_ ? ring_.drops() - file_->ring_drops_at_start : info_.dropped_samples;
  return i;
}

void Recorder::open_file(const Command& c, const Item& first) {
  int deflate = 0;
  {
    std::lock_guard lock(mu_);
    deflate = cfg_.deflate;
  }
  std::unique_ptr<RecorderFile> file =
      c.append ? RecorderFile::append(c.path, first.image) : RecorderFile::create(c.path, c.meta, first.image, deflate);
  // docs/daemon.md: each recorded frame's window is in the file. The force rows start at
  // the first frame's window (from history_: it may begin before the request).
  file->first_lo_ns = first.r.frame_t_ns - std::max<int64_t>(0, first.r.half_window_ns);
  file->ring_drops_at_start = ring_.drops();
  {
    std::lock_guard lock(mu_);  // info() reads file_ on the main thread (TSan, issue 9)
    file_ = std::move(file);
  }
  last_flush_ns_ = clock_.now_ns();
}

void Recorder::close_file(const std::string& error) {
  if (!file_) return;
  std::string err = error;
  if (err.empty()) {
    try {
      write_pending();
      flush_file();
    } catch (const Error& e) {
      err = e.what();
    }
  }
  if (!err.empty()) {
    // What was written since the last flush may not be on the disk (a full disk keeps
    // some rows and not others): the file goes back to what that flush made durable.
    session::StreamWriter& f = *file_->w;
    const uint64_t frames = f.rows().frames, samples = f.rows().samples;
    const std::string why = f.cut_back_to_durable();
    if (why.empty())
      NF_LOG_WARN("recorder: %s cut back to its last flush: %llu of %llu frames, %llu of %llu force samples",
                  f.path().c_str(), (unsigned long long)f.durable().frames, (unsigned long long)frames,
                  (unsigned long long)f.durable().samples, (unsigned long long)samples);
    else
      NF_LOG_ERR("recorder: %s: %s (readers take the rows every dataset has)", f.path().c_str(), why.c_str());
  }
  std::lock_guard lock(mu_);
  if (!err.empty()) {
    info_.frames = file_->w->rows().frames;
    info_.samples = file_->w->rows().samples;
    info_.events = file_->w->rows().events;
  }
  info_.dropped_samples = ring_.drops() - file_->ring_drops_at_start;
  info_.active = false;
  info_.last_error = err;
  file_.reset();  // closes every handle, then the file
  recording_ = false;
  recycle(frames_);
  events_.clear();
}

void Recorder::drain_ring() {
  ForceSample s;
  while (ring_.pop(s)) history_.push_back(s);
  while (!history_.empty() && history_.front().t_ns < history_.back().t_ns - kHistoryNs) history_.pop_front();
}

void Recorder::write_pending() {
  RecorderFile& f = *file_;
  // The frames offered so far first, then every sample in the ring: a frame is offered
  // after the estimator saw the samples covering its window, and the control thread puts
  // each sample in this ring before the estimator's, so those samples are in the ring
  // (or history_) now. Written forces first, so every recorded frame's window is in the
  // file when the frame is (a crash between the two leaves samples without their frames,
  // never frames without their samples).
  std::deque<Item> items;
  std::deque<std::pair<int64_t, std::string>> events;
  {
    std::lock_guard lock(mu_);
    items.swap(frames_);
    events.swap(events_);
  }
  // Should a write throw (disk full), the buffers still go back to the pool.
  struct Recycle {
    Recorder& r;
    std::deque<Item>& items;
    ~Recycle() {
      std::lock_guard lock(r.mu_);
      r.recycle(items);
    }
  } recycle_on_exit{*this, items};
  drain_ring();
  auto from = history_.end();  // the samples newer than the file's newest
  while (from != history_.begin() && std::prev(from)->t_ns > f.last_t_ns) --from;
  for (auto it = from; it != history_.end(); ++it) f.add_sample(*it);
  f.write_samples();
  for (Item& it : items) f.write_frame(it.r, it.image);
  for (auto& [t, json] : events) f.write_event(t, json);
  std::lock_guard lock(mu_);
  info_.frames = f.w->rows().frames;
  info_.samples = f.w->rows().samples;
  info_.events = f.w->rows().events;
}

void Recorder::run() {
  for (;;) {
    std::deque<Command> cmds;
    {
      std::unique_lock lock(mu_);
      cv_.wait_for(lock, std::chrono::milliseconds(20),
                   [&] { return stop_ || !commands_.empty() || frames_.size() >= 8; });
      cmds.swap(commands_);
      if (stop_ && cmds.empty()) break;
    }
    for (Command& c : cmds) {
      if (c.start) {
        if (file_ || pending_start_) {
          c.done(false, {{"code", "busy"}, {"message", "already recording to " + info().path}});
          continue;
        }
        pending_start_ = std::make_unique<Command>(std::move(c));
        recording_ = true;
      } else {
        if (pending_start_) {
          pending_start_->done(false, {{"code", "failed"}, {"message", "recording stopped before it began"}});
          pending_start_.reset();
          recording_ = false;
          c.done(true, info().to_json());
          continue;
        }
        if (!file_) {
          c.done(false, {{"code", "not_recording"}, {"message", "no recording in progress"}});
          continue;
        }
        const std::string path = file_->w->path();
        close_file("");
        RecordingInfo i = info();
        NF_LOG_INFO("recorder: stopped %s (%llu frames, %llu samples)", path.c_str(),
                    (unsigned long long)i.frames, (unsigned long long)i.samples);
        if (i.last_error.empty()) c.done(true, i.to_json());
        else c.done(false, {{"code", "io_error"}, {"message", i.last_error}});
      }
    }
    if (pending_start_) {
      std::optional<Item> first;
      {
        std::lock_guard lock(mu_);
        if (!frames_.empty()) first = Item{frames_.front().r, frames_.front().image};
      }
      if (first) {
        try {
          drain_ring();
          open_file(*pending_start_, *first);
          {
            std::lock_guard lock(mu_);
            info_ = RecordingInfo{};
            const session::StreamWriter& w = *file_->w;
            info_.frames = w.rows().frames;
            info_.samples = w.rows().samples;
            info_.events = w.rows().events;
            info_.flushed_frames = w.durable().frames;
            info_.flushed_samples = w.durable().samples;
            info_.flushed_events = w.durable().events;
            info_.active = true;
            info_.path = w.path();
            info_.started_t_ns = clock_.now_ns();
          }
          NF_LOG_INFO("recorder: recording to %s", file_->w->path().c_str());
          pending_start_->done(true, info().to_json());
        } catch (const Error& e) {
          // StreamWriter::create leaves nothing behind, and never touches a file it did
          // not create (FileExists).
          {
            std::lock_guard lock(mu_);
            file_.reset();
          }
          recording_ = false;
          NF_LOG_ERR("recorder: %s", e.what());
          {
            std::lock_guard lock(mu_);
            recycle(frames_);
            events_.clear();
            info_.last_error = e.what();
          }
          const bool exists = dynamic_cast<const FileExists*>(&e) != nullptr;
          pending_start_->done(false, {{"code", exists ? "exists" : "io_error"}, {"message", e.what()}});
        }
        pending_start_.reset();
      } else if (clock_.now_ns() - pending_start_->requested_ns > 2'000'000'000) {
        pending_start_->done(false, {{"code", "failed"}, {"message", "no camera frames within 2 s"}});
        pending_start_.reset();
        recording_ = false;
      }
    }
    if (file_) {
      try {
        write_pending();
        int64_t interval_ns = 0;
        {
          std::lock_guard lock(mu_);
          interval_ns = int64_t(cfg_.flush_interval_ms) * 1'000'000;
        }
        if (clock_.now_ns() - last_flush_ns_ >= interval_ns) flush_file();
      } catch (const Error& e) {
        const std::string msg = e.what();
        NF_LOG_ERR("recorder: recording stopped: %s", msg.c_str());
        close_file(msg);
        if (on_failure_) on_failure_(msg);
      }
    } else {
      drain_ring();  // kept: the next recording's first frame may need them
    }
  }
  if (file_) close_file("");
}

}  // namespace nf::rt
