// Over 500 lines on purpose: one renderer (subject drawing, tissue colour model, per-pixel
// lag assignment, lighting, noise) whose parts share the subject's private geometry. The
// population families are in family.cpp, the tissue dynamics in tissue.cpp.
// Subject generation and rendering of the phantom finger.
#include "tools/phantom/phantom.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <list>

#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "tools/phantom/rng.h"

namespace nf::phantom {
namespace {

using detail::derive_seed;
using detail::uniform;

constexpr double kPi = 3.14159265358979323846;
// Distance (in sigmoid widths) from the centre to the points where the logistic
// slope is 1/5 of its maximum: s(1-s) = 0.05.
constexpr double kFifthSlope = 2.8872;

double smoothstep(double e0, double e1, double x) {
  double t = (x - e0) / (e1 - e0);
  t = std::clamp(t, 0.0, 1.0);
  return t * t * (3 - 2 * t);
}

// Smooth random field in finger coordinates, roughly in [-1, 1].
struct Field {
  struct Wave {
    double kx, ky, phase, amp;
  };
  std::array<Wave, 6> waves{};
  double norm = 1;

  Field() = default;
  Field(std::mt19937_64& g, double min_wavelength, double max_wavelength) {
    double sum2 = 0;
    for (auto& w : waves) {
      const double lambda = uniform(g, min_wavelength, max_wavelength);
      const double dir = uniform(g, 0, 2 * kPi);
      w.kx = 2 * kPi / lambda * std::cos(dir);
      w.ky = 2 * kPi / lambda * std::sin(dir);
      w.phase = uniform(g, 0, 2 * kPi);
      w.amp = uniform(g, 0.5, 1.0);
      sum2 += w.amp * w.amp;
    }
    norm = 1.0 / (1.6 * std::sqrt(sum2 / 2));  // ~ +-1 at 1.6 sd
  }
  double operator()(double u, double v) const {
    double s = 0;
    for (const auto& w : waves) s += w.amp * std::cos(w.kx * u + w.ky * v + w.phase);
    return std::clamp(s * norm, -1.0, 1.0);
  }
};

// A Field tabulated over a raster whose u depends on the column and v on the row:
// cos(a + b) = cos a cos b - sin a sin b makes each pixel a few multiply-adds.
class GridField {
 public:
  GridField(const Field& f, const std::vector<double>& column_u) : f_(f), n_(column_u.size()) {
    cu_.resize(6 * n_);
    su_.resize(6 * n_);
    for (size_t w = 0; w < 6; ++w)
      for (size_t x = 0; x < n_; ++x) {
        cu_[w * n_ + x] = std::cos(f_.waves[w].kx * column_u[x]);
        su_[w * n_ + x] = std::sin(f_.waves[w].kx * column_u[x]);
      }
  }
  void row(double v) {
    for (size_t w = 0; w < 6; ++w) {
      const double b = f_.waves[w].ky * v + f_.waves[w].phase;
      cr_[w] = f_.waves[w].amp * std::cos(b);
      sr_[w] = f_.waves[w].amp * std::sin(b);
    }
  }
  double operator()(int x) const {
    double s = 0;
    const auto xi = static_cast<size_t>(x);
    for (size_t w = 0; w < 6; ++w) s += cu_[w * n_ + xi] * cr_[w] - su_[w * n_ + xi] * sr_[w];
    return std::clamp(s * f_.norm, -1.0, 1.0);
  }

