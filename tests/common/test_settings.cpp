// nf::Settings, the one reader of TOML settings tables (common/settings.h): each accessor's
// default when absent, value when present, refusal of a wrong type, of a value out of range
// and of non-finite numbers (each message naming the dotted key, the value as written and
// the expectation), finish() refusing unknown keys, known(), sub-table paths.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>

#include <toml++/toml.h>

#include "common/settings.h"
#include "common/error.h"

namespace nf {
namespace {

using testing::HasSubstr;
using testing::StrEq;
using testing::ThrowsMessage;

// The message of reading `text` as the table "role.backend" with read(s); "(no error)".
std::string refusal(const std::string& text, const std::function<void(Settings&)>& read) {
  const toml::table t = toml::parse(text);
  Settings s(t, "role.backend");
  try {
    read(s);
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(Settings, IntegerDefaultValueTypeAndRange) {
  const toml::table t = toml::parse("n = 7\nbig = 90000\nf = 1.5\ns = \"x\"");
  Settings s(t, "role.backend");
  EXPECT_EQ(s.integer("absent", 3, 0, 10), 3);
  EXPECT_EQ(s.integer("n", 3, 0, 10), 7);
  EXPECT_EQ(refusal("big = 90000", [](Settings& r) { r.integer("big", 1, 1, 7000); }),
            "role.backend.big = 90000: expected 1..7000");
  EXPECT_EQ(refusal("f = 1.5", [](Settings& r) { r.integer("f", 1, 1, 10); }),
            "role.backend.f = 1.5: expected an integer 1..10");
  // A float that happens to be whole is still a float, and shown as written.
  EXPECT_EQ(refusal("f = 600.0", [](Settings& r) { r.integer("f", 1, 1, 1000); }),
            "role.backend.f = 600.0: expected an integer 1..1000");
  EXPECT_EQ(refusal("s = \"x\"", [](Settings& r) { r.integer("s", 1, 1, 10); }),
            "role.backend.s = \"x\": expected an integer 1..10");
}

TEST(Settings, NumberDefaultValueTypeRangeUnitAndNonFinite) {
  const toml::table t = toml::parse("x = 2\ny = 0.25");
  Settings s(t, "role.backend");
  EXPECT_EQ(s.number("absent", 4.5, 0, 10), 4.5);
  EXPECT_EQ(s.number("x", 0, 0, 10), 2.0);  // an integer is a number
  EXPECT_EQ(s.number("y", 0, 0, 10), 0.25);
  EXPECT_EQ(refusal("x = 0", [](Settings& r) { r.number("x", 1, 1, 500, "1/s"); }),
            "role.backend.x = 0: expected 1..500 1/s");
  EXPECT_EQ(refusal("x = \"fast\"", [](Settings& r) { r.number("x", 1, 1, 500, "1/s"); }),
            "role.backend.x = \"fast\": expected a number 1..500 1/s");
  EXPECT_EQ(refusal("x = 0.5", [](Settings& r) { r.number("x", 1, 1, 1e6, "us"); }),
            "role.backend.x = 0.5: expected 1..1000000 us");
  EXPECT_EQ(refusal("x = 2", [](Settings& r) { r.number("x", 1, 1e-6, 1e9); }),
            "(no error)");
  EXPECT_EQ(refusal("x = -1e12", [](Settings& r) { r.number("x", 1, -1e9, 1e9); }),
            "role.backend.x = -1e+12: expected -1000000000..1000000000");
  for (const char* v : {"inf", "-inf", "nan"})
    EXPECT_EQ(refusal(std::string("x = ") + v, [](Settings& r) { r.number("x", 1, -1e300, 1e300); }),
              std::string("role.backend.x = ") + v + ": expected -1e+300..1e+300")
        << v;
}

TEST(Settings, BooleanStringAndChoice) {
  const toml::table t = toml::parse("b = true\nname = \"cam0\"\nmode = \"fast\"");
  Settings s(t, "role.backend");
  EXPECT_TRUE(s.boolean("absent", true));
  EXPECT_TRUE(s.boolean("b", false));
  EXPECT_EQ(s.string("absent", "def"), "def");
  EXPECT_EQ(s.string("name", ""), "cam0");
  EXPECT_EQ(s.choice("absent", "slow", {"slow", "fast"}), "slow");
  EXPECT_EQ(s.choice("mode", "slow", {"slow", "fast"}), "fast");
  EXPECT_EQ(refusal("b = 1", [](Settings& r) { r.boolean("b", false); }), "role.backend.b = 1: expected true or false");
  EXPECT_EQ(refusal("name = 5", [](Settings& r) { r.string("name", ""); }), "role.backend.name = 5: expected a string");
  EXPECT_EQ(refusal("mode = \"magic\"", [](Settings& r) { r.choice("mode", "slow", {"slow", "fast"}); }),
            "role.backend.mode = \"magic\": expected one of \"slow\", \"fast\"");
  // Not a string at all: the same expectation (the list is what the user needs).
  EXPECT_EQ(refusal("mode = 3", [](Settings& r) { r.choice("mode", "slow", {"slow", "fast"}); }),
            "role.backend.mode = 3: expected one of \"slow\", \"fast\"");
}

TEST(Settings, RequiredValues) {
  const toml::table t = toml::parse("n = 4\nx = 2.5\ndev = \"/dev/ttyUSB0\"");
  Settings s(t, "role.backend");
  EXPECT_EQ(s.required_integer("n", 0, 10), 4);
  EXPECT_EQ(s.required_number("x", 0, 10), 2.5);
  EXPECT_EQ(s.required_string("dev"), "/dev/ttyUSB0");
  EXPECT_EQ(refusal("", [](Settings& r) { r.required_integer("n", 0, 127); }),
            "role.backend.n = (missing): expected an integer 0..127 (required)");
  EXPECT_EQ(refusal("", [](Settings& r) { r.required_number("x", 1, 1e9); }),
            "role.backend.x = (missing): expected a number 1..1000000000 (required)");
  EXPECT_EQ(refusal("", [](Settings& r) { r.required_string("dev"); }),
            "role.backend.dev = (missing): expected a string (required)");
  EXPECT_EQ(refusal("dev = \"\"", [](Settings& r) { r.required_string("dev"); }),
            "role.backend.dev = \"\": expected a non-empty string");
  EXPECT_EQ(refusal("n = 200", [](Settings& r) { r.required_integer("n", 0, 127); }),
            "role.backend.n = 200: expected 0..127");
}

TEST(Settings, OptionalValues) {
  const toml::table t = toml::parse("n = 4\nx = 2.5\nname = \"a\"");
  Settings s(t, "role.backend");
  EXPECT_FALSE(s.optional_integer("absent_n", 0, 10));
  EXPECT_FALSE(s.optional_number("absent_x", 0, 10));
  EXPECT_FALSE(s.optional_string("absent_s"));
  EXPECT_EQ(s.optional_integer("n", 0, 10), 4);
  EXPECT_EQ(s.optional_number("x", 0, 10), 2.5);
  EXPECT_EQ(s.optional_string("name"), "a");
  EXPECT_NO_THROW(s.finish());
  // An absent optional key is a known one.
  EXPECT_THAT(refusal("typo = 1",
                      [](Settings& r) {
                        (void)r.optional_number("gain", 0, 10);
                        r.finish();
                      }),
              HasSubstr("(known: gain)"));
  EXPECT_EQ(refusal("x = nan", [](Settings& r) { r.optional_number("x", 0, 10, "dB"); }),
            "role.backend.x = nan: expected 0..10 dB");
  EXPECT_EQ(refusal("n = 11", [](Settings& r) { r.optional_integer("n", 0, 10); }),
            "role.backend.n = 11: expected 0..10");
}

TEST(Settings, Arrays) {
  const toml::table t = toml::parse(
      "m = [1, 0.5, -2]\nroi = [0, 0, 640, 480]\nformats = [\"MJPG\"]\nw = [1, 2, 3, 4, 5, 6]\nk = 2\nkv = [1, 2, 3]");
  Settings s(t, "role.backend");
  EXPECT_TRUE(s.numbers("absent_m", 3, -5, 5).empty());
  EXPECT_EQ(s.numbers("m", 3, -5, 5), (std::vector<double>{1, 0.5, -2}));
  EXPECT_TRUE(s.int_array("absent_roi", 4, 0, 16384).empty());
  EXPECT_EQ(s.int_array("roi", 4, 0, 16384), (std::vector<int64_t>{0, 0, 640, 480}));
  EXPECT_EQ(s.string_array("absent_f", {"RGB3"}, {"RGB3", "MJPG"}), std::vector<std::string>{"RGB3"});
  EXPECT_EQ(s.string_array("formats", {"RGB3"}, {"RGB3", "MJPG"}), std::vector<std::string>{"MJPG"});
  EXPECT_EQ(s.six("absent_w", {0, 0, 0, 0, 0, 7}, -10, 10)[5], 7);
  EXPECT_EQ(s.six("w", {}, -10, 10)[5], 6);
  EXPECT_EQ(s.vec3("absent_v", Eigen::Vector3d(1, 2, 3), 0, 10), Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(s.vec3("k", Eigen::Vector3d::Zero(), 0, 10), Eigen::Vector3d::Constant(2));
  EXPECT_EQ(s.vec3("kv", Eigen::Vector3d::Zero(), 0, 10), Eigen::Vector3d(1, 2, 3));
  EXPECT_NO_THROW(s.finish());

  // Arrays are shown element by element, as written.
  EXPECT_EQ(refusal("m = [1, 2]", [](Settings& r) { r.numbers("m", 3, -5, 5); }),
            "role.backend.m = [1, 2]: expected an array of 3 numbers, each -5..5");
  EXPECT_EQ(refusal("m = [1, 2, 9.0]", [](Settings& r) { r.numbers("m", 3, -5, 5); }),
            "role.backend.m = [1, 2, 9.0]: expected an array of 3 numbers, each -5..5");
  EXPECT_EQ(refusal("m = [1, inf, 0]", [](Settings& r) { r.numbers("m", 3, -5, 5); }),
            "role.backend.m = [1, inf, 0]: expected an array of 3 numbers, each -5..5");
  EXPECT_EQ(refusal("m = 1", [](Settings& r) { r.numbers("m", 3, -5, 5); }),
            "role.backend.m = 1: expected an array of 3 numbers, each -5..5");
  EXPECT_EQ(refusal("roi = [0, 0, 640]", [](Settings& r) { r.int_array("roi", 4, 0, 16384); }),
            "role.backend.roi = [0, 0, 640]: expected an array of 4 integers, each 0..16384");
  EXPECT_EQ(refusal("roi = [0, 0, 640, 48.5]", [](Settings& r) { r.int_array("roi", 4, 0, 16384); }),
            "role.backend.roi = [0, 0, 640, 48.5]: expected an array of 4 integers, each 0..16384");
  EXPECT_EQ(refusal("f = [\"H264\"]", [](Settings& r) { r.string_array("f", {}, {"RGB3", "MJPG"}); }),
            "role.backend.f = [\"H264\"]: expected a non-empty array of \"RGB3\", \"MJPG\"");
  EXPECT_EQ(refusal("f = []", [](Settings& r) { r.string_array("f", {}, {"RGB3", "MJPG"}); }),
            "role.backend.f = []: expected a non-empty array of \"RGB3\", \"MJPG\"");
  EXPECT_EQ(refusal("w = [1, 2, 3]", [](Settings& r) { r.six("w", {}, -1000, 1000); }),
            "role.backend.w = [1, 2, 3]: expected an array of 6 numbers, each -1000..1000");
  EXPECT_EQ(refusal("kv = [1, 2]", [](Settings& r) { r.vec3("kv", Eigen::Vector3d::Zero(), 0, 1000); }),
            "role.backend.kv = [1, 2]: expected a number or an array of 3 numbers, each 0..1000");
  EXPECT_EQ(refusal("kp = -1", [](Settings& r) { r.vec3("kp", Eigen::Vector3d::Zero(), 0, 50); }),
            "role.backend.kp = -1: expected a number or an array of 3 numbers, each 0..50");
  EXPECT_EQ(refusal("kp = -inf", [](Settings& r) { r.vec3("kp", Eigen::Vector3d::Zero(), -1e9, 50); }),
            "role.backend.kp = -inf: expected a number or an array of 3 numbers, each -1000000000..50");
  EXPECT_EQ(refusal("kp = [[1], 2, 3]", [](Settings& r) { r.vec3("kp", Eigen::Vector3d::Zero(), 0, 50); }),
            "role.backend.kp = [[1], 2, 3]: expected a number or an array of 3 numbers, each 0..50");
}

TEST(Settings, UnknownKeysAreRefusedByFinishAndKnownKeysAccepted) {
  const toml::table t = toml::parse("rate_hz = 5\nnoise_n = 0.1\nlater = 1");
  Settings s(t, "force.sim");
  (void)s.number("rate_hz", 1, 1, 10);
  (void)s.number("noise_force_n", 0, 0, 1);
  s.known("later");
  EXPECT_THAT([&] { s.finish(); },
              ThrowsMessage<Error>(StrEq("force.sim.noise_n: unknown key (known: later, noise_force_n, rate_hz)")));
  s.known("noise_n");
  EXPECT_NO_THROW(s.finish());
}

TEST(Settings, SubTablesAndPaths) {
  const toml::table t = toml::parse("[haptic]\nbackend = \"sim\"\n[haptic.controller]\nkp = 2\nbogus = 1\n");
  Settings file(t, "");
  EXPECT_EQ(file.path("haptic"), "haptic");
  const toml::table& h = file.table("haptic");
  Settings hs(h, file.path("haptic"));
  EXPECT_EQ(hs.path("controller"), "haptic.controller");
  EXPECT_TRUE(hs.table("absent").empty());
  Settings cs(hs.table("controller"), hs.path("controller"));
  EXPECT_EQ(cs.vec3("kp", Eigen::Vector3d::Zero(), 0, 50), Eigen::Vector3d::Constant(2));
  EXPECT_THAT([&] { cs.finish(); }, ThrowsMessage<Error>(StrEq("haptic.controller.bogus: unknown key (known: kp)")));
  EXPECT_THAT([&] { hs.finish(); },
              ThrowsMessage<Error>(StrEq("haptic.backend: unknown key (known: absent, controller)")));
  EXPECT_EQ(refusal("controller = 5", [](Settings& r) { r.table("controller"); }),
            "role.backend.controller = 5: expected a table");
  EXPECT_EQ(refusal("c = {a = 1}", [](Settings& r) { r.integer("c", 0, 0, 1); }),
            "role.backend.c = {...}: expected an integer 0..1");
  const toml::table top = toml::parse("calibrate = 3");
  Settings top_level(top, "");
  EXPECT_THAT([&] { (void)top_level.table("calibrate"); },
              ThrowsMessage<Error>(StrEq("calibrate = 3: expected a table")));
  EXPECT_EQ(file.raw("absent"), nullptr);
  EXPECT_NE(file.raw("haptic"), nullptr);
  EXPECT_EQ(file.prefix(), "");
}

TEST(Settings, RefuseNamesTheKeyAndTheValueAsWritten) {
  EXPECT_EQ(refusal("address = \"10.0.0.300\"", [](Settings& r) { r.refuse("address", "an IPv4 address"); }),
            "role.backend.address = \"10.0.0.300\": expected an IPv4 address");
  EXPECT_EQ(refusal("", [](Settings& r) { r.refuse("address", "an IPv4 address"); }),
            "role.backend.address = (missing): expected an IPv4 address");
  EXPECT_EQ(refusal("on = false", [](Settings& r) { r.refuse("on", "true"); }),
            "role.backend.on = false: expected true");
  EXPECT_EQ(refusal("d = 1979-05-27", [](Settings& r) { r.refuse("d", "a number"); }),
            "role.backend.d = 1979-05-27: expected a number");
  EXPECT_EQ(refusal("x = 1e20", [](Settings& r) { r.refuse("x", "less"); }), "role.backend.x = 1e+20: expected less");
  EXPECT_EQ(refusal("x = -0.0", [](Settings& r) { r.refuse("x", "more"); }), "role.backend.x = -0.0: expected more");
}

TEST(Settings, OneRangeCheckForValuesAlreadyRead) {
  EXPECT_TRUE(in_range(1.0, 1, 2));
  EXPECT_TRUE(in_range(2.0, 1, 2));
  EXPECT_TRUE(in_range(int64_t{4}, 0, 4));
  EXPECT_FALSE(in_range(int64_t{5}, 0, 4));
  EXPECT_FALSE(in_range(2.0000001, 1, 2));
  EXPECT_FALSE(in_range(NAN, -INFINITY, INFINITY));
  EXPECT_FALSE(in_range(INFINITY, -INFINITY, INFINITY));
  EXPECT_THAT([] { check_range("trajectory.df_n", -1, 0.05, 10); },
              ThrowsMessage<Error>(StrEq("trajectory.df_n = -1: expected 0.05..10")));
  EXPECT_THAT([] { check_range("trajectory.df_n", NAN, 0.05, 10); },
              ThrowsMessage<Error>(StrEq("trajectory.df_n = nan: expected 0.05..10")));
  EXPECT_NO_THROW(check_range("trajectory.df_n", 0.05, 0.05, 10));
  EXPECT_THAT([] { check_range("haptic.controller.kp", Eigen::Vector3d(1, 60, 2), 0, 50); },
              ThrowsMessage<Error>(StrEq("haptic.controller.kp = [1, 60, 2]: expected each 0..50")));
  EXPECT_THAT([] { check_range("x", Eigen::Vector3d(1, 2, INFINITY), 0, 50); },
              ThrowsMessage<Error>(StrEq("x = [1, 2, inf]: expected each 0..50")));
  EXPECT_EQ(fmt_number(1e9), "1000000000");
  EXPECT_EQ(fmt_number(390.625), "390.625");
  EXPECT_EQ(fmt_number(1.0 / 3), "0.3333333333");
  EXPECT_EQ(range_text(1.0, 1e6, "us"), "1..1000000 us");
  EXPECT_EQ(range_text(int64_t{0}, int64_t{0xffffffff}), "0..4294967295");
}

}  // namespace
}  // namespace nf
