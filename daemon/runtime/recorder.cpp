#include "daemon/runtime/recorder.h"

#include <pthread.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "daemon/runtime/log.h"
#include "common/error.h"
#include "common/h5.h"
#include "estimator/model_file.h"
#include "nailforce/version.h"

namespace nf::rt {

namespace {
constexpr size_t kEventBytes = 1024;  // fixed-length event strings (SWMR has no VL writes)
}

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

struct Recorder::File {
  h5::File f;
  h5::Handle images, frame_t, frame_id, forces_t, wrench, pair_w, pair_n, pair_cov, pred_seq,
      pred_pub, pred_f, pred_cov, pred_q, pred_flags, ev_t, ev_json;
  hid_t image_type = H5T_NATIVE_UINT8;
  h5::Handle ev_type;
  hsize_t n_frames = 0, n_samples = 0, n_events = 0;
  uint64_t ring_drops_at_start = 0;
  int64_t last_t_ns = INT64_MIN;
  std::vector<int64_t> t_buf;
  std::vector<double> w_buf;
};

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
  File& f = *file_;
  if (H5Fflush(f.f, H5F_SCOPE_GLOBAL) < 0) throw Error(f.f.path + ": flush failed (disk full?)");
  // H5Fflush hands the data to the kernel; fsync makes it survive a power loss too.
  void* handle = nullptr;
  if (H5Fget_vfd_handle(f.f, H5P_DEFAULT, &handle) >= 0 && handle != nullptr && fsync(*static_cast<int*>(handle)) != 0)
    throw Error(f.f.path + ": fsync failed: " + std::strerror(errno));
  const int64_t now = clock_.now_ns();
  last_flush_ns_ = now;
  std::lock_guard lock(mu_);
  ++info_.flushes;
  info_.flushed_frames = f.n_frames;
  info_.flushed_samples = f.n_samples;
  info_.flushed_events = f.n_events;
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

void Recorder::open_file(const Command& c, const cv::Mat& first) {
  auto file = std::make_unique<File>();
  const std::string p = c.path.string();
  file->f = h5::File::create(c.path);
  h5::File& f = file->f;
  h5::set_attr(f, "format", std::string("nailforce-session"));
  h5::set_attr(f, "format_version", int64_t{1});
  h5::set_attr(f, "software_version", std::string(NF_VERSION));
  h5::set_attr(f, "created_utc", utc_timestamp());
  h5::set_attr(f, "source", std::string("nailforced"));
  h5::set_attr(f, "meta_json", c.meta.dump());
  h5::set_attr(f, "force_frame",
               std::string("docs/force-frame.md: +fx lateral toward image right, +fy toward "
                           "the fingertip, +fz normal pressing (fz >= 0)"));
  h5::set_attr(f, "clock", std::string("CLOCK_MONOTONIC"));
  h5::set_attr(f, "recorder_flags",
               std::string("predictions/flags bits: 1 frame_ok, 2 covered, 4 model, 8 registered, "
                           "16 in_range, 32 residual_ok, 64 usable"));

  const int ch = first.channels();
  const int bits = first.depth() == CV_16U ? 16 : 8;
  file->image_type = bits == 16 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
  h5::Handle frames = h5::create_group(f, "frames");
  h5::set_attr(frames, "width", int64_t{first.cols});
  h5::set_attr(frames, "height", int64_t{first.rows});
  h5::set_attr(frames, "channels", int64_t{ch});
  h5::set_attr(frames, "bit_depth", int64_t{bits});
  h5::set_attr(frames, "channel_order", std::string(ch == 3 ? "RGB" : "gray"));
  const hsize_t H = hsize_t(first.rows), W = hsize_t(first.cols), C = hsize_t(ch);
  int deflate = 0;
  {
    std::lock_guard lock(mu_);
    deflate = cfg_.deflate;
  }
  file->images = h5::create_chunked(frames, "images", file->image_type, {0, H, W, C}, {1, H, W, C}, deflate);
  h5::set_attr(file->images, "dims", std::string("frame, row, column, channel"));
  file->frame_t = h5::create_chunked(frames, "t_ns", H5T_NATIVE_INT64, {0}, {256}, 0);
  h5::set_attr(file->frame_t, "units", std::string("ns"));
  h5::set_attr(file->frame_t, "meaning", std::string("mid-exposure time, host CLOCK_MONOTONIC"));
  file->frame_id = h5::create_chunked(frames, "frame_id", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle forces = h5::create_group(f, "forces");
  file->forces_t = h5::create_chunked(forces, "t_ns", H5T_NATIVE_INT64, {0}, {4096}, 0);
  file->wrench = h5::create_chunked(forces, "wrench", H5T_NATIVE_DOUBLE, {0, 6}, {4096, 6}, 0);
  h5::set_attr(file->wrench, "columns", std::string("fx,fy,fz,tx,ty,tz"));
  h5::set_attr(file->wrench, "units", std::string("N,N,N,N*m,N*m,N*m"));

  h5::Handle pairing = h5::create_group(f, "pairing");
  file->pair_w = h5::create_chunked(pairing, "wrench", H5T_NATIVE_DOUBLE, {0, 6}, {256, 6}, 0);
  file->pair_n = h5::create_chunked(pairing, "n_samples", H5T_NATIVE_INT64, {0}, {256}, 0);
  file->pair_cov = h5::create_chunked(pairing, "covered", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle pred = h5::create_group(f, "predictions");
  file->pred_seq = h5::create_chunked(pred, "seq", H5T_NATIVE_INT64, {0}, {256}, 0);
  file->pred_pub = h5::create_chunked(pred, "publish_t_ns", H5T_NATIVE_INT64, {0}, {256}, 0);
  file->pred_f = h5::create_chunked(pred, "force", H5T_NATIVE_DOUBLE, {0, 3}, {256, 3}, 0);
  file->pred_cov = h5::create_chunked(pred, "cov", H5T_NATIVE_DOUBLE, {0, 9}, {256, 9}, 0);
  file->pred_q = h5::create_chunked(pred, "quality", H5T_NATIVE_DOUBLE, {0}, {256}, 0);
  file->pred_flags = h5::create_chunked(pred, "flags", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle ev = h5::create_group(f, "events");
  file->ev_t = h5::create_chunked(ev, "t_ns", H5T_NATIVE_INT64, {0}, {64}, 0);
  file->ev_type = h5::Handle(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(file->ev_type, kEventBytes);
  H5Tset_strpad(file->ev_type, H5T_STR_NULLPAD);
  H5Tset_cset(file->ev_type, H5T_CSET_UTF8);
  file->ev_json = h5::create_chunked(ev, "json", file->ev_type, {0}, {64}, 0);

  if (H5Fstart_swmr_write(f) < 0) throw Error(p + ": cannot switch to SWMR writing");
  file->ring_drops_at_start = ring_.drops();
  {
    std::lock_guard lock(mu_);  // info() reads file_ on the main thread (TSan, issue 9)
    file_ = std::move(file);
  }
  last_flush_ns_ = clock_.now_ns();
}

void Recorder::open_append(const Command& c, const cv::Mat& first) {
  auto file = std::make_unique<File>();
  const std::string p = c.path.string();
  if (!std::filesystem::exists(c.path)) throw Error(p + ": no such session to append to");
  h5::Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  H5Pset_libver_bounds(fapl, H5F_LIBVER_V110, H5F_LIBVER_LATEST);
  // A writer killed while recording leaves the superblock marked open for SWMR writing;
  // clear the mark as `h5clear -s` does (the file is consistent up to its last flush).
  hbool_t clear = 1;
  H5Pset(fapl, "clear_status_flags", &clear);
  const hid_t id = H5Fopen(p.c_str(), H5F_ACC_RDWR, fapl);
  if (id < 0) throw Error(p + ": cannot reopen the session for appending");
  file->f = h5::File{h5::Handle(id, H5Fclose), p};
  h5::File& f = file->f;
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != "nailforce-session")
    throw Error(p + ": not a nailforce session file");
  file->images = h5::open_dataset(f, "frames/images");
  const auto d = h5::dims(file->images);
  if (d.size() != 4 || d[1] != hsize_t(first.rows) || d[2] != hsize_t(first.cols) || d[3] != hsize_t(first.channels()))
    throw Error(p + ": its frames are not the camera's size and format now: cannot append");
  {
    h5::Handle t(H5Dget_type(file->images), H5Tclose);
    file->image_type = H5Tget_size(t) == 2 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
    if ((first.depth() == CV_16U) != (H5Tget_size(t) == 2)) throw Error(p + ": bit depth differs: cannot append");
  }
  file->frame_t = h5::open_dataset(f, "frames/t_ns");
  file->frame_id = h5::open_dataset(f, "frames/frame_id");
  file->forces_t = h5::open_dataset(f, "forces/t_ns");
  file->wrench = h5::open_dataset(f, "forces/wrench");
  file->pair_w = h5::open_dataset(f, "pairing/wrench");
  file->pair_n = h5::open_dataset(f, "pairing/n_samples");
  file->pair_cov = h5::open_dataset(f, "pairing/covered");
  file->pred_seq = h5::open_dataset(f, "predictions/seq");
  file->pred_pub = h5::open_dataset(f, "predictions/publish_t_ns");
  file->pred_f = h5::open_dataset(f, "predictions/force");
  file->pred_cov = h5::open_dataset(f, "predictions/cov");
  file->pred_q = h5::open_dataset(f, "predictions/quality");
  file->pred_flags = h5::open_dataset(f, "predictions/flags");
  file->ev_t = h5::open_dataset(f, "events/t_ns");
  file->ev_json = h5::open_dataset(f, "events/json");
  file->ev_type = h5::Handle(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(file->ev_type, kEventBytes);
  H5Tset_strpad(file->ev_type, H5T_STR_NULLPAD);
  H5Tset_cset(file->ev_type, H5T_CSET_UTF8);
  // A crash can leave datasets of one group at different lengths: continue after the
  // shortest (frames/t_ns is written last, so a frame with a time is whole).
  file->n_frames = h5::dims(file->frame_t)[0];
  file->n_samples = std::min(h5::dims(file->forces_t)[0], h5::dims(file->wrench)[0]);
  file->n_events = std::min(h5::dims(file->ev_t)[0], h5::dims(file->ev_json)[0]);
  if (file->n_samples > 0) h5::read_rows(file->forces_t, H5T_NATIVE_INT64, file->n_samples - 1, 1, &file->last_t_ns);
  if (H5Fstart_swmr_write(f) < 0) throw Error(p + ": cannot switch to SWMR writing");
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
  std::lock_guard lock(mu_);
  info_.dropped_samples = ring_.drops() - file_->ring_drops_at_start;
  info_.active = false;
  info_.last_error = err;
  file_.reset();  // closes every handle, then the file
  recording_ = false;
  recycle(frames_);
  events_.clear();
}

void Recorder::write_pending() {
  File& f = *file_;
  // The frames offered so far first, then every sample in the ring: a frame is offered
  // after the estimator saw the samples covering its window, and the control thread puts
  // each sample in this ring before the estimator's, so those samples are in the ring
  // now. Written forces first, so every recorded frame's window is in the file when the
  // frame is (a crash between the two leaves samples without their frames, never frames
  // without their samples).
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
  f.t_buf.clear();
  f.w_buf.clear();
  ForceSample s;
  while (ring_.pop(s)) {
    if (s.t_ns <= f.last_t_ns) continue;  // /forces/t_ns is strictly increasing
    f.last_t_ns = s.t_ns;
    f.t_buf.push_back(s.t_ns);
    f.w_buf.insert(f.w_buf.end(), s.w.begin(), s.w.end());
  }
  if (!f.t_buf.empty()) {
    const hsize_t n = f.t_buf.size();
    h5::write_rows(f.forces_t, H5T_NATIVE_INT64, f.n_samples, n, f.t_buf.data());
    h5::write_rows(f.wrench, H5T_NATIVE_DOUBLE, f.n_samples, n, f.w_buf.data());
    f.n_samples += n;
  }
  for (Item& it : items) {
    const FrameResult& r = it.r;
    if (!it.image.isContinuous()) it.image = it.image.clone();
    const hsize_t i = f.n_frames;
    h5::write_rows(f.images, f.image_type, i, 1, it.image.data);
    const int64_t id = int64_t(r.frame_id), seq = int64_t(r.seq), pub = r.publish_t_ns,
                  n = r.paired.n_samples, cov = r.paired.covered ? 1 : 0, flags = r.flags;
    h5::write_rows(f.frame_id, H5T_NATIVE_INT64, i, 1, &id);
    h5::write_rows(f.pair_w, H5T_NATIVE_DOUBLE, i, 1, r.paired.mean.w.data());
    h5::write_rows(f.pair_n, H5T_NATIVE_INT64, i, 1, &n);
    h5::write_rows(f.pair_cov, H5T_NATIVE_INT64, i, 1, &cov);
    h5::write_rows(f.pred_seq, H5T_NATIVE_INT64, i, 1, &seq);
    h5::write_rows(f.pred_pub, H5T_NATIVE_INT64, i, 1, &pub);
    h5::write_rows(f.pred_f, H5T_NATIVE_DOUBLE, i, 1, r.force.data());
    Eigen::Matrix<double, 3, 3, Eigen::RowMajor> c = r.cov;
    h5::write_rows(f.pred_cov, H5T_NATIVE_DOUBLE, i, 1, c.data());
    h5::write_rows(f.pred_q, H5T_NATIVE_DOUBLE, i, 1, &r.quality);
    h5::write_rows(f.pred_flags, H5T_NATIVE_INT64, i, 1, &flags);
    // t_ns last: a reader that sees the time sees the frame.
    h5::write_rows(f.frame_t, H5T_NATIVE_INT64, i, 1, &r.frame_t_ns);
    ++f.n_frames;
  }
  for (auto& [t, json] : events) {
    char buf[kEventBytes] = {};
    std::memcpy(buf, json.data(), std::min(json.size(), kEventBytes - 1));
    h5::write_rows(f.ev_t, H5T_NATIVE_INT64, f.n_events, 1, &t);
    h5::write_rows(f.ev_json, f.ev_type, f.n_events, 1, buf);
    ++f.n_events;
  }
  std::lock_guard lock(mu_);
  info_.frames = f.n_frames;
  info_.samples = f.n_samples;
  info_.events = f.n_events;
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
        ring_.clear();  // the file starts with samples from now on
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
        const std::string path = file_->f.path;
        close_file("");
        RecordingInfo i = info();
        NF_LOG_INFO("recorder: stopped %s (%llu frames, %llu samples)", path.c_str(),
                    (unsigned long long)i.frames, (unsigned long long)i.samples);
        if (i.last_error.empty()) c.done(true, i.to_json());
        else c.done(false, {{"code", "io_error"}, {"message", i.last_error}});
      }
    }
    if (pending_start_) {
      cv::Mat first;
      {
        std::lock_guard lock(mu_);
        if (!frames_.empty()) first = frames_.front().image;
      }
      if (!first.empty()) {
        try {
          if (pending_start_->append) open_append(*pending_start_, first);
          else open_file(*pending_start_, first);
          {
            std::lock_guard lock(mu_);
            info_ = RecordingInfo{};
            info_.frames = file_->n_frames;
            info_.samples = file_->n_samples;
            info_.events = file_->n_events;
            info_.active = true;
            info_.path = file_->f.path;
            info_.started_t_ns = clock_.now_ns();
          }
          NF_LOG_INFO("recorder: recording to %s", file_->f.path.c_str());
          pending_start_->done(true, info().to_json());
        } catch (const Error& e) {
          {
            std::lock_guard lock(mu_);
            file_.reset();
          }
          recording_ = false;
          std::error_code ec;
          if (!pending_start_->append) std::filesystem::remove(pending_start_->path, ec);
          NF_LOG_ERR("recorder: %s", e.what());
          {
            std::lock_guard lock(mu_);
            recycle(frames_);
            events_.clear();
            info_.last_error = e.what();
          }
          pending_start_->done(false, {{"code", "io_error"}, {"message", e.what()}});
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
      ForceSample s;
      while (ring_.pop(s)) {
      }
    }
  }
  if (file_) close_file("");
}

}  // namespace nf::rt