 private:
  Field f_;
  size_t n_;
  std::vector<double> cu_, su_;
  std::array<double, 6> cr_{}, sr_{};
};

// Lattice value noise in finger coordinates (resolution independent), in [-1, 1].
double lattice_noise(double x, double y, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  auto h = [seed](int64_t a, int64_t b) {
    uint64_t s = seed ^ (static_cast<uint64_t>(a) * 0x9E3779B97F4A7C15ULL) ^
                 (static_cast<uint64_t>(b) * 0xC2B2AE3D27D4EB4FULL);
    return static_cast<double>(detail::splitmix64(s) >> 11) * 0x1.0p-52 - 1.0;
  };
  const double tx = smoothstep(0, 1, x - fx), ty = smoothstep(0, 1, y - fy);
  const double a = h(ix, iy), b = h(ix + 1, iy), c = h(ix, iy + 1), d = h(ix + 1, iy + 1);
  return (a * (1 - tx) + b * tx) * (1 - ty) + (c * (1 - tx) + d * tx) * ty;
}

RegionResponse region(std::mt19937_64& g, double on_lo, double on_hi, double sat_lo,
                      double sat_hi, double spread_lo, double spread_hi, double amp_lo,
                      double amp_hi) {
  RegionResponse r;
  r.onset_n = uniform(g, on_lo, on_hi);
  r.saturation_n = uniform(g, sat_lo, sat_hi);
  r.spread_n = uniform(g, spread_lo, spread_hi);
  r.amplitude_dn = uniform(g, amp_lo, amp_hi);
  return r;
}

double superellipse_radius(double s, double r, double p) {
  return std::pow(std::pow(std::abs(s), p) + std::pow(std::abs(r), p), 1.0 / p);
}

float logistic(float z) { return 1.0f / (1.0f + std::exp(-z)); }
float soft_plus(float x) { return 0.5f * (x + std::sqrt(x * x + 0.25f)); }

}  // namespace

Subject make_subject(int index, uint64_t seed) {
  if (index < 0) throw nf::Error("phantom: subject index must be >= 0");
  std::mt19937_64 g(derive_seed(seed, 0x5b1ec7ULL + static_cast<uint64_t>(index)));
  Subject s;
  s.index = index;
  s.population_seed = seed;
  char id[16];
  std::snprintf(id, sizeof id, "P%02d", index);
  s.id = id;

  s.finger_width_frac = uniform(g, 0.41, 0.49);
  s.cap_elongation = uniform(g, 1.0, 1.25);
  s.nail_half_width = uniform(g, 0.58, 0.70);
  s.nail_half_length = uniform(g, 0.78, 0.95);
  const double free_edge_v = s.cap_elongation - uniform(g, 0.25, 0.38);
  s.nail_center_v = free_edge_v - s.nail_half_length;
  s.nail_exponent = uniform(g, 2.3, 3.0);
  s.lunula_depth = uniform(g, 0.25, 0.42);
  s.free_edge_width = uniform(g, 0.07, 0.13);

  const double tone = uniform(g, 0.0, 0.7);  // 0 light .. 1 dark
  const std::array<double, 3> light{214, 162, 140}, dark{150, 102, 78};
  for (int c = 0; c < 3; ++c) s.skin_rgb[c] = light[c] + tone * (dark[c] - light[c]);
  const std::array<double, 3> nail_tint{1.01, 0.87, 0.93};
  const std::array<double, 3> white{236, 216, 206};
  const double edge_brightness = uniform(g, 0.95, 1.02);
  const std::array<double, 3> edge{232, 220, 206};
  for (int c = 0; c < 3; ++c) {
    s.nail_rgb[c] = std::min(250.0, s.skin_rgb[c] * nail_tint[c]);
    s.lunula_rgb[c] = 0.45 * s.skin_rgb[c] + 0.55 * white[c];
    s.free_edge_rgb[c] = std::min(250.0, edge[c] * edge_brightness);
  }
  s.background_dn = uniform(g, 12, 20);

  s.distal = region(g, 2.0, 3.0, 5.0, 6.0, 0.3, 0.6, 28, 45);
  s.distal.pull_gain = uniform(g, 0.3, 0.5);
  s.middle = region(g, 0.0, 0.8, 1.6, 3.0, 0.15, 0.35, -26, -14);
  s.middle.pull_gain = uniform(g, 0.15, 0.3);
  s.skin = region(g, 3.0, 5.0, 8.0, 10.0, 0.4, 0.7, 22, 36);
  s.skin.pull_gain = uniform(g, 0.1, 0.2);
  s.skin.push_gain = uniform(g, 0.1, 0.2);
  s.skin.lateral_gain = uniform(g, 0.08, 0.15);
  s.proximal_skin = region(g, 0.5, 1.5, 3.5, 5.0, 0.2, 0.4, -12, -6);
  s.proximal_skin.pull_gain = uniform(g, 0.15, 0.3);

  s.shear_x_amp_dn = uniform(g, 9, 15);
  s.shear_y_amp_dn = uniform(g, 8, 13);
  s.shear_x_scale_n = uniform(g, 5.5, 8.0);
  s.shear_y_scale_n = uniform(g, 5.5, 8.0);
  s.tau_s = uniform(g, 0.15, 0.30);
  s.heart_rate_hz = uniform(g, 1.0, 1.4);
  s.pulse_amp = uniform(g, 0.005, 0.010);
  s.texture_seed = g();
  return s;
}

// ---------------------------------------------------------------------------------

namespace {

// One pixel's share of a regional sigmoid.
struct SigmoidEntry {
  int32_t pixel;  // index into the finger pixel list
  float amp, x0, inv_w, s0, kx, kyn, kyp;
};

}  // namespace

struct Renderer::Impl {
  Subject subject;
  size_t lag_elements = 1;
  cv::Size size;
  int margin = 0;
  cv::Size canon_size;
  double half_width_px = 0;
  cv::Point2d nail_center;  // nominal, output coordinates
  cv::Point2d tip;          // nominal, output coordinates

  cv::Mat canon_static;  // CV_32FC3 background; finger pixels are overwritten per frame
  cv::Mat canon_labels;  // CV_8U
  // Finger pixels (structure of arrays).
  std::vector<int32_t> offset;  // pixel index into the canonical image
  std::vector<float> base_r, base_g, base_b, bg_part, pulse_w, shear_x, shear_y;
  std::vector<SigmoidEntry> sigmoids;
  // Per finger pixel: the two lag elements bracketing its τ and the weight of the second.
  std::vector<uint8_t> lag_lo, lag_hi;
  std::vector<float> lag_w, pixel_tau;
  std::array<float, 256> noise_sd{};

