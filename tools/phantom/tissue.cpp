// Tissue coloration dynamics of the phantom: K first-order lag elements per subject
// (001 §VIII: time constants 0.1-0.4 s by region, a few slow elements, loading differs
// from unloading, force-level dependence, and a slow second term).
#include <algorithm>
#include <cmath>

#include "common/error.h"
#include "tools/phantom/phantom.h"

namespace nf::phantom {

TissueState::TissueState(const Subject& s) : d_(s.dynamics) {
  tau_ = s.dynamics.elements.empty() ? std::vector<double>{s.tau_s} : s.dynamics.elements;
  for (size_t k = 0; k < tau_.size(); ++k) {
    if (!(tau_[k] > 0 && std::isfinite(tau_[k])))
      throw nf::Error("phantom: subject " + s.id + " dynamics.elements[" + std::to_string(k) +
                      "] = " + std::to_string(tau_[k]) + ", expected a time constant > 0 s");
    if (k > 0 && tau_[k] < tau_[k - 1])
      throw nf::Error("phantom: subject " + s.id + " dynamics.elements must be ascending");
    if (std::abs(std::log(tau_[k] / s.tau_s)) < std::abs(std::log(tau_[ref_] / s.tau_s))) ref_ = k;
  }
  if (!(d_.unload_ratio > 0) || !(d_.slow_weight >= 0 && d_.slow_weight < 1) || !(d_.slow_tau_s > 0))
    throw nf::Error("phantom: subject " + s.id +
                    " dynamics: unload_ratio > 0, slow_weight in [0, 1) and slow_tau_s > 0 expected");
  simple_ = d_.unload_ratio == 1.0 && d_.level_slope_per_n == 0.0 && d_.slow_weight == 0.0;
  fast_.assign(tau_.size(), Eigen::Vector3d::Zero());
  slow_ = fast_;
  out_ = fast_;
}

void TissueState::reset(const Eigen::Vector3d& f) {
  for (size_t k = 0; k < tau_.size(); ++k) fast_[k] = slow_[k] = out_[k] = f;
}

void TissueState::step(double dt, const Eigen::Vector3d& f) {
  if (simple_) {
    // The classic update, term for term (the classic sessions stay byte-identical).
    for (size_t k = 0; k < tau_.size(); ++k) {
      const double a = 1 - std::exp(-dt / tau_[k]);
      fast_[k] += a * (f - fast_[k]);
      out_[k] = fast_[k];
    }
    return;
  }
  const double a_slow = 1 - std::exp(-dt / d_.slow_tau_s);
  for (size_t k = 0; k < tau_.size(); ++k) {
    Eigen::Vector3d& x = fast_[k];
    const double level =
        std::clamp(1.0 + d_.level_slope_per_n * (x.z() - d_.level_ref_n), 0.5, 2.0);
    for (int a = 0; a < 3; ++a) {
      const bool relaxing = std::abs(f[a]) < std::abs(x[a]);
      const double tau = tau_[k] * level * (relaxing ? d_.unload_ratio : 1.0);
      x[a] += (1 - std::exp(-dt / tau)) * (f[a] - x[a]);
    }
    if (d_.slow_weight > 0) {
      slow_[k] += a_slow * (f - slow_[k]);
      out_[k] = (1 - d_.slow_weight) * x + d_.slow_weight * slow_[k];
    } else {
      out_[k] = x;
    }
  }
}

void TissueState::advance(int64_t t_ns, const Eigen::Vector3d& f) {
  if (!started_) {
    reset(f);
    t_ns_ = t_ns;
    started_ = true;
    return;
  }
  constexpr int64_t kMaxStep = 1'000'000;
  while (t_ns_ < t_ns) {
    const int64_t dt = std::min(kMaxStep, t_ns - t_ns_);
    t_ns_ += dt;
    step(static_cast<double>(dt) * 1e-9, f);
  }
}

}  // namespace nf::phantom
