#include "drivers/camera/v4l2_camera.h"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <thread>

#include "common/settings.h"
#include "drivers/camera/pixel_convert.h"
#include "common/error.h"

namespace nf::camera {

namespace {

int xioctl(int fd, unsigned long req, void* arg) {
  int r;
  do {
    r = ioctl(fd, req, arg);
  } while (r == -1 && errno == EINTR);
  return r;
}

std::string errno_text(int err) { return std::strerror(err); }

}  // namespace

V4l2Settings parse_v4l2_settings(const toml::table& t) {
  Settings r(t, "camera.v4l2");
  V4l2Settings s;
  s.device = r.string("device", s.device);
  if (s.device.empty()) r.refuse("device", "a device path such as \"/dev/video0\"");
  s.width = int(r.integer("width", s.width, 16, 8192));
  s.height = int(r.integer("height", s.height, 16, 8192));
  s.fps = r.number("fps", s.fps, 1, 500, "1/s");
  s.formats = r.string_array("formats", s.formats, {"RGB3", "YUYV", "MJPG"});
  s.output = r.choice("output", s.output, {"rgb", "green"});
  s.controls.exposure_us = r.optional_number("exposure_us", 1, 1e6);
  if (auto wb = r.optional_number("white_balance_k", 1000, 15000))
    s.controls.white_balance_k = int32_t(std::lround(*wb));
  if (auto g = r.optional_integer("gain", -100000, 100000)) s.controls.gain = int32_t(*g);
  s.readout_us = r.number("readout_us", s.readout_us, 0, 1e6, "us");
  s.buffers = int(r.integer("buffers", s.buffers, 2, 32));
  s.pool_frames = int(r.integer("pool_frames", s.pool_frames, 2, 256));
  s.gap_periods = int(r.integer("gap_periods", s.gap_periods, 2, 300));
  s.reconnect_interval_ms = int(r.integer("reconnect_interval_ms", s.reconnect_interval_ms, 50, 60000));
  r.finish();
  return s;
}

V4l2Camera::V4l2Camera(V4l2Settings s) : s_(std::move(s)) {
  open_and_configure();
  const PixelFormat f = s_.output == "rgb" ? PixelFormat::kRgb8 : PixelFormat::kMono8;
  pool_ = FramePool::create(size_t(s_.pool_frames),
                            size_t(s_.width) * size_t(s_.height) * bytes_per_pixel(f));
}

V4l2Camera::~V4l2Camera() {
  stop();
  close_device();
}

void V4l2Camera::open_and_configure() {
  const std::string who = "camera.v4l2.device = \"" + s_.device + "\"";
  fd_ = ::open(s_.device.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) throw Error(who + ": cannot open: " + errno_text(errno));
  try {
    v4l2_capability cap{};
    if (xioctl(fd_, VIDIOC_QUERYCAP, &cap) < 0)
      throw Error(who + ": not a V4L2 device (VIDIOC_QUERYCAP: " + errno_text(errno) + ")");
    const uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!(caps & V4L2_CAP_VIDEO_CAPTURE) || !(caps & V4L2_CAP_STREAMING))
      throw Error(who + ": not a streaming video capture device (" +
                  reinterpret_cast<const char*>(cap.card) + ")");

    // What the device offers: formats x sizes x intervals.
    std::vector<V4l2SizeOffer> offers;
    for (uint32_t i = 0;; ++i) {
      v4l2_fmtdesc fd{};
      fd.index = i;
      fd.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      if (xioctl(fd_, VIDIOC_ENUM_FMT, &fd) < 0) break;
      for (uint32_t j = 0;; ++j) {
        v4l2_frmsizeenum fs{};
        fs.index = j;
        fs.pixel_format = fd.pixelformat;
        if (xioctl(fd_, VIDIOC_ENUM_FRAMESIZES, &fs) < 0) break;
        V4l2SizeOffer o;
        o.fourcc = fd.pixelformat;
        uint32_t w = 0, h = 0;
        if (fs.type == V4L2_FRMSIZE_TYPE_DISCRETE) {
          o.min_width = o.max_width = w = fs.discrete.width;
          o.min_height = o.max_height = h = fs.discrete.height;
        } else {
          o.min_width = fs.stepwise.min_width;
          o.max_width = fs.stepwise.max_width;
          o.step_width = fs.stepwise.step_width;
          o.min_height = fs.stepwise.min_height;
          o.max_height = fs.stepwise.max_height;
          o.step_height = fs.stepwise.step_height;
          w = uint32_t(s_.width);
          h = uint32_t(s_.height);
        }
        for (uint32_t k = 0;; ++k) {
          v4l2_frmivalenum fi{};
          fi.index = k;
          fi.pixel_format = fd.pixelformat;
          fi.width = w;
          fi.height = h;
          if (xioctl(fd_, VIDIOC_ENUM_FRAMEINTERVALS, &fi) < 0) break;
          if (fi.type == V4L2_FRMIVAL_TYPE_DISCRETE) {
            if (fi.discrete.numerator > 0)
              o.fps.push_back(double(fi.discrete.denominator) / fi.discrete.numerator);
          } else {
            if (fi.stepwise.max.numerator > 0 && fi.stepwise.min.numerator > 0) {
              o.min_fps = double(fi.stepwise.max.denominator) / fi.stepwise.max.numerator;
              o.max_fps = double(fi.stepwise.min.denominator) / fi.stepwise.min.numerator;
            }
            break;
          }
        }
        offers.push_back(o);
        if (fs.type != V4L2_FRMSIZE_TYPE_DISCRETE) break;
      }
    }
    V4l2FormatRequest req{s_.width, s_.height, s_.fps, {}};
    for (const std::string& n : s_.formats) req.preference.push_back(fourcc_from_name(n));
    choice_ = choose_v4l2_format(offers, req, s_.device);

    v4l2_format fmt{};
    fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    fmt.fmt.pix.width = uint32_t(choice_.width);
    fmt.fmt.pix.height = uint32_t(choice_.height);
    fmt.fmt.pix.pixelformat = choice_.fourcc;
    fmt.fmt.pix.field = V4L2_FIELD_NONE;
    if (xioctl(fd_, VIDIOC_S_FMT, &fmt) < 0)
      throw Error(who + ": VIDIOC_S_FMT " + fourcc_name(choice_.fourcc) + ": " + errno_text(errno));
    if (fmt.fmt.pix.width != uint32_t(choice_.width) || fmt.fmt.pix.height != uint32_t(choice_.height) ||
        fmt.fmt.pix.pixelformat != choice_.fourcc)
      throw Error(who + ": asked for " + fourcc_name(choice_.fourcc) + " " +
                  std::to_string(choice_.width) + "x" + std::to_string(choice_.height) +
                  ", the driver set " + fourcc_name(fmt.fmt.pix.pixelformat) + " " +
                  std::to_string(fmt.fmt.pix.width) + "x" + std::to_string(fmt.fmt.pix.height));
    bytesperline_ = fmt.fmt.pix.bytesperline;

    v4l2_streamparm parm{};
    parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    parm.parm.capture.timeperframe.numerator = 1000;
    parm.parm.capture.timeperframe.denominator = uint32_t(std::lround(choice_.fps * 1000));
    if (xioctl(fd_, VIDIOC_S_PARM, &parm) < 0)
      throw Error(who + ": VIDIOC_S_PARM (frame rate " + std::to_string(choice_.fps) +
                  "): " + errno_text(errno));

    // Controls: query the ones the plan knows about, then apply the plan in order.
    std::vector<V4l2ControlInfo> infos;
    for (uint32_t id : {uint32_t(V4L2_CID_EXPOSURE_AUTO), uint32_t(V4L2_CID_EXPOSURE_ABSOLUTE),
                        uint32_t(V4L2_CID_EXPOSURE_AUTO_PRIORITY),
                        uint32_t(V4L2_CID_AUTO_WHITE_BALANCE),
                        uint32_t(V4L2_CID_WHITE_BALANCE_TEMPERATURE), uint32_t(V4L2_CID_AUTOGAIN),
                        uint32_t(V4L2_CID_GAIN)}) {
      v4l2_queryctrl q{};
      q.id = id;
      if (xioctl(fd_, VIDIOC_QUERYCTRL, &q) < 0) continue;
      V4l2ControlInfo c;
      c.id = id;
      c.minimum = q.minimum;
      c.maximum = q.maximum;
      c.step = q.step;
      c.default_value = q.default_value;
      c.disabled = (q.flags & V4L2_CTRL_FLAG_DISABLED) != 0;
      c.menu = q.type == V4L2_CTRL_TYPE_MENU;
      if (c.menu)
        for (int32_t m = q.minimum; m <= q.maximum; ++m) {
          v4l2_querymenu qm{};
          qm.id = id;
          qm.index = uint32_t(m);
          if (xioctl(fd_, VIDIOC_QUERYMENU, &qm) == 0) c.menu_items.push_back(m);
        }
      infos.push_back(c);
    }
    plan_ = plan_v4l2_controls(infos, s_.controls);
    for (const V4l2ControlSet& set : plan_.sets) {
      v4l2_control c{};
      c.id = set.id;
      c.value = set.value;
      if (xioctl(fd_, VIDIOC_S_CTRL, &c) < 0)
        throw Error(who + ": setting " + set.what + ": " + errno_text(errno));
    }
  } catch (...) {
    close_device();
    throw;
  }
}