  void build();
  void assign_lags(const std::vector<double>& log_tau, const std::vector<float>& slow_field);
  // Everything after the green change dg (one value per finger pixel): pulse, albedo,
  // warp, defocus, gain, noise, quantisation.
  cv::Mat finish(const std::vector<float>& dg, const Pose& pose, double t_s, double light_gain,
                 uint64_t noise_seed, const RenderOptions& opt) const;
  cv::Matx23d warp(const Pose& pose) const;  // canonical -> output
  cv::Point2d map(const Pose& pose, cv::Point2d p_nominal) const;
};

Geometry nominal_geometry(const Subject& S, cv::Size size) {
  const int W = size.width, H = size.height;
  if (W < 32 || H < 32 || W > 8192 || H > 8192)
    throw nf::Error("phantom: image size must be within 32x32 .. 8192x8192, got " +
                    std::to_string(W) + "x" + std::to_string(H));
  Geometry g;
  g.size = size;
  const double base = std::min<double>(W, H * 4.0 / 3.0);
  const double R = S.finger_width_frac * base / 2.0;
  g.half_width_px = R;
  const double axis_x = (W - 1) / 2.0 + S.axis_offset_frac * W;
  const double cap_y = S.tip_margin_frac * H + S.cap_elongation * R;
  g.tip_px = {axis_x, cap_y - S.cap_elongation * R};
  g.nail_center_px = {axis_x, cap_y - S.nail_center_v * R};
  return g;
}

cv::Point2d apply_pose(const Geometry& g, const Pose& pose, cv::Point2d p) {
  const double a = pose.angle_deg * kPi / 180.0;
  const double c = std::cos(a) * pose.scale, s = std::sin(a) * pose.scale;
  const double x = p.x - g.nail_center_px.x, y = p.y - g.nail_center_px.y;
  return {g.nail_center_px.x + c * x + s * y + pose.dx * g.size.width,
          g.nail_center_px.y - s * x + c * y + pose.dy * g.size.width};
}

cv::Matx23d Renderer::Impl::warp(const Pose& pose) const {
  const double a = pose.angle_deg * kPi / 180.0;
  const double c = std::cos(a) * pose.scale, s = std::sin(a) * pose.scale;
  // Output = A (p_canon - margin - nail_center) + nail_center + T.
  const cv::Point2d t(pose.dx * size.width, pose.dy * size.width);
  const double px = nail_center.x + margin, py = nail_center.y + margin;
  return {c, s, nail_center.x + t.x - (c * px + s * py),
          -s, c, nail_center.y + t.y - (-s * px + c * py)};
}

cv::Point2d Renderer::Impl::map(const Pose& pose, cv::Point2d p) const {
  const cv::Matx23d m = warp(pose);
  const double x = p.x + margin, y = p.y + margin;
  return {m(0, 0) * x + m(0, 1) * y + m(0, 2), m(1, 0) * x + m(1, 1) * y + m(1, 2)};
}

void Renderer::Impl::build() {
  const Subject& S = subject;
  const Geometry geo = nominal_geometry(S, size);
  const int W = size.width, H = size.height;
  const double R = geo.half_width_px;
  half_width_px = R;
  tip = geo.tip_px;
  nail_center = geo.nail_center_px;
  margin = static_cast<int>(std::ceil(0.35 * std::max(W, H)));
  canon_size = cv::Size(W + 2 * margin, H + 2 * margin);
  const double axis_x = tip.x;
  const double k = S.cap_elongation;
  const double cap_y = tip.y + k * R;

  const double an = S.nail_half_width, bn = S.nail_half_length, vn = S.nail_center_v;
  const double p = S.nail_exponent, ld = S.lunula_depth;
  const double fe = S.free_edge_visible ? S.free_edge_width : 0.0;
  const bool lunula_on = S.lunula_visible && ld > 0;

  // Per-subject fixed random structure.
  std::mt19937_64 g(derive_seed(S.texture_seed, 1));
  std::array<Field, 16> F;
  for (auto& f : F) f = Field(g, 0.6, 2.0);
  const Field bg_field(g, 2.0, 5.0);
  std::vector<double> col_u(static_cast<size_t>(canon_size.width)), col_bg(col_u.size());
  for (int xc = 0; xc < canon_size.width; ++xc) {
    col_u[static_cast<size_t>(xc)] = (xc - margin - axis_x) / R;
    col_bg[static_cast<size_t>(xc)] = xc / R;
  }
  std::vector<GridField> Fg;
  for (const auto& f : F) Fg.emplace_back(f, col_u);
  GridField bg_grid(bg_field, col_bg);
  const double ridge_freq = uniform(g, 6.0, 9.0), ridge_phase = uniform(g, 0, 2 * kPi);
  std::array<double, 4> crease_phase{};
  for (auto& c : crease_phase) c = uniform(g, 0, 2 * kPi);
  const uint64_t tex_seed1 = g(), tex_seed2 = g();

  // Region classification of one point.
  struct Point {
    bool finger, nail, lunula, free_edge;
  };
  auto classify = [&](double u, double v) {
    Point pt{};
    pt.finger = v <= 0 ? std::abs(u) <= 1.0 : (u * u + (v / k) * (v / k)) <= 1.0;
    if (!pt.finger) return pt;
    const double s = u / an, r = (v - vn) / bn;
    pt.nail = std::pow(std::abs(s), p) + std::pow(std::abs(r), p) <= 1.0;
    if (!pt.nail) return pt;
    if (lunula_on) {
      const double ls = s / 0.62, lr = (r + 1.0) / ld;
      pt.lunula = ls * ls + lr * lr <= 1.0;
    }
    const double r_edge = std::pow(std::max(0.0, 1.0 - std::pow(std::abs(s), p)), 1.0 / p);
    pt.free_edge = fe > 0 && r > std::max(r_edge - fe, 0.55);  // white margin at the tip only
    return pt;
  };

  // Lower bound on the distance (finger half-widths) to any class boundary; 0 where
  // unsure (free edge).
  auto boundary_distance = [&](double u, double v) {
    double d = v <= 0 ? std::abs(1.0 - std::abs(u))
                      : std::abs(std::sqrt(u * u + (v / k) * (v / k)) - 1.0) * std::min(1.0, k);
    const double s = u / an, r = (v - vn) / bn;
    const double rho_n = superellipse_radius(s, r, p);
    d = std::min(d, 0.8 * std::abs(rho_n - 1.0) * std::min(an, bn));
    if (rho_n < 1.0) {
      if (r > 0.3) return 0.0;
      if (!lunula_on) return d;
      const double ls = s / 0.62, lr = (r + 1.0) / ld;
      d = std::min(d, 0.8 * std::abs(std::sqrt(ls * ls + lr * lr) - 1.0) * std::min(0.62 * an, ld * bn));
    }
    return d;
  };

  canon_static = cv::Mat(canon_size, CV_32FC3);
  canon_labels = cv::Mat(canon_size, CV_8U, cv::Scalar(0));
  const cv::Point2d bg_center(canon_size.width / 2.0, canon_size.height / 2.0);
  const double bg_radius = std::hypot(W, H) / 2.0;
  std::vector<float> flat_bg(static_cast<size_t>(canon_size.area()));
  for (int y = 0; y < canon_size.height; ++y) {
    auto* row = canon_static.ptr<cv::Vec3f>(y);
    bg_grid.row(y / R);
    for (int x = 0; x < canon_size.width; ++x) {
      const double rr = std::hypot(x - bg_center.x, y - bg_center.y) / bg_radius;
      const double b = S.background_dn *
                       (0.85 + 0.25 * std::exp(-rr * rr) + 0.08 * bg_grid(x));
      row[x] = cv::Vec3f(static_cast<float>(b * 1.05), static_cast<float>(b),
                         static_cast<float>(b * 0.95));
      flat_bg[static_cast<size_t>(y) * canon_size.width + x] = static_cast<float>(b);
    }
  }

  constexpr int kSub = 4;
  const double sd_x = S.skin.lateral_gain;
  std::vector<double> log_tau;
  std::vector<float> slow_field;
  for (int yc = 0; yc < canon_size.height; ++yc) {
    const double y = yc - margin;
    const double v_c = (cap_y - y) / R;
    if (v_c > k + 0.05) continue;
    for (auto& f : Fg) f.row(v_c);
    for (int xc = 0; xc < canon_size.width; ++xc) {
      const double x = xc - margin;
      const double u = (x - axis_x) / R;
      if (std::abs(u) > 1.05) continue;
      const double v = v_c;
      // Supersampled coverage of the classes.
      int n_finger = 0, n_nail = 0, n_lunula = 0, n_edge = 0;
      // Supersample only near a class boundary (conservative distance estimate).
      const int sub = boundary_distance(u, v) * R > 1.2 ? 1 : kSub;
      for (int sy = 0; sy < sub; ++sy)
        for (int sx = 0; sx < sub; ++sx) {
          const double uu = u + ((sx + 0.5) / sub - 0.5) / R;
          const double vv = v - ((sy + 0.5) / sub - 0.5) / R;
          const Point pt = classify(uu, vv);
          n_finger += pt.finger;
          n_nail += pt.nail;
          n_lunula += pt.lunula;
          n_edge += pt.free_edge && !pt.lunula;
        }
      if (n_finger == 0) continue;
      const double cov = n_finger / double(sub * sub);
      const double nf_ = n_nail / double(n_finger);         // nail share of finger part
      const double lf = n_lunula / double(n_finger);
      const double ff = n_edge / double(n_finger);
      const double core = std::max(0.0, nf_ - lf - ff);     // responsive nail share
      const double skin_share = 1.0 - nf_;

      const double s = u / an, r = (v - vn) / bn;
      const double rho_n = superellipse_radius(s, r, p);
      const double dn = std::max(0.0, (rho_n - 1.0) * std::min(an, bn));  // to nail
      const double r_edge =
          std::pow(std::max(0.0, 1.0 - std::pow(std::min(1.0, std::abs(s)), p)), 1.0 / p);
      const double re = r_edge - fe;

      // Shading of a capsule-shaped finger under dome light.
      const double rho = v <= 0 ? std::abs(u) : std::sqrt(u * u + (v / k) * (v / k));
      const double nz = std::sqrt(std::max(0.0, 1.0 - rho * rho));
      double shade = 0.62 + 0.38 * std::sqrt(nz);
      if (S.light_tilt != 0) {  // a directional component on top of the dome
        const double az = S.light_azimuth_deg * kPi / 180.0;
        const double n_v = v <= 0 ? 0.0 : v / k;
        shade *= std::max(0.2, 1.0 + S.light_tilt * (std::cos(az) * u + std::sin(az) * n_v));
      }

      // Texture: skin grain, nail ridges, skin creases, nail fold.
      const double tg = S.texture_gain;
      const double grain = (0.022 * lattice_noise(u / 0.05, v / 0.05, tex_seed1) +
                            0.018 * lattice_noise(u / 0.13, v / 0.13, tex_seed2)) * tg;
      double skin_tex = 1.0 + grain;
      const double base_v = vn - bn;  // nail base (proximal end) on the axis
      for (int j = 0; j < 4; ++j) {
        const double vj = base_v - 0.35 - 0.13 * j + 0.03 * std::sin(3.0 * u + crease_phase[j]);
        const double dj = (v - vj) / 0.022;
        skin_tex -= (0.09 - 0.015 * j) * std::exp(-dj * dj) * (1.0 - smoothstep(0.6, 0.95, std::abs(u))) * tg;
      }
      skin_tex *= 1.0 - 0.14 * std::exp(-dn / 0.035);  // nail fold / cuticle line
      const double nail_tex = 1.0 + 0.5 * grain + 0.012 * tg * std::sin(2 * kPi * ridge_freq * s + ridge_phase);

      std::array<double, 3> alb{};
      for (int c = 0; c < 3; ++c)
        alb[c] = skin_share * S.skin_rgb[c] * skin_tex +
                 core * S.nail_rgb[c] * nail_tex + lf * S.lunula_rgb[c] * nail_tex +
                 ff * S.free_edge_rgb[c];

      const float bgv = flat_bg[static_cast<size_t>(yc) * canon_size.width + xc];
      const double lit = cov * shade;
      offset.push_back(yc * canon_size.width + xc);
      base_r.push_back(static_cast<float>(lit * alb[0]));
      base_g.push_back(static_cast<float>(lit * alb[1]));
      base_b.push_back(static_cast<float>(lit * alb[2]));
      bg_part.push_back(static_cast<float>((1.0 - cov) * bgv));

      // Regional weights.
      const double wd = smoothstep(re - 0.50, re - 0.22, r);
      const double wm = smoothstep(-0.8, -0.5, r) * (1.0 - smoothstep(0.15, 0.45, r)) * (1.0 - wd);
      const double w_distal = core * wd;
      const double w_middle = core * wm;
      const double ring = std::exp(-dn / 0.45);
      const double prox = (1.0 - smoothstep(vn - bn * 0.8, vn - bn * 0.55, v)) *
                          (1.0 - smoothstep(an * 0.7, an * 1.2, std::abs(u)));
      const double w_skin = skin_share * ring * (1.0 - prox);
      const double w_prox = skin_share * prox * std::exp(-dn / 0.6);
      const double lateral = smoothstep(an * 0.6, an * 1.1, std::abs(u));
      const double side_u = std::tanh(u / 0.25), side_s = std::tanh(s / 0.25);

      // Shear patterns (000 §IV-B), odd in the shear component.
      const double px_nail = -side_s * (wd - 0.9 * wm) * core;
      const double px_skin = -side_u * ring * skin_share * lateral;
      const double g_um = smoothstep(-0.1, 0.1, r) * (1.0 - smoothstep(0.35, 0.55, r));
      const double g_prox = smoothstep(-0.95, -0.75, r) * (1.0 - smoothstep(-0.5, -0.3, r));
      const double py_nail = (g_um - 0.8 * wd - 0.8 * g_prox) * core;
      const double distal_skin = skin_share * smoothstep(vn + bn * 0.9, vn + bn * 1.05, v) * ring;
      const double py_skin = -0.7 * distal_skin + 0.3 * skin_share * ring * lateral;
      shear_x.push_back(static_cast<float>(lit * S.shear_x_amp_dn *
                                           (px_nail + px_skin) * (1.0 + 0.25 * Fg[12](xc))));
      shear_y.push_back(static_cast<float>(lit * S.shear_y_amp_dn * (py_nail + py_skin) *
                                           (1.0 + 0.25 * Fg[13](xc))));
      pulse_w.push_back(static_cast<float>(core * 1.0 + skin_share * 0.6 + lf * 0.15));

      const auto pixel = static_cast<int32_t>(offset.size() - 1);
      auto add = [&](const RegionResponse& rr, double weight, const GridField& fa,
                     const GridField& fb, const GridField& fc, double kx) {
        if (std::abs(rr.amplitude_dn * weight * lit) < 0.04) return;
        const double amp = rr.amplitude_dn * weight * lit * (1.0 + 0.3 * fc(xc));
        const double on = rr.onset_n + rr.spread_n * fa(xc);
        const double sat = std::max(rr.saturation_n + rr.spread_n * fb(xc), on + 0.8);
        const double x0 = 0.5 * (on + sat);
        const double inv_w = 2.0 * kFifthSlope / (sat - on);
        SigmoidEntry e{};
        e.pixel = pixel;
        e.amp = static_cast<float>(amp);
        e.x0 = static_cast<float>(x0);
        e.inv_w = static_cast<float>(inv_w);
        e.s0 = logistic(static_cast<float>(-x0 * inv_w));
        e.kx = static_cast<float>(kx);
        e.kyn = static_cast<float>(rr.pull_gain);
        e.kyp = static_cast<float>(rr.push_gain);
        sigmoids.push_back(e);
      };
      add(S.distal, w_distal, Fg[0], Fg[1], Fg[2], 0.0);
      add(S.middle, w_middle, Fg[3], Fg[4], Fg[5], 0.0);
      add(S.skin, w_skin, Fg[6], Fg[7], Fg[8], -sd_x * side_u);
      add(S.proximal_skin, w_prox, Fg[9], Fg[10], Fg[11], 0.0);

      // The pixel's loading τ: the regions' τ mixed by response weight, a smooth field.
      if (!S.dynamics.elements.empty()) {
        const auto& D = S.dynamics;
        double sw = 0, slog = 0;
        auto mix = [&](const RegionResponse& rr, double weight, double tau) {
          const double wgt = std::abs(rr.amplitude_dn * weight);
          sw += wgt;
          slog += wgt * std::log(tau);
        };
        mix(S.distal, w_distal, D.tau_distal_s);
        mix(S.middle, w_middle, D.tau_middle_s);
        mix(S.skin, w_skin, D.tau_skin_s);
        mix(S.proximal_skin, w_prox, D.tau_proximal_s);
        const double lt = sw > 1e-9 ? slog / sw : std::log(D.tau_middle_s);
        log_tau.push_back(lt + D.tau_spread * Fg[14](xc));
        slow_field.push_back(static_cast<float>(Fg[15](xc)));
      }

      // Ground-truth label at the pixel centre.
      Region label = Region::Background;
      if (cov >= 0.5) {
        if (nf_ >= 0.5) {
          if (lf >= 0.5) label = Region::Lunula;
          else if (ff >= 0.5) label = Region::FreeEdge;
          else if (wd >= 0.6) label = Region::NailDistal;
          else if (wm >= 0.6) label = Region::NailMiddle;
          else label = Region::NailOther;
        } else if (prox * std::exp(-dn / 0.6) >= 0.5) {
          label = Region::ProximalSkin;
        } else if (ring * (1.0 - prox) >= 0.4) {
          label = Region::Skin;
        } else {
          label = Region::FingerOther;
        }
      }
      canon_labels.at<uint8_t>(yc, xc) = static_cast<uint8_t>(label);
    }
  }

  for (int i = 0; i < 256; ++i)
    noise_sd[static_cast<size_t>(i)] = static_cast<float>(std::sqrt(0.9 + 0.006 * i) * S.noise_gain);
  assign_lags(log_tau, slow_field);
}

void Renderer::Impl::assign_lags(const std::vector<double>& log_tau, const std::vector<float>& slow_field) {
  const size_t n = offset.size();
  const auto& D = subject.dynamics;
  lag_lo.assign(n, 0);
  lag_hi.assign(n, 0);
  lag_w.assign(n, 0.0f);
  pixel_tau.assign(n, static_cast<float>(subject.tau_s));
  if (D.elements.empty()) return;
  if (D.elements.size() > 255) throw nf::Error("phantom: at most 255 lag elements");
  lag_elements = D.elements.size();
  // Slow patches: the top slow_patch_share of the slow field, with a soft edge.
  float threshold = 2.0f;
  if (D.slow_patch_share > 0 && n > 0) {
    std::vector<float> sorted = slow_field;
    const auto q = static_cast<size_t>(std::clamp(1.0 - D.slow_patch_share, 0.0, 1.0) * double(n - 1));
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(q), sorted.end());
    threshold = sorted[q];
  }
  std::vector<double> le(D.elements.size());
  for (size_t k = 0; k < le.size(); ++k) le[k] = std::log(D.elements[k]);
  for (size_t i = 0; i < n; ++i) {
    double lt = log_tau[i];
    if (D.slow_patch_share > 0)
      lt += std::log(D.slow_patch_factor) * smoothstep(threshold - 0.05, threshold + 0.05, slow_field[i]);
    lt = std::clamp(lt, le.front(), le.back());
    pixel_tau[i] = static_cast<float>(std::exp(lt));
    const size_t hi = static_cast<size_t>(std::upper_bound(le.begin(), le.end(), lt) - le.begin());
    if (hi >= le.size()) {
      lag_lo[i] = lag_hi[i] = static_cast<uint8_t>(le.size() - 1);
      continue;
    }
    const size_t lo = hi == 0 ? 0 : hi - 1;
    lag_lo[i] = static_cast<uint8_t>(lo);
    lag_hi[i] = static_cast<uint8_t>(hi);
    lag_w[i] = hi == lo ? 0.0f : static_cast<float>((lt - le[lo]) / (le[hi] - le[lo]));
  }
}

