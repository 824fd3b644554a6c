#include "estimator/direction/atlas_shape.h"

#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <cmath>
#include <mutex>
#include <numbers>

#include "common/error.h"

namespace nf::direction {

void AtlasShape::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("atlas." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (!(nail_radius > 4)) bad("nail_radius", nail_radius, "> 4");
  if (!(ring_outer > nail_radius)) bad("ring_outer", ring_outer, "> nail_radius");
  if (!(trapezoid_top >= 2 * ring_outer - 1e-9)) bad("trapezoid_top", trapezoid_top, ">= 2 * ring_outer");
  if (!(trapezoid_bottom >= trapezoid_top)) bad("trapezoid_bottom", trapezoid_bottom, ">= trapezoid_top");
  if (!(trapezoid_height > ring_outer)) bad("trapezoid_height", trapezoid_height, "> ring_outer");
  if (!(scale >= 0.1 && scale <= 4)) bad("scale", scale, "0.1..4");
}

cv::Size AtlasShape::canvas() const {
  return {int(std::lround(trapezoid_bottom * scale)), int(std::lround((ring_outer + trapezoid_height) * scale))};
}

cv::Point2d AtlasShape::centre() const { return {trapezoid_bottom / 2, ring_outer}; }

bool AtlasShape::in_nail(cv::Point2d a) const {
  const cv::Point2d d = a - centre();
  return d.dot(d) <= nail_radius * nail_radius;
}

bool AtlasShape::in_skin(cv::Point2d a) const {
  if (in_nail(a)) return false;
  const cv::Point2d d = a - centre();
  if (d.y <= 0) return d.dot(d) <= ring_outer * ring_outer;
  if (d.y > trapezoid_height) return false;
  const double half = trapezoid_top / 2 + (trapezoid_bottom - trapezoid_top) / 2 * d.y / trapezoid_height;
  return std::abs(d.x) <= half;
}

double AtlasShape::outer_radius(double theta) const {
  const double c = std::cos(theta), s = std::sin(theta);
  if (s >= 0) return ring_outer;
  // Downward ray (atlas y grows downward; direction (c, −s) with −s > 0).
  const double dy = -s;
  const double t0 = trapezoid_top / 2, slope = (trapezoid_bottom - trapezoid_top) / 2 / trapezoid_height;
  // Side: |x| = t0 + slope·y, x = |c|·r, y = dy·r.
  const double r_side = std::abs(c) > 1e-12 ? t0 / std::max(1e-12, std::abs(c) - slope * dy) : 1e30;
  const double r_bottom = trapezoid_height / dy;
  double r = r_bottom;
  if (std::abs(c) - slope * dy > 0) r = std::min(r, r_side);
  return r;
}

cv::Mat AtlasShape::nail_mask() const {
  const cv::Size sz = canvas();
  cv::Mat m(sz, CV_8U, cv::Scalar(0));
  for (int y = 0; y < sz.height; ++y)
    for (int x = 0; x < sz.width; ++x) m.at<uchar>(y, x) = in_nail(atlas_of(x, y)) ? 255 : 0;
  return m;
}

cv::Mat AtlasShape::domain_mask() const {
  const cv::Size sz = canvas();
  cv::Mat m(sz, CV_8U, cv::Scalar(0));
  for (int y = 0; y < sz.height; ++y)
    for (int x = 0; x < sz.width; ++x) m.at<uchar>(y, x) = in_domain(atlas_of(x, y)) ? 255 : 0;
  return m;
}

// ---------------------------------------------------------------------------------

struct ElasticWarp::Impl {
  AtlasShape shape;
  cv::Size size;
  enum Kind : uint8_t { kOutside, kFree, kNailBand, kOuterBand };
  std::vector<Kind> kind;       // per canvas pixel
  std::vector<int> free_index;  // per canvas pixel, index among free pixels
  std::vector<int> fixed_pixels;
  std::vector<double> fixed_theta, fixed_rho;  // atlas polar coordinates of fixed pixels
  std::vector<int> free_pixels;
  // RHS contributions: for free pixel i, the fixed neighbours (indices into fixed_pixels).
  std::vector<std::vector<int>> fixed_nbrs;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt;
};

ElasticWarp::ElasticWarp(const AtlasShape& shape) : impl_(std::make_unique<Impl>()) {
  shape.validate();
  Impl& m = *impl_;
  m.shape = shape;
  m.size = shape.canvas();
  const int W = m.size.width, H = m.size.height, n = W * H;
  m.kind.assign(size_t(n), Impl::kOutside);
  m.free_index.assign(size_t(n), -1);
  const cv::Point2d c = shape.centre();
  const double band = 0.5 / shape.scale;  // one canvas pixel wide
  std::vector<int> fixed_index(static_cast<size_t>(n), -1);
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const cv::Point2d a = shape.atlas_of(x, y);
      if (!shape.in_domain(a)) continue;
      const int i = y * W + x;
      const cv::Point2d d = a - c;
      const double rho = std::hypot(d.x, d.y);
      bool edge = false;
      const int nx[4] = {x - 1, x + 1, x, x}, ny[4] = {y, y, y - 1, y + 1};
      for (int k = 0; k < 4; ++k) {
        if (nx[k] < 0 || ny[k] < 0 || nx[k] >= W || ny[k] >= H || !shape.in_domain(shape.atlas_of(nx[k], ny[k])))
          edge = true;
      }
      Impl::Kind kd = Impl::kFree;
      if (edge) {
        kd = Impl::kOuterBand;
      } else if (std::abs(rho - shape.nail_radius) <= band) {
        kd = Impl::kNailBand;
      }
      m.kind[size_t(i)] = kd;
      if (kd == Impl::kFree) {
        m.free_index[size_t(i)] = int(m.free_pixels.size());
        m.free_pixels.push_back(i);
      } else {
        fixed_index[size_t(i)] = int(m.fixed_pixels.size());
        m.fixed_pixels.push_back(i);
        double th = std::atan2(-d.y, d.x);  // atlas up is −y
        if (th < 0) th += 2 * std::numbers::pi;
        m.fixed_theta.push_back(th);
        m.fixed_rho.push_back(rho);
      }
    }
  }
  // Five-point Laplacian on free pixels; fixed neighbours go to the right-hand side.
  const int nf = int(m.free_pixels.size());
  std::vector<Eigen::Triplet<double>> trip;
  trip.reserve(size_t(nf) * 5);
  m.fixed_nbrs.assign(size_t(nf), {});
  for (int f = 0; f < nf; ++f) {
    const int i = m.free_pixels[size_t(f)];
    const int nb[4] = {i - 1, i + 1, i - W, i + W};  // all in the domain: i is not on its edge
    trip.emplace_back(f, f, 4.0);
    for (int j : nb) {
      if (m.kind[size_t(j)] == Impl::kFree) {
        trip.emplace_back(f, m.free_index[size_t(j)], -1.0);
      } else {
        m.fixed_nbrs[size_t(f)].push_back(fixed_index[size_t(j)]);
      }
    }
  }
  Eigen::SparseMatrix<double> L(nf, nf);
  L.setFromTriplets(trip.begin(), trip.end());
  m.ldlt.compute(L);
  if (m.ldlt.info() != Eigen::Success) throw Error("elastic warp: Laplacian factorisation failed");
}