void V4l2Camera::start_streaming() {
  const std::string who = "camera.v4l2.device = \"" + s_.device + "\"";
  v4l2_requestbuffers rb{};
  rb.count = uint32_t(s_.buffers);
  rb.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  rb.memory = V4L2_MEMORY_MMAP;
  if (xioctl(fd_, VIDIOC_REQBUFS, &rb) < 0 || rb.count < 2)
    throw Error(who + ": VIDIOC_REQBUFS (mmap): " + errno_text(errno));
  for (uint32_t i = 0; i < rb.count; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(fd_, VIDIOC_QUERYBUF, &b) < 0)
      throw Error(who + ": VIDIOC_QUERYBUF: " + errno_text(errno));
    void* p = mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, b.m.offset);
    if (p == MAP_FAILED) throw Error(who + ": mmap: " + errno_text(errno));
    maps_.push_back({p, b.length});
    if (xioctl(fd_, VIDIOC_QBUF, &b) < 0) throw Error(who + ": VIDIOC_QBUF: " + errno_text(errno));
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd_, VIDIOC_STREAMON, &type) < 0)
    throw Error(who + ": VIDIOC_STREAMON: " + errno_text(errno));
  streaming_ = true;
}

void V4l2Camera::stop_streaming() {
  if (fd_ >= 0 && streaming_) {
    int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    xioctl(fd_, VIDIOC_STREAMOFF, &type);
  }
  streaming_ = false;
  for (const Mapping& m : maps_) munmap(m.addr, m.length);
  maps_.clear();
  if (fd_ >= 0) {
    v4l2_requestbuffers rb{};
    rb.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    rb.memory = V4L2_MEMORY_MMAP;
    xioctl(fd_, VIDIOC_REQBUFS, &rb);  // count 0: free the buffers for the next start()
  }
}