Renderer::Renderer(const Subject& subject, cv::Size size) : impl_(std::make_unique<Impl>()) {
  impl_->subject = subject;
  impl_->size = size;
  impl_->build();
}
Renderer::~Renderer() = default;
Renderer::Renderer(Renderer&&) noexcept = default;
Renderer& Renderer::operator=(Renderer&&) noexcept = default;

const Subject& Renderer::subject() const { return impl_->subject; }
cv::Size Renderer::size() const { return impl_->size; }
double Renderer::half_width_px() const { return impl_->half_width_px; }
cv::Point2d Renderer::nail_center_px(const Pose& pose) const {
  return impl_->map(pose, impl_->nail_center);
}
cv::Point2d Renderer::tip_px(const Pose& pose) const { return impl_->map(pose, impl_->tip); }

cv::Mat Renderer::region_map(const Pose& pose) const {
  cv::Mat out;
  cv::warpAffine(impl_->canon_labels, out, cv::Mat(impl_->warp(pose)), impl_->size,
                 cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(0));
  return out;
}

cv::Mat Renderer::render(const Eigen::Vector3d& tissue_force_n, const Pose& pose, double t_s,
                         double light_gain, std::mt19937_64& rng, const RenderOptions& opt) const {
  const Impl& m = *impl_;
  const Subject& S = m.subject;
  const uint64_t noise_seed = rng();

  const auto fx = static_cast<float>(tissue_force_n.x());
  const auto fy = static_cast<float>(tissue_force_n.y());
  const auto fz = static_cast<float>(tissue_force_n.z());
  const float spn = soft_plus(-fy) - soft_plus(0.0f);
  const float spp = soft_plus(fy) - soft_plus(0.0f);
  const auto tx = static_cast<float>(std::tanh(tissue_force_n.x() / S.shear_x_scale_n));
  const auto ty = static_cast<float>(std::tanh(tissue_force_n.y() / S.shear_y_scale_n));

  // Green change per finger pixel.
  const size_t n = m.offset.size();
  std::vector<float> dg(n);
  for (size_t i = 0; i < n; ++i) dg[i] = m.shear_x[i] * tx + m.shear_y[i] * ty;
  for (const SigmoidEntry& e : m.sigmoids) {
    const float d = fz + e.kx * fx + e.kyn * spn + e.kyp * spp;
    dg[static_cast<size_t>(e.pixel)] += e.amp * (logistic((d - e.x0) * e.inv_w) - e.s0);
  }
  return m.finish(dg, pose, t_s, light_gain, noise_seed, opt);
}

