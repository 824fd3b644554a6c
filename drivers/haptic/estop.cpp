#include "drivers/haptic/estop.h"

#include <algorithm>
#include <chrono>
#include <cstdio>

#include <libusb.h>

#include "common/settings.h"
#include "common/error.h"

namespace nf::haptic {

// --- settings and decoding ----------------------------------------------------------------

EStopSettings parse_estop_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  EStopSettings s;
  const std::string dev = tb.string("device", "");
  unsigned vid = 0, pid = 0;
  char tail = 0;
  if (dev.size() != 9 || std::sscanf(dev.c_str(), "%4x:%4x%c", &vid, &pid, &tail) != 2)
    tb.refuse("device", "\"vvvv:pppp\", the button's USB vendor:product id in hex, e.g. \"1209:a1b2\" (required)");
  s.vendor_id = static_cast<uint16_t>(vid);
  s.product_id = static_cast<uint16_t>(pid);
  s.interface = static_cast<int>(tb.integer("interface", s.interface, 0, 255));
  s.report_id = static_cast<int>(tb.integer("report_id", s.report_id, -1, 255));
  s.byte = static_cast<int>(tb.integer("byte", s.byte, 0, 63));
  s.bit = static_cast<int>(tb.integer("bit", s.bit, 0, 7));
  s.active_level = static_cast<int>(tb.integer("active_level", s.active_level, 0, 1));
  s.required = tb.boolean("required", s.required);
  s.poll_timeout_ms = static_cast<int>(tb.integer("poll_timeout_ms", s.poll_timeout_ms, 1, 1000));
  if (s.report_id >= 0 && s.byte == 0)
    tb.refuse("byte", "> 0 when report_id is set (byte 0 is the report-ID byte)");
  tb.finish();
  return s;
}

std::string vid_pid(const EStopSettings& s) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%04x:%04x", s.vendor_id, s.product_id);
  return buf;
}

const char* to_string(HidDecode d) noexcept {
  switch (d) {
    case HidDecode::pressed: return "pressed";
    case HidDecode::released: return "released";
    case HidDecode::other_report: return "other_report";
    case HidDecode::malformed: return "malformed";
  }
  return "?";
}

const char* to_string(EStopCause c) noexcept {
  switch (c) {
    case EStopCause::none: return "none";
    case EStopCause::never_connected: return "never_connected";
    case EStopCause::unknown: return "unknown";
    case EStopCause::pressed: return "pressed";
    case EStopCause::unplugged: return "unplugged";
    case EStopCause::read_error: return "read_error";
    case EStopCause::malformed: return "malformed";
  }
  return "?";
}

HidDecode decode_hid_report(const EStopSettings& s, const uint8_t* report, size_t size) noexcept {
  if (!report || size == 0) return HidDecode::malformed;
  if (s.report_id >= 0 && report[0] != static_cast<uint8_t>(s.report_id)) return HidDecode::other_report;
  if (size <= static_cast<size_t>(s.byte)) return HidDecode::malformed;
  const int level = (report[s.byte] >> s.bit) & 1;
  return level == s.active_level ? HidDecode::pressed : HidDecode::released;
}

// --- monitor --------------------------------------------------------------------------------

void EStopMonitor::on_connected() noexcept {
  present_ = true;
  cause_ = EStopCause::unknown;
}

void EStopMonitor::on_report(const uint8_t* report, size_t size) noexcept {
  switch (decode_hid_report(s_, report, size)) {
    case HidDecode::pressed: cause_ = EStopCause::pressed; break;
    case HidDecode::released:
      if (present_) cause_ = EStopCause::none;
      break;
    case HidDecode::other_report: break;
    case HidDecode::malformed: cause_ = EStopCause::malformed; break;
  }
}

void EStopMonitor::on_read_error(int code) noexcept {
  cause_ = EStopCause::read_error;
  last_error_ = code;
}

void EStopMonitor::on_unplugged() noexcept {
  present_ = false;
  cause_ = EStopCause::unplugged;
}

void require_estop(const EStopSettings& s, bool present, const std::string& why) {
  if (!s.required || present) return;
  throw Error("estop.required = true: the stop button " + vid_pid(s) + " (vendor:product) is not available" +
              (why.empty() ? "" : " (" + why + ")") +
              "; a run does not start without it: connect it, or set estop.required = false");
}

// --- libusb reader ---------------------------------------------------------------------------

struct UsbEStop::Usb {
  libusb_context* ctx{};
  libusb_device_handle* handle{};
  unsigned char endpoint{};
  int packet_size{64};
  bool claimed{false};
};

UsbEStop::UsbEStop(const EStopSettings& s) : s_(s), monitor_(s), usb_(std::make_unique<Usb>()) {}

UsbEStop::~UsbEStop() { stop(); }

void UsbEStop::publish() noexcept {
  cause_.store(static_cast<uint8_t>(monitor_.cause()), std::memory_order_release);
  active_.store(monitor_.active(), std::memory_order_release);
}

