// Population families of the phantom finger (issue 17): named distributions over
// subjects, each stressing one kind of variation the seeds report or real cameras show.
// Every family but `classic` has per-pixel tissue dynamics (001 §VIII); `mixed` draws
// every axis at once and is held back from every choice of default, threshold or method.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include "common/error.h"
#include "tools/phantom/phantom.h"
#include "tools/phantom/rng.h"

namespace nf::phantom {
namespace {

using detail::derive_seed;
using detail::uniform;

double log_uniform(std::mt19937_64& g, double lo, double hi) {
  return std::exp(uniform(g, std::log(lo), std::log(hi)));
}
bool chance(std::mt19937_64& g, double p) { return detail::uniform01(g) < p; }

// Lag element grid: log-spaced loading time constants covering every pixel τ.
constexpr int kElements = 12;
constexpr double kTauMin = 0.07, kTauMax = 1.6;

// Per-region τ 0.1-0.4 s (001 §VIII: "between 0.1 and 0.4 s, depending on which part of the
// fingernail is observed"; clustered around 0.2 s with a few much slower elements, Fig. 9),
// loading != unloading and force-level dependence (001 §IX), optionally a slow second term
// (the 1.4 s viscoelastic term 001 §VIII cites).
void draw_dynamics(Subject& s, std::mt19937_64& g, bool two_term) {
  Dynamics& d = s.dynamics;
  d.elements.clear();
  for (int k = 0; k < kElements; ++k)
    d.elements.push_back(kTauMin * std::pow(kTauMax / kTauMin, k / double(kElements - 1)));
  d.tau_distal_s = uniform(g, 0.10, 0.40);
  d.tau_middle_s = uniform(g, 0.10, 0.40);
  d.tau_skin_s = uniform(g, 0.10, 0.40);
  d.tau_proximal_s = uniform(g, 0.10, 0.40);
  d.tau_spread = uniform(g, 0.08, 0.18);
  d.slow_patch_share = uniform(g, 0.03, 0.08);
  d.slow_patch_factor = uniform(g, 2.5, 4.0);
  d.unload_ratio = uniform(g, 0.75, 1.35);
  d.level_slope_per_n = uniform(g, -0.06, 0.06);
  d.level_ref_n = 3.0;
  d.slow_weight = two_term ? uniform(g, 0.12, 0.30) : 0.0;
  d.slow_tau_s = two_term ? uniform(g, 1.0, 1.8) : 1.4;
  s.tau_s = std::exp((std::log(d.tau_distal_s) + std::log(d.tau_middle_s) + std::log(d.tau_skin_s) +
                      std::log(d.tau_proximal_s)) / 4);
}

// Nail and lunula colours at rest contrast c against the skin (1: classic).
void set_contrast(Subject& s, double c) {
  const std::array<double, 3> nail_tint{1.01, 0.87, 0.93};
  const std::array<double, 3> white{236, 216, 206};
  s.nail_contrast = c;
  for (int i = 0; i < 3; ++i) {
    s.nail_rgb[i] = std::min(250.0, s.skin_rgb[i] * (1.0 + c * (nail_tint[i] - 1.0)));
    const double lunula = 0.45 * s.skin_rgb[i] + 0.55 * white[i];
    s.lunula_rgb[i] = std::clamp(s.nail_rgb[i] + c * (lunula - s.skin_rgb[i] * nail_tint[i]), 0.0, 250.0);
  }
}

void draw_faint(Subject& s, std::mt19937_64& g) {
  set_contrast(s, uniform(g, 0.10, 0.45));
  s.texture_gain = uniform(g, 0.25, 0.6);
}

void draw_strong_textured(Subject& s, std::mt19937_64& g) {
  set_contrast(s, uniform(g, 1.4, 2.0));
  s.texture_gain = uniform(g, 1.8, 3.0);
  s.free_edge_width = uniform(g, 0.12, 0.20);
}

// Very dark skin: melanin absorbs, so the skin's whitening is smaller in DN; the nail bed
// is lighter than the skin and its response is reduced less.
void draw_dark(Subject& s, std::mt19937_64& g) {
  const std::array<double, 3> dark{150, 102, 78}, very_dark{62, 40, 32}, nail_bed{204, 132, 124};
  const std::array<double, 3> tint{1.01, 0.87, 0.93}, white{236, 216, 206};
  const double t = uniform(g, 0.3, 1.0);
  const double bed = uniform(g, 0.25, 0.45);
  for (int i = 0; i < 3; ++i) {
    s.skin_rgb[i] = dark[i] + t * (very_dark[i] - dark[i]);
    s.nail_rgb[i] = s.skin_rgb[i] * tint[i] + bed * (nail_bed[i] - s.skin_rgb[i] * tint[i]);
    s.lunula_rgb[i] = 0.5 * s.nail_rgb[i] + 0.5 * 0.8 * white[i];
  }
  const double skin_k = s.skin_rgb[1] / 148.0, nail_k = 0.6 + 0.4 * s.nail_rgb[1] / 132.0;
  s.skin.amplitude_dn *= skin_k;
  s.proximal_skin.amplitude_dn *= skin_k;
  s.distal.amplitude_dn *= nail_k;
  s.middle.amplitude_dn *= nail_k;
  s.shear_x_amp_dn *= 0.5 * (skin_k + nail_k);
  s.shear_y_amp_dn *= 0.5 * (skin_k + nail_k);
  s.texture_gain = uniform(g, 0.2, 0.5);
}

// Finger width and position in the image, light gain and direction.
void draw_geometry(Subject& s, std::mt19937_64& g) {
  s.finger_width_frac = uniform(g, 0.30, 0.58);
  const double room = std::max(0.0, 0.8 * (0.5 - 0.6 * s.finger_width_frac));
  const double off = std::min(0.10, room);
  s.axis_offset_frac = uniform(g, -off, off);
  s.tip_margin_frac = uniform(g, 0.08, 0.26);
  s.light_tilt = uniform(g, 0.10, 0.35);
  s.light_azimuth_deg = uniform(g, 0.0, 360.0);
  s.exposure_gain = uniform(g, 0.65, 1.25);
}

// A webcam: low resolution, more noise, defocus, auto-exposure off nominal.
void draw_webcam(Subject& s, std::mt19937_64& g) {
  const bool small = s.index % 2 == 0;
  s.camera_size = small ? cv::Size(160, 120) : cv::Size(320, 240);
  s.noise_gain = uniform(g, 2.0, 3.5);
  s.defocus_px = small ? uniform(g, 0.5, 1.0) : uniform(g, 1.0, 2.0);
  s.exposure_gain = uniform(g, 0.8, 1.15);
}

enum class Kind { Classic, RegionalTau, TwoTerm, Faint, StrongTextured, DarkSmooth, Geometry, Webcam, Mixed };

struct Entry {
  FamilyInfo info;
  Kind kind;
};

const std::vector<Entry>& table() {
  static const std::vector<Entry> t = {
      {{"classic", "the original population: one tau per subject (0.15-0.30 s), classic look", false},
       Kind::Classic},
      {{"regional-tau",
        "classic look; per-pixel tau: regions 0.1-0.4 s, pixel spread, 3-8 % slow patches (x2.5-4), "
        "unloading tau x0.75-1.35, tau x(1 +- 0.06/N)",
        false},
       Kind::RegionalTau},
      {{"two-term", "regional-tau plus a slow second term (12-30 % of the response, tau 1.0-1.8 s)", false},
       Kind::TwoTerm},
      {{"faint",
        "regional-tau; faint nail-skin contrast (0.1-0.45 x classic), smooth skin, free edge and lunula "
        "absent by subject (index bit 0: free edge, bit 1: lunula)",
        false},
       Kind::Faint},
      {{"strong-textured", "regional-tau; strong nail contrast (1.4-2 x), textured skin (x1.8-3), wide free edge",
        false},
       Kind::StrongTextured},
      {{"dark-smooth",
        "regional-tau; very dark skin (G 40-90), lighter nail bed, smaller skin response, smooth skin", false},
       Kind::DarkSmooth},
      {{"geometry",
        "regional-tau; finger width 30-58 % of the image, off-centre, tip margin 8-26 %, directional "
        "light, gain 0.65-1.25",
        false},
       Kind::Geometry},
      {{"webcam",
        "regional-tau; 160x120 (even index) or 320x240 camera, noise x2-3.5, defocus 0.5-2 px, gain "
        "0.8-1.15",
        false},
       Kind::Webcam},
      {{"mixed",
        "every axis at once (dynamics with a slow term half the time, contrast, skin tone, "
        "texture, free edge/lunula, geometry, webcam); report on it, never choose on it",
        true},
       Kind::Mixed},
  };
  return t;
}

const Entry& entry(const std::string& name) {
  for (const auto& e : table())
    if (e.info.name == name) return e;
  std::string names;
  for (const auto& e : table()) names += (names.empty() ? "" : ", ") + e.info.name;
  throw nf::Error("phantom: unknown --family '" + name + "', expected one of: " + names);
}

}  // namespace

const std::vector<FamilyInfo>& families() {
  static const std::vector<FamilyInfo> out = [] {
    std::vector<FamilyInfo> v;
    for (const auto& e : table()) v.push_back(e.info);
    return v;
  }();
  return out;
}

const FamilyInfo& family_info(const std::string& name) { return entry(name).info; }

Subject make_family_subject(const std::string& family, int index, uint64_t seed) {
  if (family.empty() || family == "classic") return make_subject(index, seed);
  const Entry& e = entry(family);
  if (index < 0) throw nf::Error("phantom: subject index must be >= 0");
  uint64_t fam_hash = 0xcbf29ce484222325ULL;
  for (char c : family) fam_hash = (fam_hash ^ static_cast<unsigned char>(c)) * 0x100000001b3ULL;
  // The anatomy and response of a classic subject from the family's own population, then
  // the family's variation from a separate stream.
  Subject s = make_subject(index, derive_seed(seed, fam_hash));
  s.population_seed = seed;
  s.family = family;
  char id[64];
  std::snprintf(id, sizeof id, "%s-P%02d", family.c_str(), index);
  s.id = id;
  std::mt19937_64 g(derive_seed(derive_seed(seed, fam_hash ^ 0xfa11ULL), static_cast<uint64_t>(index)));
  switch (e.kind) {
    case Kind::Classic: break;
    case Kind::RegionalTau: draw_dynamics(s, g, false); break;
    case Kind::TwoTerm: draw_dynamics(s, g, true); break;
    case Kind::Faint:
      draw_dynamics(s, g, false);
      draw_faint(s, g);
      s.free_edge_visible = (index & 1) != 0;
      s.lunula_visible = (index & 2) != 0;
      break;
    case Kind::StrongTextured:
      draw_dynamics(s, g, false);
      draw_strong_textured(s, g);
      break;
    case Kind::DarkSmooth:
      draw_dynamics(s, g, false);
      draw_dark(s, g);
      break;
    case Kind::Geometry:
      draw_dynamics(s, g, false);
      draw_geometry(s, g);
      break;
    case Kind::Webcam:
      draw_dynamics(s, g, false);
      draw_webcam(s, g);
      break;
    case Kind::Mixed: {
      draw_dynamics(s, g, chance(g, 0.5));
      const double look = detail::uniform01(g);
      if (chance(g, 0.35)) draw_dark(s, g);
      if (look < 0.35) set_contrast(s, uniform(g, 0.10, 0.45));
      else if (look > 0.7) set_contrast(s, uniform(g, 1.4, 2.0));
      s.texture_gain = log_uniform(g, 0.25, 3.0);
      s.free_edge_visible = chance(g, 0.7);
      s.lunula_visible = chance(g, 0.7);
      if (chance(g, 0.5)) draw_geometry(s, g);
      if (chance(g, 0.35)) {
        const double gain = s.exposure_gain;
        draw_webcam(s, g);
        s.exposure_gain *= gain;
      }
      break;
    }
  }
  return s;
}

}  // namespace nf::phantom