cv::Mat Renderer::render_lagged(const std::vector<Eigen::Vector3d>& states, const Pose& pose, double t_s,
                         double light_gain, std::mt19937_64& rng, const RenderOptions& opt) const {
  const Impl& m = *impl_;
  const Subject& S = m.subject;
  if (states.size() != m.lag_elements)
    throw nf::Error("phantom: render got " + std::to_string(states.size()) + " tissue states, subject " + S.id +
                    " has " + std::to_string(m.lag_elements) + " lag elements");
  const uint64_t noise_seed = rng();
  const size_t n = m.offset.size();
  std::vector<float> dg(n), fx(n), fy(n), fz(n), spn(n), spp(n);
  const float sp0 = soft_plus(0.0f);
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d& a = states[m.lag_lo[i]];
    const Eigen::Vector3d f = a + static_cast<double>(m.lag_w[i]) * (states[m.lag_hi[i]] - a);
    fx[i] = static_cast<float>(f.x());
    fy[i] = static_cast<float>(f.y());
    fz[i] = static_cast<float>(f.z());
    spn[i] = soft_plus(-fy[i]) - sp0;
    spp[i] = soft_plus(fy[i]) - sp0;
    dg[i] = m.shear_x[i] * static_cast<float>(std::tanh(f.x() / S.shear_x_scale_n)) +
            m.shear_y[i] * static_cast<float>(std::tanh(f.y() / S.shear_y_scale_n));
  }
  for (const SigmoidEntry& e : m.sigmoids) {
    const auto p = static_cast<size_t>(e.pixel);
    const float d = fz[p] + e.kx * fx[p] + e.kyn * spn[p] + e.kyp * spp[p];
    dg[p] += e.amp * (logistic((d - e.x0) * e.inv_w) - e.s0);
  }
  return m.finish(dg, pose, t_s, light_gain, noise_seed, opt);
}

