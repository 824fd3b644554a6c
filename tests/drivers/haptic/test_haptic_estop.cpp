// The emergency stop: HID report decoding on synthesized reports, the monitor's treatment of
// unplug, read errors and malformed reports, settings, the libusb open path on a machine
// without the device, and the required-but-absent refusal.
#include <cstdint>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "drivers/haptic/estop.h"
#include "common/error.h"

namespace nf::haptic {
namespace {

EStopSettings button(int report_id, int byte, int bit, int level) {
  EStopSettings s;
  s.vendor_id = 0xfffe;  // not assigned to anyone: never present
  s.product_id = 0x0e57;
  s.report_id = report_id;
  s.byte = byte;
  s.bit = bit;
  s.active_level = level;
  return s;
}

HidDecode decode(const EStopSettings& s, std::vector<uint8_t> r) { return decode_hid_report(s, r.data(), r.size()); }

TEST(HapticEStop, DecodesTheConfiguredBitAtTheConfiguredLevel) {
  const EStopSettings hi = button(-1, 1, 3, 1);  // byte 1, bit 3, pressed = 1
  EXPECT_EQ(decode(hi, {0x00, 0x08, 0x00}), HidDecode::pressed);
  EXPECT_EQ(decode(hi, {0xff, 0xf7, 0xff}), HidDecode::released);  // every other bit set
  EXPECT_EQ(decode(hi, {0x00}), HidDecode::malformed);             // too short for byte 1
  EXPECT_EQ(decode_hid_report(hi, nullptr, 0), HidDecode::malformed);
  const EStopSettings lo = button(-1, 0, 0, 0);  // a normally-closed foot switch: pressed = 0
  EXPECT_EQ(decode(lo, {0x00}), HidDecode::pressed);
  EXPECT_EQ(decode(lo, {0x01}), HidDecode::released);
  const EStopSettings id = button(2, 1, 7, 1);  // report ID 2, its first data byte, bit 7
  EXPECT_EQ(decode(id, {0x02, 0x80}), HidDecode::pressed);
  EXPECT_EQ(decode(id, {0x02, 0x7f}), HidDecode::released);
  EXPECT_EQ(decode(id, {0x01, 0x80}), HidDecode::other_report);  // another report of the device
  EXPECT_EQ(decode(id, {0x02}), HidDecode::malformed);
}

TEST(HapticEStop, UnplugReadErrorsAndMalformedReportsAreThemselvesAStop) {
  const EStopSettings s = button(-1, 0, 0, 1);
  const uint8_t pressed[] = {0x01}, released[] = {0x00};
  EStopMonitor m(s);
  EXPECT_FALSE(m.active());  // never seen: a stop only through require_estop at start-up
  EXPECT_EQ(m.cause(), EStopCause::never_connected);
  m.on_connected();
  EXPECT_TRUE(m.active());  // state unknown until the device reports
  EXPECT_EQ(m.cause(), EStopCause::unknown);
  m.on_report(released, 1);
  EXPECT_FALSE(m.active());
  m.on_report(pressed, 1);
  EXPECT_TRUE(m.active());
  EXPECT_EQ(m.cause(), EStopCause::pressed);
  m.on_report(released, 1);
  EXPECT_FALSE(m.active());
  m.on_read_error(-1);  // LIBUSB_ERROR_IO
  EXPECT_TRUE(m.active());
  EXPECT_EQ(m.cause(), EStopCause::read_error);
  EXPECT_EQ(m.last_error(), -1);
  m.on_report(released, 1);
  EXPECT_FALSE(m.active());
  m.on_report(nullptr, 0);
  EXPECT_EQ(m.cause(), EStopCause::malformed);
  m.on_report(released, 1);
  m.on_unplugged();
  EXPECT_TRUE(m.active());
  EXPECT_EQ(m.cause(), EStopCause::unplugged);
  EXPECT_FALSE(m.present());
  m.on_report(released, 1);  // a stale report after the unplug does not re-arm it
  EXPECT_TRUE(m.active());
  m.on_connected();          // plugged back in: still a stop until it reports released
  EXPECT_TRUE(m.active());
  m.on_report(released, 1);
  EXPECT_FALSE(m.active());
}

std::string error_of(const std::string& toml_text) {
  try {
    parse_estop_settings(toml::parse(toml_text));
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(HapticEStop, SettingsAreReadAndRefusalsNameKeyValueAndExpectation) {
  const EStopSettings s = parse_estop_settings(
      toml::parse("device = \"1209:A1b2\"\nreport_id = 1\nbyte = 2\nbit = 5\nactive_level = 0\nrequired = false\n"));
  EXPECT_EQ(s.vendor_id, 0x1209);
  EXPECT_EQ(s.product_id, 0xa1b2);
  EXPECT_EQ(s.byte, 2);
  EXPECT_EQ(s.bit, 5);
  EXPECT_EQ(s.active_level, 0);
  EXPECT_FALSE(s.required);
  EXPECT_EQ(vid_pid(s), "1209:a1b2");
  const std::string expected_device =
      ": expected \"vvvv:pppp\", the button's USB vendor:product id in hex, e.g. \"1209:a1b2\" (required)";
  EXPECT_EQ(error_of(""), "estop.device = (missing)" + expected_device);
  EXPECT_EQ(error_of("device = \"1209-a1b2\""), "estop.device = \"1209-a1b2\"" + expected_device);
  EXPECT_EQ(error_of("device = \"1209:a1b2x\""), "estop.device = \"1209:a1b2x\"" + expected_device);
  EXPECT_EQ(error_of("device = \"1209:a1b2\"\nbit = 8"), "estop.bit = 8: expected 0..7");
  EXPECT_EQ(error_of("device = \"1209:a1b2\"\nreport_id = 3"),
            "estop.byte = (missing): expected > 0 when report_id is set (byte 0 is the report-ID byte)");
  EXPECT_NE(error_of("device = \"1209:a1b2\"\nvid = 1").find("estop.vid: unknown key"), std::string::npos);
}

TEST(HapticEStop, OpeningAnAbsentDeviceFailsNamingVendorAndProduct) {
  UsbEStop e(button(-1, 0, 0, 1));
  try {
    e.start();
    FAIL() << "a device fffe:0e57 was opened";
  } catch (const Error& err) {
    const std::string m = err.what();
    EXPECT_NE(m.find("estop fffe:0e57 (vendor:product)"), std::string::npos) << m;
  }
  EXPECT_FALSE(e.active());
  e.stop();  // safe after a failed start, and twice
  e.stop();
}

TEST(HapticEStop, ARequiredButAbsentButtonRefusesTheRun) {
  EStopSettings s = button(-1, 0, 0, 1);
  s.required = true;
  std::string note;
  try {
    open_estop(s, &note);
    FAIL() << "started without the required button";
  } catch (const Error& err) {
    const std::string m = err.what();
    EXPECT_EQ(m.rfind("estop.required = true: the stop button fffe:0e57 (vendor:product) is not available (estop fffe:0e57", 0), 0u) << m;
    EXPECT_NE(m.find("a run does not start without it: connect it, or set estop.required = false"), std::string::npos) << m;
  }
  EXPECT_NO_THROW(require_estop(s, true));
  s.required = false;
  EXPECT_NO_THROW(require_estop(s, false));
  EXPECT_EQ(open_estop(s, &note), nullptr);
  EXPECT_NE(note.find("no stop button: estop fffe:0e57"), std::string::npos) << note;
  EXPECT_NE(note.find("running without it"), std::string::npos) << note;
}

}  // namespace
}  // namespace nf::haptic
