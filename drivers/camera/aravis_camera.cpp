// Over 500 lines on purpose: one backend against one C API (Aravis/GLib). Device open,
// feature negotiation, the stream callback and its GLib main-context lifecycle share the
// same handles and locking; split, each part would need the others' private state.
#include "drivers/camera/aravis_camera.h"

#include <arpa/inet.h>
#include <arv.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <thread>

#include "common/settings.h"
#include "drivers/camera/pixel_convert.h"
#include "common/error.h"

namespace nf::camera {

namespace {

constexpr const char* kPrefix = "camera.aravis";
constexpr int64_t kPollUs = 50'000;              // stream pop timeout: stop/loss latency
constexpr int64_t kFirstFrameGraceNs = 2'000'000'000;

enum class Conv : uint8_t { kCopy, kDemosaic, kBayerGreen, kRgbGreen };

struct FormatInfo {
  const char* name;
  ArvPixelFormat arv;
  bool bayer;
  BayerPattern pattern;
  PixelFormat native;  // what "native" delivers
};

constexpr FormatInfo kFormats[] = {
    {"Mono8", ARV_PIXEL_FORMAT_MONO_8, false, BayerPattern::kRG, PixelFormat::kMono8},
    {"Mono16", ARV_PIXEL_FORMAT_MONO_16, false, BayerPattern::kRG, PixelFormat::kMono16},
    {"RGB8", ARV_PIXEL_FORMAT_RGB_8_PACKED, false, BayerPattern::kRG, PixelFormat::kRgb8},
    {"BayerRG8", ARV_PIXEL_FORMAT_BAYER_RG_8, true, BayerPattern::kRG, PixelFormat::kRgb8},
    {"BayerGR8", ARV_PIXEL_FORMAT_BAYER_GR_8, true, BayerPattern::kGR, PixelFormat::kRgb8},
    {"BayerGB8", ARV_PIXEL_FORMAT_BAYER_GB_8, true, BayerPattern::kGB, PixelFormat::kRgb8},
    {"BayerBG8", ARV_PIXEL_FORMAT_BAYER_BG_8, true, BayerPattern::kBG, PixelFormat::kRgb8},
};

const FormatInfo& format_info(const std::string& name) {
  for (const FormatInfo& f : kFormats)
    if (name == f.name) return f;
  return kFormats[0];
}

// Takes the message out of a GError (and frees it).
std::string take(GError*& e) {
  std::string m = e != nullptr && e->message != nullptr ? e->message : "unknown error";
  g_clear_error(&e);
  return m;
}

bool is_ipv4(const std::string& s) {
  in_addr a{};
  return inet_pton(AF_INET, s.c_str(), &a) == 1;
}

bool is_loopback(const std::string& s) { return s.rfind("127.", 0) == 0; }

struct Plan {
  Conv conv{};
  PixelFormat out{};
  bool half{};  // output is half size (Bayer green plane)
};

Plan plan_for(const AravisSettings& s) {
  const FormatInfo& f = format_info(s.pixel_format);
  if (s.output == "green") {
    if (f.bayer) return {Conv::kBayerGreen, PixelFormat::kMono8, true};
    if (f.native == PixelFormat::kRgb8) return {Conv::kRgbGreen, PixelFormat::kMono8, false};
    return {Conv::kCopy, PixelFormat::kMono8, false};  // Mono8
  }
  if (f.bayer) return {Conv::kDemosaic, PixelFormat::kRgb8, false};
  return {Conv::kCopy, f.native, false};
}

}  // namespace

AravisSettings parse_aravis_settings(const toml::table& t) {
  Settings r(t, kPrefix);
  AravisSettings s;
  s.address = r.string("address", "");
  s.interface_address = r.string("interface_address", "");
  s.device_id = r.string("device_id", "");
  if (s.address.empty() == s.device_id.empty())
    r.refuse(s.address.empty() ? "address" : "device_id",
           "exactly one of address (GigE IPv4) or device_id (Aravis id or serial)");
  if (!s.address.empty() && !is_ipv4(s.address)) r.refuse("address", "an IPv4 address");
  if (!s.interface_address.empty() && !is_ipv4(s.interface_address))
    r.refuse("interface_address", "an IPv4 address of a local interface");
  if (!s.address.empty() && s.interface_address.empty()) {
    if (!is_loopback(s.address))
      r.refuse("interface_address",
             "the IPv4 address of the local interface facing the camera (needed with address)");
    s.interface_address = "127.0.0.1";
  }
  s.fps = r.number("fps", s.fps, 1, 500, "1/s");
  s.exposure_us = r.number("exposure_us", s.exposure_us, 1, 1e6, "us");
  s.gain_db = r.number("gain_db", s.gain_db, 0, 48, "dB");
  s.white_balance = r.numbers("white_balance", 3, 0.1, 10);
  s.roi = r.int_array("roi", 4, 0, 16384);
  if (!s.roi.empty() && (s.roi[2] < 16 || s.roi[3] < 16))
    r.refuse("roi", "[x, y, width, height] with width and height >= 16 px");
  s.pixel_format = r.choice("pixel_format", s.pixel_format,
                            {"Mono8", "Mono16", "RGB8", "BayerRG8", "BayerGR8", "BayerGB8",
                             "BayerBG8"});
  s.output = r.choice("output", s.output, {"native", "rgb", "green"});
  const FormatInfo& f = format_info(s.pixel_format);
  if (s.output == "rgb" && f.native != PixelFormat::kRgb8)
    r.refuse("output", "\"native\" or \"green\" for a " + s.pixel_format + " camera");
  if (s.output == "green" && s.pixel_format == "Mono16")
    r.refuse("output", "\"native\" for a Mono16 camera");
  s.buffers = int(r.integer("buffers", s.buffers, 2, 64));
  s.pool_frames = int(r.integer("pool_frames", s.pool_frames, 2, 256));
  s.packet_size = int(r.integer("packet_size", s.packet_size, 0, 16384));
  if (s.packet_size != 0 && s.packet_size < 576) r.refuse("packet_size", "0 (negotiate) or 576..16384 B");
  s.packet_resend = r.boolean("packet_resend", s.packet_resend);
  s.socket_buffer_bytes = r.integer("socket_buffer_bytes", s.socket_buffer_bytes, 0, 1 << 28);
  if (s.socket_buffer_bytes != 0 && s.socket_buffer_bytes < 65536)
    r.refuse("socket_buffer_bytes", "0 (auto) or 65536..268435456 B");
  s.packet_timeout_ms = int(r.integer("packet_timeout_ms", s.packet_timeout_ms, 1, 1000));
  s.frame_retention_ms = int(r.integer("frame_retention_ms", s.frame_retention_ms, 10, 10000));
  s.gap_periods = int(r.integer("gap_periods", s.gap_periods, 2, 300));
  s.reconnect_interval_ms =
      int(r.integer("reconnect_interval_ms", s.reconnect_interval_ms, 50, 60000));
  s.timestamp_latch =
      r.choice("timestamp_latch", s.timestamp_latch, {"exposure_start", "exposure_end"});
  s.transfer_latency_us = r.number("transfer_latency_us", s.transfer_latency_us, 0, 1e6, "us");
  r.finish();
  return s;
}

struct AravisCamera::Device {
  ArvCamera* cam{};
  ArvStream* stream{};
  gulong lost_handler{};
  std::atomic<bool> control_lost{false};