void V4l2Camera::close_device() {
  stop_streaming();
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

void V4l2Camera::before_start() {
  if (fd_ < 0) open_and_configure();
  try {
    start_streaming();
  } catch (...) {
    close_device();
    throw;
  }
}

void V4l2Camera::handle(const v4l2_buffer& b, int64_t dequeue_ns) {
  FrameHandle h = acquire_or_drop();
  if (!h) return;
  Frame& f = *h;
  const PixelFormat fmt = s_.output == "rgb" ? PixelFormat::kRgb8 : PixelFormat::kMono8;
  f.frame_id = b.sequence;
  f.device_t_ns = int64_t(b.timestamp.tv_sec) * 1'000'000'000 + int64_t(b.timestamp.tv_usec) * 1000;
  f.host_t_ns = dequeue_ns;
  // Auto exposure (unknown value): assume the longest it can be, one frame period.
  const double exposure_us = plan_.exposure_us > 0 ? plan_.exposure_us : 1e6 / choice_.fps;
  f.exposure_us = plan_.exposure_us;
  f.gain_db = s_.controls.gain.value_or(0);
  f.mid_exposure_t_ns =
      v4l2_mid_exposure(b.flags, f.device_t_ns, dequeue_ns, exposure_us, s_.readout_us).mid_exposure_ns;
  h.shape(s_.width, s_.height, fmt);
  const auto* data = static_cast<const uint8_t*>(maps_[b.index].addr);
  const size_t n = b.bytesused;
  bool ok = false;
  if (choice_.fourcc == V4L2_PIX_FMT_YUYV) {
    ok = fmt == PixelFormat::kRgb8 ? yuyv_to_rgb(data, n, s_.width, s_.height, bytesperline_, f.image)
                                   : yuyv_to_green(data, n, s_.width, s_.height, bytesperline_, f.image);
  } else if (choice_.fourcc == V4L2_PIX_FMT_RGB24) {
    const size_t stride = std::max<size_t>(bytesperline_, size_t(s_.width) * 3);
    if (n >= stride * size_t(s_.height - 1) + size_t(s_.width) * 3) {
      const cv::Mat in(s_.height, s_.width, CV_8UC3, const_cast<uint8_t*>(data), stride);
      ok = fmt == PixelFormat::kRgb8 ? copy_into(in, f.image) : rgb_to_green(in, f.image);
    }
  } else if (choice_.fourcc == V4L2_PIX_FMT_MJPEG) {
    if (fmt == PixelFormat::kRgb8) {
      ok = mjpeg_to_rgb(data, n, f.image);
    } else {
      cv::Mat rgb(s_.height, s_.width, CV_8UC3);
      ok = mjpeg_to_rgb(data, n, rgb) && rgb_to_green(rgb, f.image);
    }
  }
  f.status = (b.flags & V4L2_BUF_FLAG_ERROR) ? FrameStatus::kIncomplete
             : ok                             ? FrameStatus::kOk
                                              : FrameStatus::kInvalid;
  if (f.status != FrameStatus::kOk) f.image = cv::Mat();
  deliver(std::move(h));
}

void V4l2Camera::run(std::stop_token st) {
  const int64_t gap_ns = int64_t(std::llround(s_.gap_periods * 1e9 / s_.fps));
  int64_t last_ns = monotonic_now_ns();
  int64_t next_attempt = 0;
  uint32_t last_seq = 0;
  bool have_seq = false;
  std::string last_failure;
  while (!st.stop_requested()) {
    if (fd_ < 0) {
      const int64_t now = monotonic_now_ns();
      if (now < next_attempt) {
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
        continue;
      }
      try {
        open_and_configure();
        start_streaming();
        counters_.reconnects.fetch_add(1, std::memory_order_relaxed);
        set_state(LinkState::kStreaming);
        last_ns = monotonic_now_ns();
        have_seq = false;
        last_failure.clear();
        emit(EventKind::kReconnected, last_ns, "camera.v4l2: reopened " + s_.device);
      } catch (const Error& e) {
        close_device();
        if (e.what() != last_failure) {
          last_failure = e.what();
          emit(EventKind::kError, monotonic_now_ns(), std::string("reconnect attempt failed: ") + e.what());
        }
        next_attempt = monotonic_now_ns() + int64_t(s_.reconnect_interval_ms) * 1'000'000;
      }
      continue;
    }
    pollfd p{fd_, POLLIN, 0};
    const int r = poll(&p, 1, 50);
    const int64_t now = monotonic_now_ns();
    std::string lost_why;
    if (r > 0 && (p.revents & (POLLERR | POLLHUP | POLLNVAL)) && !(p.revents & POLLIN)) {
      lost_why = "device error (poll)";
    } else if (r > 0) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      b.memory = V4L2_MEMORY_MMAP;
      if (xioctl(fd_, VIDIOC_DQBUF, &b) == 0) {
        if (have_seq && b.sequence > last_seq + 1)
          counters_.missing_frames.fetch_add(b.sequence - last_seq - 1, std::memory_order_relaxed);
        last_seq = b.sequence;
        have_seq = true;
        handle(b, now);
        last_ns = now;
        if (xioctl(fd_, VIDIOC_QBUF, &b) < 0) lost_why = "VIDIOC_QBUF: " + errno_text(errno);
      } else if (errno != EAGAIN) {
        lost_why = "VIDIOC_DQBUF: " + errno_text(errno);
      }
    }
    if (lost_why.empty() && now - last_ns > gap_ns)
      lost_why = "no frame for " + std::to_string((now - last_ns) / 1'000'000) + " ms";
    if (!lost_why.empty()) {
      counters_.disconnects.fetch_add(1, std::memory_order_relaxed);
      set_state(LinkState::kLost);
      emit(EventKind::kLost, now, "camera.v4l2: " + s_.device + " lost: " + lost_why);
      close_device();
      next_attempt = 0;
    }
  }
  if (fd_ >= 0 && streaming_) stop_streaming();
}

namespace {
std::unique_ptr<Camera> make_v4l2(const toml::table& t, const CameraDeps&) {
  return std::make_unique<V4l2Camera>(parse_v4l2_settings(t));
}
}  // namespace

}  // namespace nf::camera

NF_REGISTER_CAMERA(v4l2, &nf::camera::make_v4l2, &nf::camera::parse_v4l2_settings)