size_t Renderer::lag_elements() const { return impl_->lag_elements; }

cv::Mat Renderer::tau_map() const {
  const Impl& m = *impl_;
  cv::Mat canon(m.canon_size, CV_32F, cv::Scalar(0));
  auto* px = canon.ptr<float>();
  for (size_t i = 0; i < m.offset.size(); ++i) px[m.offset[i]] = m.pixel_tau[i];
  cv::Mat out;
  cv::warpAffine(canon, out, cv::Mat(m.warp(Pose{})), m.size, cv::INTER_NEAREST, cv::BORDER_CONSTANT,
                 cv::Scalar(0));
  return out;
}

cv::Mat Renderer::Impl::finish(const std::vector<float>& dg, const Pose& pose, double t_s, double light_gain,
                               uint64_t noise_seed, const RenderOptions& opt) const {
  const Impl& m = *this;
  const Subject& S = m.subject;
  // Pulsatile blood volume: cardiac-like waveform with respiratory modulation.
  float pulse = 0;
  if (opt.pulse) {
    const double phase = 2 * kPi * S.heart_rate_hz * t_s + 0.25 * std::sin(2 * kPi * 0.25 * t_s);
    pulse = static_cast<float>(S.pulse_amp * (std::sin(phase) + 0.35 * std::sin(2 * phase - 0.8)) / 1.2);
  }
  const size_t n = m.offset.size();
  cv::Mat canon = m.canon_static.clone();
  auto* px = canon.ptr<cv::Vec3f>();
  const auto gr = static_cast<float>(S.channel_gain[0]);
  const auto gg = static_cast<float>(S.channel_gain[1]);
  const auto gb = static_cast<float>(S.channel_gain[2]);
  for (size_t i = 0; i < n; ++i) {
    const float pm = 1.0f + m.pulse_w[i] * pulse;
    const float bg = m.bg_part[i];
    px[m.offset[i]] = cv::Vec3f(bg * 1.05f + m.base_r[i] * pm + gr * dg[i],
                                bg + m.base_g[i] * pm + gg * dg[i],
                                bg * 0.95f + m.base_b[i] * pm + gb * dg[i]);
  }

  cv::Mat warped;
  cv::warpAffine(canon, warped, cv::Mat(m.warp(pose)), m.size, cv::INTER_LINEAR,
                 cv::BORDER_REPLICATE);
  if (S.defocus_px > 0) cv::GaussianBlur(warped, warped, cv::Size(0, 0), S.defocus_px, S.defocus_px,
                                         cv::BORDER_REPLICATE);

  cv::Mat out(m.size, CV_8UC3);
  detail::Xoshiro256 noise(noise_seed);
  const auto gain = static_cast<float>(light_gain);
  constexpr float kNorm = 1.0f / (65536.0f * 0.57735027f);  // Irwin-Hall(4) -> unit sd
  for (int y = 0; y < m.size.height; ++y) {
    const auto* src = warped.ptr<float>(y);
    auto* dst = out.ptr<uint8_t>(y);
    const int count = m.size.width * 3;
    for (int j = 0; j < count; ++j) {
      float v = std::clamp(gain * src[j], 0.0f, 255.0f);
      if (opt.noise) {
        const uint64_t bits = noise();
        const float sum = static_cast<float>((bits & 0xFFFF) + ((bits >> 16) & 0xFFFF) +
                                             ((bits >> 32) & 0xFFFF) + (bits >> 48));
        const float z = (sum - 2.0f * 65535.0f) * kNorm;
        v += z * m.noise_sd[static_cast<size_t>(v)];
      }
      dst[j] = static_cast<uint8_t>(std::clamp(std::lround(v), 0L, 255L));
    }
  }
  return out;
}