ElasticWarp::~ElasticWarp() = default;
const AtlasShape& ElasticWarp::shape() const { return impl_->shape; }

namespace {

cv::Point2d lookup(const std::vector<cv::Point2d>& table, double theta) {
  const double n = double(table.size());
  double u = theta / (2 * std::numbers::pi) * n;
  u -= n * std::floor(u / n);
  const size_t k0 = size_t(u) % table.size(), k1 = (k0 + 1) % table.size();
  const double f = u - std::floor(u);
  return (1 - f) * table[k0] + f * table[k1];
}

}  // namespace

cv::Mat ElasticWarp::solve(const BoundaryMap& b) const {
  const Impl& m = *impl_;
  if (b.nail.size() < 8 || b.outer.size() < 8) throw Error("elastic warp: boundary tables too small");
  const size_t nfix = m.fixed_pixels.size();
  std::vector<cv::Point2d> val(nfix);
  for (size_t k = 0; k < nfix; ++k) {
    const int i = m.fixed_pixels[k];
    if (m.kind[size_t(i)] == Impl::kNailBand) {
      const cv::Point2d p = lookup(b.nail, m.fixed_theta[k]);
      val[k] = b.nail_centre + (m.fixed_rho[k] / m.shape.nail_radius) * (p - b.nail_centre);
    } else {
      val[k] = lookup(b.outer, m.fixed_theta[k]);
    }
  }
  const int nf = int(m.free_pixels.size());
  Eigen::MatrixXd rhs(nf, 2);
  for (int f = 0; f < nf; ++f) {
    cv::Point2d s(0, 0);
    for (int k : m.fixed_nbrs[size_t(f)]) s += val[size_t(k)];
    rhs(f, 0) = s.x, rhs(f, 1) = s.y;
  }
  const Eigen::MatrixXd sol = m.ldlt.solve(rhs);
  cv::Mat map(m.size, CV_32FC2, cv::Scalar(-1, -1));
  auto* px = map.ptr<cv::Vec2f>();
  for (int f = 0; f < nf; ++f) px[m.free_pixels[size_t(f)]] = cv::Vec2f(float(sol(f, 0)), float(sol(f, 1)));
  for (size_t k = 0; k < nfix; ++k) px[m.fixed_pixels[k]] = cv::Vec2f(float(val[k].x), float(val[k].y));
  return map;
}

std::shared_ptr<const ElasticWarp> ElasticWarp::for_shape(const AtlasShape& shape) {
  static std::mutex mu;
  static std::vector<std::shared_ptr<const ElasticWarp>> cache;
  std::lock_guard lock(mu);
  for (const auto& w : cache)
    if (w->shape() == shape) return w;
  auto w = std::make_shared<const ElasticWarp>(shape);
  cache.push_back(w);
  if (cache.size() > 8) cache.erase(cache.begin());
  return w;
}

}  // namespace nf::direction
