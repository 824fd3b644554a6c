#include "drivers/camera/v4l2_logic.h"

#include <linux/videodev2.h>

#include <algorithm>
#include <cmath>
#include <sstream>

#include "common/error.h"

namespace nf::camera {

std::string fourcc_name(uint32_t f) {
  std::string s(4, ' ');
  for (int i = 0; i < 4; ++i) {
    const char c = char((f >> (8 * i)) & 0xff);
    s[size_t(i)] = (c >= 32 && c < 127) ? c : '?';
  }
  return s;
}

uint32_t fourcc_from_name(const std::string& n) {
  if (n.size() != 4) return 0;
  return v4l2_fourcc(uint32_t(uint8_t(n[0])), uint32_t(uint8_t(n[1])), uint32_t(uint8_t(n[2])),
                     uint32_t(uint8_t(n[3])));
}

namespace {
bool size_fits(const V4l2SizeOffer& o, int w, int h) {
  const auto fits = [](uint32_t v, uint32_t lo, uint32_t hi, uint32_t step) {
    return v >= lo && v <= hi && (step == 0 || (v - lo) % step == 0);
  };
  return w > 0 && h > 0 && fits(uint32_t(w), o.min_width, o.max_width, o.step_width) &&
         fits(uint32_t(h), o.min_height, o.max_height, o.step_height);
}

bool fps_fits(const V4l2SizeOffer& o, double fps, double* exact) {
  for (double f : o.fps)
    if (std::abs(f - fps) <= 0.005 * fps) {
      *exact = f;
      return true;
    }
  if (o.max_fps > 0 && fps >= o.min_fps * 0.995 && fps <= o.max_fps * 1.005) {
    *exact = fps;
    return true;
  }
  return false;
}
}  // namespace

V4l2FormatChoice choose_v4l2_format(const std::vector<V4l2SizeOffer>& offers,
                                    const V4l2FormatRequest& req, const std::string& device) {
  for (uint32_t want : req.preference)
    for (const V4l2SizeOffer& o : offers) {
      double fps = 0;
      if (o.fourcc == want && size_fits(o, req.width, req.height) && fps_fits(o, req.fps, &fps))
        return {want, req.width, req.height, fps};
    }
  std::ostringstream msg;
  msg << "camera.v4l2.device = \"" << device << "\": no ";
  for (size_t i = 0; i < req.preference.size(); ++i)
    msg << (i ? "/" : "") << fourcc_name(req.preference[i]);
  msg << " mode at " << req.width << "x" << req.height << " and " << req.fps
      << " fps; the device offers:";
  if (offers.empty()) msg << " nothing";
  for (const V4l2SizeOffer& o : offers) {
    msg << " " << fourcc_name(o.fourcc) << " ";
    if (o.min_width == o.max_width && o.min_height == o.max_height)
      msg << o.min_width << "x" << o.min_height;
    else
      msg << o.min_width << ".." << o.max_width << "x" << o.min_height << ".." << o.max_height;
    msg << "@";
    for (size_t i = 0; i < o.fps.size(); ++i) msg << (i ? "," : "") << o.fps[i];
    if (o.max_fps > 0) msg << o.min_fps << ".." << o.max_fps;
    msg << ";";
  }
  throw Error(msg.str());
}

namespace {
const V4l2ControlInfo* find(const std::vector<V4l2ControlInfo>& a, uint32_t id) {
  for (const V4l2ControlInfo& c : a)
    if (c.id == id && !c.disabled) return &c;
  return nullptr;
}
bool has_item(const V4l2ControlInfo& c, int32_t v) {
  return std::find(c.menu_items.begin(), c.menu_items.end(), v) != c.menu_items.end();
}
// Nearest value on the control's grid; throws when the request is off its range.
int32_t on_grid(const V4l2ControlInfo& c, double v, const char* key, double unit,
                const char* unit_name) {
  if (v < c.minimum * unit - 0.5 * unit || v > c.maximum * unit + 0.5 * unit) {
    std::ostringstream m;
    m << "camera.v4l2." << key << " = " << v << ": expected the device range "
      << c.minimum * unit << ".." << c.maximum * unit << " " << unit_name;
    throw Error(m.str());
  }
  const int32_t step = std::max<int32_t>(c.step, 1);
  const double steps = std::round((v / unit - c.minimum) / step);
  return std::clamp(int32_t(c.minimum + int32_t(steps) * step), c.minimum, c.maximum);
}
}  // namespace

V4l2ControlPlan plan_v4l2_controls(const std::vector<V4l2ControlInfo>& a,
                                   const V4l2ControlRequest& req) {
  V4l2ControlPlan p;
  // 1. automatic modes off
  bool manual_exposure = false;
  if (const V4l2ControlInfo* c = find(a, V4L2_CID_EXPOSURE_AUTO)) {
    if (!c->menu || has_item(*c, V4L2_EXPOSURE_MANUAL)) {
      p.sets.push_back({c->id, V4L2_EXPOSURE_MANUAL, "exposure_auto = manual"});
      manual_exposure = true;
    } else if (has_item(*c, V4L2_EXPOSURE_SHUTTER_PRIORITY)) {
      p.sets.push_back({c->id, V4L2_EXPOSURE_SHUTTER_PRIORITY,
                        "exposure_auto = shutter priority (fixed exposure, auto iris)"});
      manual_exposure = true;
    } else {
      p.notes.push_back("exposure: the device offers no manual mode; it stays automatic");
    }
  } else if (find(a, V4L2_CID_EXPOSURE_ABSOLUTE) != nullptr) {
    manual_exposure = true;  // no auto switch: the absolute control is always in effect
  } else {
    p.notes.push_back("exposure: the device has no exposure control");
  }
  if (const V4l2ControlInfo* c = find(a, V4L2_CID_EXPOSURE_AUTO_PRIORITY))
    p.sets.push_back({c->id, 0, "exposure_auto_priority = 0 (keep the frame rate)"});
  if (const V4l2ControlInfo* c = find(a, V4L2_CID_AUTO_WHITE_BALANCE))
    p.sets.push_back({c->id, 0, "white_balance_auto = 0"});
  if (const V4l2ControlInfo* c = find(a, V4L2_CID_AUTOGAIN))
    p.sets.push_back({c->id, 0, "autogain = 0"});

  // 2. values
  const V4l2ControlInfo* abs_exp = find(a, V4L2_CID_EXPOSURE_ABSOLUTE);
  if (req.exposure_us) {
    if (manual_exposure && abs_exp != nullptr) {
      // V4L2_CID_EXPOSURE_ABSOLUTE counts 100 us units.
      const int32_t v = on_grid(*abs_exp, *req.exposure_us, "exposure_us", 100.0, "us");
      p.sets.push_back({abs_exp->id, v, "exposure_absolute = " + std::to_string(v) + " x 100 us"});
      p.exposure_us = v * 100.0;
    } else {
      p.notes.push_back("exposure_us: the device cannot fix the exposure; request ignored");
    }
  } else if (manual_exposure && abs_exp != nullptr) {
    p.exposure_us = abs_exp->default_value * 100.0;  // manual at the device default
    p.notes.push_back("exposure_us not set: manual exposure at the device default " +
                      std::to_string(abs_exp->default_value * 100) + " us");
  }
  if (req.white_balance_k) {
    if (const V4l2ControlInfo* c = find(a, V4L2_CID_WHITE_BALANCE_TEMPERATURE)) {
      const int32_t v = on_grid(*c, *req.white_balance_k, "white_balance_k", 1.0, "K");
      p.sets.push_back({c->id, v, "white_balance_temperature = " + std::to_string(v) + " K"});
    } else {
      p.notes.push_back("white_balance_k: the device has no colour temperature control");
    }
  }
  if (req.gain) {
    if (const V4l2ControlInfo* c = find(a, V4L2_CID_GAIN)) {
      const int32_t v = on_grid(*c, *req.gain, "gain", 1.0, "(device units)");
      p.sets.push_back({c->id, v, "gain = " + std::to_string(v)});
    } else {
      p.notes.push_back("gain: the device has no gain control");
    }
  }
  return p;
}

V4l2Stamp v4l2_mid_exposure(uint32_t flags, int64_t buffer_ns, int64_t dequeue_ns,
                            double exposure_us, double readout_us) {
  const int64_t half = int64_t(std::llround(exposure_us * 500.0));
  const int64_t readout = int64_t(std::llround(readout_us * 1000.0));
  const bool mono =
      (flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  if (!mono) return {dequeue_ns - readout - half, false};
  if ((flags & V4L2_BUF_FLAG_TSTAMP_SRC_MASK) == V4L2_BUF_FLAG_TSTAMP_SRC_SOE)
    return {buffer_ns + half, true};
  return {buffer_ns - readout - half, true};
}

}  // namespace nf::camera