cv::Mat render(const Subject& subject, const Eigen::Vector3d& tissue_force_n, const Pose& pose,
               double t_s, double light_gain, std::mt19937_64& rng, cv::Size size) {
  // Per-thread cache keyed by the subject's full parameter text and the size.
  struct Entry {
    std::string key;
    std::shared_ptr<Renderer> renderer;
  };
  thread_local std::list<Entry> cache;
  char buf[64];
  std::snprintf(buf, sizeof buf, "%dx%d|", size.width, size.height);
  std::string key = buf;
  auto put = [&key](double v) {
    char b[32];
    std::snprintf(b, sizeof b, "%.17g,", v);
    key += b;
  };
  const Subject& s = subject;
  key += s.id + "|" + s.finger + "|" + std::to_string(s.index) + "|" + std::to_string(s.population_seed) +
         "|" + std::to_string(s.texture_seed) + "|";
  for (double v : {s.finger_width_frac, s.cap_elongation, s.tip_margin_frac, s.nail_half_width,
                   s.nail_half_length, s.nail_center_v, s.nail_exponent, s.lunula_depth,
                   s.free_edge_width, s.background_dn, s.shear_x_amp_dn, s.shear_y_amp_dn,
                   s.shear_x_scale_n, s.shear_y_scale_n, s.tau_s, s.heart_rate_hz, s.pulse_amp})
    put(v);
  for (const auto* a : {&s.skin_rgb, &s.nail_rgb, &s.lunula_rgb, &s.free_edge_rgb, &s.channel_gain})
    for (double v : *a) put(v);
  for (const auto* r : {&s.distal, &s.middle, &s.skin, &s.proximal_skin})
    for (double v : {r->onset_n, r->saturation_n, r->spread_n, r->amplitude_dn, r->pull_gain,
                     r->push_gain, r->lateral_gain})
      put(v);
  key += s.family + "|" + std::to_string(s.lunula_visible) + std::to_string(s.free_edge_visible) + "|";
  for (double v : {s.nail_contrast, s.texture_gain, s.axis_offset_frac, s.light_tilt, s.light_azimuth_deg,
                   s.exposure_gain, s.noise_gain, s.defocus_px, s.dynamics.tau_distal_s, s.dynamics.tau_middle_s,
                   s.dynamics.tau_skin_s, s.dynamics.tau_proximal_s, s.dynamics.tau_spread,
                   s.dynamics.slow_patch_share, s.dynamics.slow_patch_factor})
    put(v);
  for (double v : s.dynamics.elements) put(v);

  auto it = std::find_if(cache.begin(), cache.end(), [&](const Entry& e) { return e.key == key; });
  if (it == cache.end()) {
    cache.push_front({key, std::make_shared<Renderer>(subject, size)});
    if (cache.size() > 4) cache.pop_back();
    it = cache.begin();
  } else if (it != cache.begin()) {
    cache.splice(cache.begin(), cache, it);
    it = cache.begin();
  }
  return it->renderer->render(tissue_force_n, pose, t_s, light_gain, rng);
}

}  // namespace nf::phantom