void UsbEStop::open_device() {
  const std::string who = "estop " + vid_pid(s_) + " (vendor:product)";
  if (!usb_->ctx) {
    const int rc = libusb_init(&usb_->ctx);
    if (rc != 0) {
      usb_->ctx = nullptr;
      throw Error(who + ": libusb is unavailable on this machine (" + libusb_strerror(rc) +
                  "), so the stop button cannot be opened");
    }
    libusb_set_option(usb_->ctx, LIBUSB_OPTION_LOG_LEVEL, LIBUSB_LOG_LEVEL_NONE);
  }
  usb_->handle = libusb_open_device_with_vid_pid(usb_->ctx, s_.vendor_id, s_.product_id);
  if (!usb_->handle)
    throw Error(who + ": no such USB device is connected (or it cannot be opened: check the udev rule "
                      "giving this user access)");
  libusb_set_auto_detach_kernel_driver(usb_->handle, 1);  // usbhid owns it otherwise
  int rc = libusb_claim_interface(usb_->handle, s_.interface);
  if (rc != 0) {
    close_device();
    throw Error(who + ": cannot claim interface " + std::to_string(s_.interface) + ": " + libusb_strerror(rc));
  }
  usb_->claimed = true;
  libusb_config_descriptor* cfg = nullptr;
  usb_->endpoint = 0;
  if (libusb_get_active_config_descriptor(libusb_get_device(usb_->handle), &cfg) == 0) {
    for (int i = 0; i < cfg->bNumInterfaces && !usb_->endpoint; ++i) {
      const libusb_interface& itf = cfg->interface[i];
      if (itf.num_altsetting < 1 || itf.altsetting[0].bInterfaceNumber != s_.interface) continue;
      const libusb_interface_descriptor& alt = itf.altsetting[0];
      for (int e = 0; e < alt.bNumEndpoints; ++e) {
        const libusb_endpoint_descriptor& ep = alt.endpoint[e];
        if ((ep.bmAttributes & 0x3) == LIBUSB_TRANSFER_TYPE_INTERRUPT && (ep.bEndpointAddress & LIBUSB_ENDPOINT_IN)) {
          usb_->endpoint = ep.bEndpointAddress;
          usb_->packet_size = std::max<int>(1, std::min<int>(64, ep.wMaxPacketSize));
          break;
        }
      }
    }
    libusb_free_config_descriptor(cfg);
  }
  if (!usb_->endpoint) {
    close_device();
    throw Error(who + ": interface " + std::to_string(s_.interface) + " has no interrupt-IN endpoint (not a HID button?)");
  }
  monitor_.on_connected();
  // HID GET_REPORT (input): the button's state now, since a button reports only on change.
  unsigned char buf[64];
  const uint16_t w_value = static_cast<uint16_t>((0x01 << 8) | (s_.report_id >= 0 ? s_.report_id : 0));
  const int n = libusb_control_transfer(usb_->handle, 0xA1, 0x01, w_value, static_cast<uint16_t>(s_.interface), buf,
                                        static_cast<uint16_t>(usb_->packet_size), 200);
  if (n > 0) monitor_.on_report(buf, static_cast<size_t>(n));
  publish();
}

void UsbEStop::close_device() noexcept {
  if (usb_->handle) {
    if (usb_->claimed) libusb_release_interface(usb_->handle, s_.interface);
    libusb_close(usb_->handle);
  }
  usb_->handle = nullptr;
  usb_->claimed = false;
}

void UsbEStop::start() {
  if (running_.load()) return;
  open_device();
  running_.store(true);
  thread_ = std::thread([this] { run(); });
}

void UsbEStop::stop() noexcept {
  running_.store(false);
  if (thread_.joinable()) thread_.join();
  close_device();
  if (usb_->ctx) libusb_exit(usb_->ctx);
  usb_->ctx = nullptr;
}

void UsbEStop::run() noexcept {
  unsigned char buf[64];
  while (running_.load(std::memory_order_acquire)) {
    if (!usb_->handle) {
      // Unplugged: look for it again every half second. It stays a stop until it reports
      // released (GET_REPORT on open, or a press and release).
      std::this_thread::sleep_for(std::chrono::milliseconds(500));
      try {
        open_device();
      } catch (...) {  // still absent: keep looking
      }
      continue;
    }
    int got = 0;
    const int rc = libusb_interrupt_transfer(usb_->handle, usb_->endpoint, buf, usb_->packet_size, &got,
                                             static_cast<unsigned>(s_.poll_timeout_ms));
    if (rc == 0) {
      monitor_.on_report(buf, static_cast<size_t>(got));
    } else if (rc == LIBUSB_ERROR_TIMEOUT) {
      continue;  // no change
    } else if (rc == LIBUSB_ERROR_NO_DEVICE) {
      monitor_.on_unplugged();
      close_device();
    } else {
      monitor_.on_read_error(rc);
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    publish();
  }
}

std::unique_ptr<UsbEStop> open_estop(const EStopSettings& s, std::string* note) {
  auto e = std::make_unique<UsbEStop>(s);
  try {
    e->start();
  } catch (const Error& err) {
    require_estop(s, false, err.what());
    if (note) *note = std::string("no stop button: ") + err.what() + " (estop.required = false: running without it)";
    return nullptr;
  }
  return e;
}

}  // namespace nf::haptic