  Device() = default;
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;
  ~Device() {
    close_stream();
    if (cam != nullptr) g_object_unref(cam);
  }
  void close_stream() {
    if (lost_handler != 0 && cam != nullptr) {
      g_signal_handler_disconnect(arv_camera_get_device(cam), lost_handler);
      lost_handler = 0;
    }
    if (stream != nullptr) {
      g_object_unref(stream);
      stream = nullptr;
    }
  }
};

namespace {
void on_control_lost(ArvDevice*, gpointer user) {
  static_cast<std::atomic<bool>*>(user)->store(true, std::memory_order_release);
}
}  // namespace

AravisCamera::AravisCamera(AravisSettings s)
    : s_(std::move(s)), mapper_(TimestampMapperConfig{}) {
  period_ns_ = int64_t(std::llround(1e9 / s_.fps));
  dev_ = open_device();
  const size_t bytes = size_t(actual_.out_width) * size_t(actual_.out_height) *
                       bytes_per_pixel(actual_.out_format);
  pool_ = FramePool::create(size_t(s_.pool_frames), bytes);
}

AravisCamera::~AravisCamera() {
  stop();
  dev_.reset();
}

AravisCamera::Actual AravisCamera::actual() const {
  std::lock_guard lock(actual_mu_);
  return actual_;
}

std::unique_ptr<AravisCamera::Device> AravisCamera::open_device() {
  const std::string who = s_.address.empty()
                              ? std::string(kPrefix) + ".device_id = \"" + s_.device_id + "\""
                              : std::string(kPrefix) + ".address = \"" + s_.address + "\"";
  GError* e = nullptr;
  auto d = std::make_unique<Device>();
  if (!s_.address.empty()) {
    // Straight to the device on the given interface: no discovery broadcast.
    GInetAddress* dev_addr = g_inet_address_new_from_string(s_.address.c_str());
    GInetAddress* if_addr = g_inet_address_new_from_string(s_.interface_address.c_str());
    ArvDevice* gv = arv_gv_device_new(if_addr, dev_addr, &e);
    g_object_unref(dev_addr);
    g_object_unref(if_addr);
    if (gv == nullptr) throw Error(who + ": cannot open GigE Vision device: " + take(e));
    d->cam = arv_camera_new_with_device(gv, &e);
    g_object_unref(gv);  // the camera holds its own reference
  } else {
    d->cam = arv_camera_new(s_.device_id.c_str(), &e);
  }
  if (d->cam == nullptr) throw Error(who + ": cannot open camera: " + take(e));
  ArvCamera* cam = d->cam;

  const auto check = [&](const std::string& what) {
    if (e != nullptr) throw Error(who + ": " + what + ": " + take(e));
  };
  const auto available = [&](const char* feature) {
    const bool ok = arv_camera_is_feature_available(cam, feature, &e);
    g_clear_error(&e);
    return ok;
  };

  // 000 §II: every automatic adjustment off.
  if (arv_camera_is_exposure_auto_available(cam, nullptr)) {
    arv_camera_set_exposure_time_auto(cam, ARV_AUTO_OFF, &e);
    check("ExposureAuto = Off");
  }
  if (arv_camera_is_gain_auto_available(cam, nullptr)) {
    arv_camera_set_gain_auto(cam, ARV_AUTO_OFF, &e);
    check("GainAuto = Off");
  }
  if (available("BalanceWhiteAuto")) {
    arv_camera_set_string(cam, "BalanceWhiteAuto", "Off", &e);
    check("BalanceWhiteAuto = Off");
  }

  // Pixel format, refused with the list of what the device offers.
  {
    guint n = 0;
    const char** names = arv_camera_dup_available_pixel_formats_as_strings(cam, &n, &e);
    check("reading PixelFormat entries");
    bool found = false;
    std::string offered;
    for (guint i = 0; i < n; ++i) {
      found = found || s_.pixel_format == names[i];
      offered += std::string(offered.empty() ? "" : ", ") + names[i];
    }
    g_free(names);
    if (!found)
      throw Error(std::string(kPrefix) + ".pixel_format = \"" + s_.pixel_format +
                  "\": expected one the device offers (" + offered + ")");
    arv_camera_set_pixel_format_from_string(cam, s_.pixel_format.c_str(), &e);
    check("PixelFormat = " + s_.pixel_format);
  }

  if (!s_.roi.empty()) {
    gint wmin = 0, wmax = 0, hmin = 0, hmax = 0;
    arv_camera_get_width_bounds(cam, &wmin, &wmax, &e);
    check("reading Width bounds");
    arv_camera_get_height_bounds(cam, &hmin, &hmax, &e);
    check("reading Height bounds");
    gint sw = 0, sh = 0;
    arv_camera_get_sensor_size(cam, &sw, &sh, &e);
    g_clear_error(&e);
    const auto x = gint(s_.roi[0]), y = gint(s_.roi[1]), w = gint(s_.roi[2]),
               h = gint(s_.roi[3]);
    if (w < wmin || w > wmax || h < hmin || h > hmax || (sw > 0 && x + w > sw) ||
        (sh > 0 && y + h > sh))
      throw Error(std::string(kPrefix) + ".roi = [" + std::to_string(x) + ", " +
                  std::to_string(y) + ", " + std::to_string(w) + ", " + std::to_string(h) +
                  "]: expected width " + std::to_string(wmin) + ".." + std::to_string(wmax) +
                  ", height " + std::to_string(hmin) + ".." + std::to_string(hmax) +
                  " inside the " + std::to_string(sw) + "x" + std::to_string(sh) + " sensor");
    arv_camera_set_region(cam, x, y, w, h, &e);
    check("setting the ROI");
  }

  if (arv_camera_is_frame_rate_available(cam, nullptr)) {
    double lo = 0, hi = 0;
    arv_camera_get_frame_rate_bounds(cam, &lo, &hi, &e);
    check("reading frame rate bounds");
    if (s_.fps < lo || s_.fps > hi)
      throw Error(std::string(kPrefix) + ".fps = " + std::to_string(s_.fps) +
                  ": expected the device range " + std::to_string(lo) + ".." +
                  std::to_string(hi));
    arv_camera_set_frame_rate(cam, s_.fps, &e);
    check("setting the frame rate");
  }
  if (arv_camera_is_exposure_time_available(cam, nullptr)) {
    double lo = 0, hi = 0;
    arv_camera_get_exposure_time_bounds(cam, &lo, &hi, &e);
    check("reading exposure bounds");
    if (s_.exposure_us < lo || s_.exposure_us > hi)
      throw Error(std::string(kPrefix) + ".exposure_us = " + std::to_string(s_.exposure_us) +
                  ": expected the device range " + std::to_string(lo) + ".." +
                  std::to_string(hi) + " us");
    arv_camera_set_exposure_time(cam, s_.exposure_us, &e);
    check("setting the exposure");
  }
  if (arv_camera_is_gain_available(cam, nullptr)) {
    double lo = 0, hi = 0;
    arv_camera_get_gain_bounds(cam, &lo, &hi, &e);
    check("reading gain bounds");
    if (s_.gain_db < lo || s_.gain_db > hi)
      throw Error(std::string(kPrefix) + ".gain_db = " + std::to_string(s_.gain_db) +
                  ": expected the device range " + std::to_string(lo) + ".." +
                  std::to_string(hi) + " dB");
    arv_camera_set_gain(cam, s_.gain_db, &e);
    check("setting the gain");
  }
  if (!s_.white_balance.empty()) {
    if (!available("BalanceRatioSelector") || !available("BalanceRatio"))
      throw Error(std::string(kPrefix) +
                  ".white_balance: the device has no BalanceRatioSelector/BalanceRatio; "
                  "remove the key");
    const char* sel[3] = {"Red", "Green", "Blue"};
    for (int i = 0; i < 3; ++i) {
      arv_camera_set_string(cam, "BalanceRatioSelector", sel[i], &e);
      if (e != nullptr && i == 1) {  // many cameras fix green at 1.0
        g_clear_error(&e);
        continue;
      }
      check(std::string("BalanceRatioSelector = ") + sel[i]);
      arv_camera_set_float(cam, "BalanceRatio", s_.white_balance[size_t(i)], &e);
      check(std::string("BalanceRatio[") + sel[i] + "]");
    }
  }
  if (arv_camera_is_gv_device(cam) && s_.packet_size > 0) {
    arv_camera_gv_set_packet_size(cam, s_.packet_size, &e);
    check("setting GevSCPSPacketSize");
  }
  arv_camera_set_acquisition_mode(cam, ARV_ACQUISITION_MODE_CONTINUOUS, &e);
  check("AcquisitionMode = Continuous");

  // Read back what the device will really do.
  Actual a;
  gint x = 0, y = 0;
  arv_camera_get_region(cam, &x, &y, &a.width, &a.height, &e);
  check("reading the ROI");
  a.fps = arv_camera_is_frame_rate_available(cam, nullptr) ? arv_camera_get_frame_rate(cam, &e)
                                                           : s_.fps;
  g_clear_error(&e);
  if (std::abs(a.fps - s_.fps) > 0.01 * s_.fps)
    throw Error(std::string(kPrefix) + ".fps = " + std::to_string(s_.fps) +
                ": the device runs at " + std::to_string(a.fps) + " instead");
  a.exposure_us = arv_camera_is_exposure_time_available(cam, nullptr)
                      ? arv_camera_get_exposure_time(cam, &e)
                      : s_.exposure_us;
  g_clear_error(&e);
  a.gain_db = arv_camera_is_gain_available(cam, nullptr) ? arv_camera_get_gain(cam, &e) : 0.0;
  g_clear_error(&e);
  const auto str = [&](const char* v) {
    g_clear_error(&e);
    return std::string(v != nullptr ? v : "");
  };
  a.pixel_format = str(arv_camera_get_pixel_format_as_string(cam, &e));
  a.vendor = str(arv_camera_get_vendor_name(cam, &e));
  a.model = str(arv_camera_get_model_name(cam, &e));
  a.serial = str(arv_camera_get_device_serial_number(cam, &e));
  const Plan p = plan_for(s_);
  a.out_format = p.out;
  a.out_width = p.half ? a.width / 2 : a.width;
  a.out_height = p.half ? a.height / 2 : a.height;
  if (p.half && (a.width % 2 != 0 || a.height % 2 != 0))
    throw Error(std::string(kPrefix) + ".roi: output = \"green\" from a Bayer mosaic needs an "
                "even width and height (device gives " + std::to_string(a.width) + "x" +
                std::to_string(a.height) + ")");
  const size_t need =
      size_t(a.out_width) * size_t(a.out_height) * bytes_per_pixel(a.out_format);
  if (pool_ != nullptr && need > pool_->bytes_each())
    throw Error(who + ": the device came back with a larger image (" + std::to_string(a.width) +
                "x" + std::to_string(a.height) + ") than the frame pool holds");
  {
    std::lock_guard lock(actual_mu_);
    actual_ = a;
  }
  return d;
}

void AravisCamera::start_stream(Device& d) {
  GError* e = nullptr;
  const std::string who = std::string(kPrefix) + ": ";
  d.stream = arv_camera_create_stream(d.cam, nullptr, nullptr, &e);
  if (d.stream == nullptr) throw Error(who + "cannot create the stream: " + take(e));
  if (ARV_IS_GV_STREAM(d.stream)) {
    g_object_set(d.stream, "packet-resend",
                 s_.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                  : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                 "packet-timeout", guint(s_.packet_timeout_ms) * 1000u, "frame-retention",
                 guint(s_.frame_retention_ms) * 1000u, nullptr);
    if (s_.socket_buffer_bytes > 0)
      g_object_set(d.stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED,
                   "socket-buffer-size", gint(s_.socket_buffer_bytes), nullptr);
    else
      g_object_set(d.stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_AUTO, nullptr);
  }
  const guint payload = arv_camera_get_payload(d.cam, &e);
  if (e != nullptr) throw Error(who + "reading PayloadSize: " + take(e));
  for (int i = 0; i < s_.buffers; ++i) arv_stream_push_buffer(d.stream, arv_buffer_new_allocate(payload));
  d.control_lost.store(false);
  d.lost_handler = g_signal_connect(arv_camera_get_device(d.cam), "control-lost",
                                    G_CALLBACK(on_control_lost), &d.control_lost);
  arv_camera_start_acquisition(d.cam, &e);
  if (e != nullptr) throw Error(who + "AcquisitionStart: " + take(e));
}

void AravisCamera::before_start() {
  if (!dev_) dev_ = open_device();
  try {
    start_stream(*dev_);
  } catch (const Error&) {
    dev_->close_stream();
    throw;
  }
  mapper_.reset();
}

void AravisCamera::harvest_stats(bool final_for_stream) {
  if (!dev_ || dev_->stream == nullptr) return;
  ArvStream* st = dev_->stream;
  const auto get = [st](const char* n) { return arv_stream_get_info_uint64_by_name(st, n); };
  StreamTotals live;
  live.failed = get("n_failures");
  live.underruns = get("n_underruns");
  live.missing_frames = get("n_missing_frames");
  if (ARV_IS_GV_STREAM(st)) {
    live.missing_packets = get("n_missing_packets");
    live.resent_packets = get("n_resent_packets");
    live.resend_requests = get("n_resend_requests");
  }
  counters_.failed.store(past_.failed + live.failed, std::memory_order_relaxed);
  counters_.underruns.store(past_.underruns + live.underruns, std::memory_order_relaxed);
  counters_.missing_frames.store(past_.missing_frames + live.missing_frames,
                                 std::memory_order_relaxed);
  counters_.missing_packets.store(past_.missing_packets + live.missing_packets,
                                  std::memory_order_relaxed);
  counters_.resent_packets.store(past_.resent_packets + live.resent_packets,
                                 std::memory_order_relaxed);
  counters_.resend_requests.store(past_.resend_requests + live.resend_requests,
                                  std::memory_order_relaxed);
  if (final_for_stream) {
    past_.failed += live.failed;
    past_.underruns += live.underruns;
    past_.missing_frames += live.missing_frames;
    past_.missing_packets += live.missing_packets;
    past_.resent_packets += live.resent_packets;
    past_.resend_requests += live.resend_requests;
  }
}

void AravisCamera::drop_device(bool device_alive) {
  if (!dev_) return;
  harvest_stats(true);
  if (device_alive && dev_->cam != nullptr) {
    GError* e = nullptr;
    arv_camera_stop_acquisition(dev_->cam, &e);
    g_clear_error(&e);
  }
  // On a dead link every GVCP write in the teardown times out (about 2.5 s each with
  // Aravis's defaults); this runs while the camera is away anyway.
  dev_.reset();
}

void AravisCamera::handle_buffer(void* arv_buffer, int64_t host_ns) {
  auto* b = static_cast<ArvBuffer*>(arv_buffer);
  FrameHandle h = acquire_or_drop();
  if (!h) return;
  Frame& f = *h;
  const ArvBufferStatus st = arv_buffer_get_status(b);
  f.frame_id = arv_buffer_get_frame_id(b);
  const uint64_t ts = arv_buffer_get_timestamp(b);  // device clock; never the system stamp
  f.device_t_ns = ts != 0 ? int64_t(ts) : host_ns;
  f.host_t_ns = host_ns;
  f.exposure_us = actual_.exposure_us;
  f.gain_db = actual_.gain_db;
  f.format = actual_.out_format;
  f.width = actual_.out_width;
  f.height = actual_.out_height;

  FrameStatus status = FrameStatus::kInvalid;
  if (st == ARV_BUFFER_STATUS_SUCCESS &&
      arv_buffer_get_payload_type(b) == ARV_BUFFER_PAYLOAD_TYPE_IMAGE) {
    const FormatInfo& fi = format_info(s_.pixel_format);
    size_t size = 0;
    const void* data = arv_buffer_get_image_data(b, &size);
    const int w = arv_buffer_get_image_width(b), hh = arv_buffer_get_image_height(b);
    const size_t bpp = fi.native == PixelFormat::kRgb8 && !fi.bayer ? 3
                       : fi.native == PixelFormat::kMono16           ? 2
                                                                     : 1;
    if (arv_buffer_get_image_pixel_format(b) == fi.arv && w == actual_.width &&
        hh == actual_.height && data != nullptr && size >= size_t(w) * size_t(hh) * bpp &&
        h.shape(actual_.out_width, actual_.out_height, actual_.out_format)) {
      const int in_type = bpp == 3 ? CV_8UC3 : bpp == 2 ? CV_16UC1 : CV_8UC1;
      const cv::Mat in(hh, w, in_type, const_cast<void*>(data));
      const Plan p = plan_for(s_);
      bool ok = false;
      switch (p.conv) {
        case Conv::kCopy: ok = copy_into(in, f.image); break;
        case Conv::kDemosaic: ok = bayer_to_rgb(in, fi.pattern, f.image); break;
        case Conv::kBayerGreen: ok = bayer_to_green(in, fi.pattern, f.image); break;
        case Conv::kRgbGreen: ok = rgb_to_green(in, f.image); break;
      }
      status = ok ? FrameStatus::kOk : FrameStatus::kInvalid;
    }
  } else if (st == ARV_BUFFER_STATUS_MISSING_PACKETS || st == ARV_BUFFER_STATUS_TIMEOUT ||
             st == ARV_BUFFER_STATUS_WRONG_PACKET_ID || st == ARV_BUFFER_STATUS_ABORTED) {
    status = FrameStatus::kIncomplete;
  }
  f.status = status;
  if (status != FrameStatus::kOk) f.image = cv::Mat();  // never hand out stale bytes

  int64_t mapped = host_ns;
  if (status == FrameStatus::kOk) {
    mapped = mapper_.update(f.device_t_ns, host_ns);
    if (mapper_.samples() % 15 == 0) publish_fit(mapper_.fit());
  } else if (mapper_.samples() > 0 && ts != 0) {
    mapped = mapper_.map(f.device_t_ns);
  }
  const int64_t half_exposure = int64_t(std::llround(actual_.exposure_us * 500.0));
  const int64_t latency = int64_t(std::llround(s_.transfer_latency_us * 1000.0));
  f.mid_exposure_t_ns = mapped - latency +
                        (s_.timestamp_latch == "exposure_start" ? half_exposure : -half_exposure);
  deliver(std::move(h));
}

void AravisCamera::run(std::stop_token st) {
  int64_t last_frame_ns = monotonic_now_ns();
  bool awaiting_first = true;
  int64_t next_attempt_ns = 0;
  std::string last_failure;
  uint64_t frames = 0;
  const int64_t gap_ns = int64_t(s_.gap_periods) * period_ns_;

  while (!st.stop_requested()) {
    if (!dev_) {
      const int64_t now = monotonic_now_ns();
      if (now < next_attempt_ns) {
        std::this_thread::sleep_for(
            std::chrono::nanoseconds(std::min<int64_t>(next_attempt_ns - now, kPollUs * 1000)));
        continue;
      }
      try {
        std::unique_ptr<Device> d = open_device();
        start_stream(*d);
        dev_ = std::move(d);
        mapper_.reset();
        counters_.reconnects.fetch_add(1, std::memory_order_relaxed);
        set_state(LinkState::kStreaming);
        last_frame_ns = monotonic_now_ns();
        awaiting_first = true;
        last_failure.clear();
        emit(EventKind::kReconnected, last_frame_ns,
             std::string(kPrefix) + ": reconnected to " + actual_.vendor + " " + actual_.model +
                 " " + actual_.serial);
      } catch (const Error& err) {
        if (err.what() != last_failure) {
          last_failure = err.what();
          emit(EventKind::kError, monotonic_now_ns(),
               std::string("reconnect attempt failed: ") + err.what());
        }
        next_attempt_ns = monotonic_now_ns() + int64_t(s_.reconnect_interval_ms) * 1'000'000;
      }
      continue;
    }

    ArvBuffer* b = arv_stream_timeout_pop_buffer(dev_->stream, guint64(kPollUs));
    const int64_t now = monotonic_now_ns();
    if (b != nullptr) {
      handle_buffer(b, now);
      arv_stream_push_buffer(dev_->stream, b);
      last_frame_ns = now;
      awaiting_first = false;
      if (++frames % 15 == 0) harvest_stats(false);
      continue;
    }
    const bool lost = dev_->control_lost.load(std::memory_order_acquire);
    const int64_t allowed = awaiting_first ? std::max(gap_ns, kFirstFrameGraceNs) : gap_ns;
    if (lost || now - last_frame_ns > allowed) {
      const std::string why =
          lost ? "control of the device lost (heartbeat failed)"
               : "no frame for " + std::to_string((now - last_frame_ns) / 1'000'000) +
                     " ms (" + std::to_string(s_.gap_periods) + " frame periods)";
      counters_.disconnects.fetch_add(1, std::memory_order_relaxed);
      set_state(LinkState::kLost);
      emit(EventKind::kLost, now, std::string(kPrefix) + ": camera lost: " + why);
      drop_device(false);
      next_attempt_ns = 0;
    }
  }

  if (dev_) {
    harvest_stats(true);
    GError* e = nullptr;
    if (!dev_->control_lost.load()) arv_camera_stop_acquisition(dev_->cam, &e);
    g_clear_error(&e);
    dev_->close_stream();
  }
  publish_fit(mapper_.fit());
}

namespace {
std::unique_ptr<Camera> make_aravis(const toml::table& t, const CameraDeps&) {
  return std::make_unique<AravisCamera>(parse_aravis_settings(t));
}
}  // namespace

}  // namespace nf::camera

NF_REGISTER_CAMERA(aravis, &nf::camera::make_aravis, &nf::camera::parse_aravis_settings)
