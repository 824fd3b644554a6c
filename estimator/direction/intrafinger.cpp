#include "estimator/direction/intrafinger.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "common/error.h"

namespace nf::direction {

void IntrafingerSettings::validate() const {
  auto bad = [](const std::string& field, double v, const char* expected) {
    throw Error("intrafinger." + field + " = " + std::to_string(v) + ": expected " + expected);
  };
  if (max_features < 8 || max_features > 5000) bad("max_features", max_features, "8..5000");
  if (!(quality > 0 && quality < 1)) bad("quality", quality, "0..1");
  if (!(min_distance_px >= 1)) bad("min_distance_px", min_distance_px, ">= 1");
  if (block_size < 3 || block_size > 31) bad("block_size", block_size, "3..31");
  if (window_px < 5 || window_px > 41 || window_px % 2 == 0) bad("window_px", window_px, "odd, 5..41");
  if (!(search_px > 0)) bad("search_px", search_px, "> 0");
  if (!(min_correlation > -1 && min_correlation < 1)) bad("min_correlation", min_correlation, "-1..1");
  if (!(ransac_px > 0)) bad("ransac_px", ransac_px, "> 0");
  if (min_inliers < 4) bad("min_inliers", min_inliers, ">= 4");
  if (!(edge_margin_px >= 0)) bad("edge_margin_px", edge_margin_px, ">= 0");
  if (!(ecc_min_correlation > 0 && ecc_min_correlation < 1)) bad("ecc_min_correlation", ecc_min_correlation, "0..1");
  if (!(ecc_max_shift_px > 0)) bad("ecc_max_shift_px", ecc_max_shift_px, "> 0");
}

const char* to_string(RegistrationPath p) {
  switch (p) {
    case RegistrationPath::none:
      return "none";
    case RegistrationPath::corners:
      return "corners";
    case RegistrationPath::intensity:
      return "intensity";
    case RegistrationPath::contour:
      return "contour";
  }
  return "?";
}

cv::Matx33d pose_similarity(const FingerPose& from, const FingerPose& to) {
  const double s = to.width_px / from.width_px;
  // Rotation taking from.d onto to.d.
  const double c = from.d.x * to.d.x + from.d.y * to.d.y;
  const double sn = from.d.x * to.d.y - from.d.y * to.d.x;
  const double a = s * c, b = s * sn;
  // p' = to.tip + [a −b; b a] (p − from.tip)
  const double tx = to.tip.x - (a * from.tip.x - b * from.tip.y);
  const double ty = to.tip.y - (b * from.tip.x + a * from.tip.y);
  return {a, -b, tx, b, a, ty, 0, 0, 1};
}

namespace {

// The texture the correspondences are made of: a band-pass of the intensity (σ 1 px
// minus σ 5 px). Coloration changes with force are smooth over tens of pixels and
// drop out; the skin's grain and creases, the nail's ridges and outlines stay.
cv::Mat texture(const cv::Mat& intensity) {
  cv::Mat fine, coarse;
  cv::GaussianBlur(intensity, fine, cv::Size(0, 0), 1.0);
  cv::GaussianBlur(intensity, coarse, cv::Size(0, 0), 5.0);
  return fine - coarse;
}

// Harris corners inside the finger, away from its silhouette. The corner measure runs on
// a locally contrast-normalised copy: the finger's texture (skin grain, creases, the
// nail's ridges) is a few percent of the intensity while the lunula's and free edge's
// outlines are tens of percent, and a global quality threshold would keep only those.
std::vector<cv::Point2f> corners(const cv::Mat& tex, const cv::Mat& mask, const IntrafingerSettings& s) {
  cv::Mat inner;
  const int e = int(std::ceil(s.edge_margin_px)) * 2 + 1;
  cv::erode(mask, inner, cv::getStructuringElement(cv::MORPH_ELLIPSE, {e, e}));
  // Keep whole correlation windows inside the image.
  const int h = s.window_px / 2 + 2;
  inner(cv::Rect(0, 0, inner.cols, std::min(h, inner.rows))).setTo(0);
  inner(cv::Rect(0, std::max(0, inner.rows - h), inner.cols, std::min(h, inner.rows))).setTo(0);
  inner(cv::Rect(0, 0, std::min(h, inner.cols), inner.rows)).setTo(0);
  inner(cv::Rect(std::max(0, inner.cols - h), 0, std::min(h, inner.cols), inner.rows)).setTo(0);
  cv::Mat energy, normalised;
  cv::GaussianBlur(tex.mul(tex), energy, cv::Size(0, 0), 6.0);
  cv::sqrt(energy, energy);
  cv::divide(tex, energy + 1e-3, normalised);
  std::vector<cv::Point2f> pts;
  cv::goodFeaturesToTrack(normalised, pts, s.max_features, s.quality, s.min_distance_px, inner, s.block_size, true,
                          s.harris_k);
  if (pts.size() >= 4) {
    cv::cornerSubPix(normalised, pts, cv::Size(2, 2), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 10, 0.03));
  }
  return pts;
}

// Normalised cross-correlation of one w×w window against the windows of an image within
// ±rad of a centre, using the image's integral images for the windows' sums. The
// template `t` is zero-mean with unit norm; scores of flat windows are 0.
// scores[(dy + rad)·(2rad+1) + dx + rad] for the window centred at c + (dx, dy); `sum` and
// `sqsum` are img's CV_64F integral images.
void ncc_search(const cv::Mat& img, const cv::Mat& sum, const cv::Mat& sqsum, cv::Point c, const float* t, int w,
                int rad, float* scores) {
  {
    const int h = w / 2, n = w * w, side = 2 * rad + 1;
    for (int dy = -rad; dy <= rad; ++dy) {
      for (int dx = -rad; dx <= rad; ++dx) {
        const int x0 = c.x + dx - h, y0 = c.y + dy - h;
        const double s = sum.at<double>(y0 + w, x0 + w) - sum.at<double>(y0, x0 + w) - sum.at<double>(y0 + w, x0) +
                         sum.at<double>(y0, x0);
        const double q = sqsum.at<double>(y0 + w, x0 + w) - sqsum.at<double>(y0, x0 + w) -
                         sqsum.at<double>(y0 + w, x0) + sqsum.at<double>(y0, x0);
        const double var = q - s * s / n;
        float dot = 0;
        for (int y = 0; y < w; ++y) {
          const float* row = img.ptr<float>(y0 + y) + x0;
          const float* tr = t + y * w;
          for (int x = 0; x < w; ++x) dot += tr[x] * row[x];
        }
        scores[(dy + rad) * side + dx + rad] = var > 1e-12 ? float(dot / std::sqrt(var)) : 0.f;
      }
    }
  }
}

// The zero-mean, unit-norm w×w window of `img` centred at c (false if flat).
bool window(const cv::Mat& img, cv::Point c, int w, float* out) {
  const int h = w / 2, n = w * w;
  double mean = 0;
  for (int y = 0; y < w; ++y)
    for (int x = 0; x < w; ++x) mean += out[y * w + x] = img.at<float>(c.y - h + y, c.x - h + x);
  mean /= n;
  double ss = 0;
  for (int k = 0; k < n; ++k) out[k] = float(out[k] - mean), ss += double(out[k]) * out[k];
  if (ss < 1e-12) return false;
  const float inv = float(1.0 / std::sqrt(ss));
  for (int k = 0; k < n; ++k) out[k] *= inv;
  return true;
}

// Peak of a (2rad+1)² score grid, refined to sub-pixel by a parabola per axis.
cv::Point2d peak(const std::vector<float>& sc, int rad, float& value) {
  const int side = 2 * rad + 1;
  int best = 0;
  for (int k = 1; k < side * side; ++k)
    if (sc[size_t(k)] > sc[size_t(best)]) best = k;
  value = sc[size_t(best)];
  const int bx = best % side, by = best / side;
  auto refine = [](float a, float b, float c) {
    const float den = a - 2 * b + c;
    return den < 0 ? 0.5 * (a - c) / den : 0.0;
  };
  cv::Point2d p(bx - rad, by - rad);
  if (bx > 0 && bx + 1 < side) p.x += refine(sc[size_t(best - 1)], value, sc[size_t(best + 1)]);
  if (by > 0 && by + 1 < side) p.y += refine(sc[size_t(best - side)], value, sc[size_t(best + side)]);
  return p;
}

// What ECC aligns: the intensity smoothed past the texture (σ 2 px), so the finger's
// outline, shading and nail carry it.
cv::Mat ecc_image(const cv::Mat& intensity) {
  cv::Mat out;
  cv::GaussianBlur(intensity, out, cv::Size(0, 0), 2.0);
  return out;
}

cv::Point2d apply(const cv::Matx33d& H, cv::Point2d p) {
  const cv::Vec3d q = H * cv::Vec3d(p.x, p.y, 1);
  return {q[0] / q[2], q[1] / q[2]};
}

}  // namespace

IntrafingerRegistrar::IntrafingerRegistrar(const FingerView& reference, const IntrafingerSettings& s) : s_(s) {
  s_.validate();
  if (!reference.ok) throw Error("intrafinger reference: " + reference.failure);
  ref_pose_ = reference.pose;
  ref_texture_ = texture(reference.intensity);
  ref_pts_ = corners(ref_texture_, reference.mask, s_);
  ref_windows_.create(int(ref_pts_.size()), s_.window_px * s_.window_px, CV_32F);
  ref_ok_.assign(ref_pts_.size(), false);
  const int h = s_.window_px / 2;
  for (size_t i = 0; i < ref_pts_.size(); ++i) {
    const cv::Point c(int(std::lround(ref_pts_[i].x)), int(std::lround(ref_pts_[i].y)));
    if (c.x < h || c.y < h || c.x + h >= ref_texture_.cols || c.y + h >= ref_texture_.rows) continue;
    ref_ok_[i] = window(ref_texture_, c, s_.window_px, ref_windows_.ptr<float>(int(i)));
  }
  cv::integral(ref_texture_, ref_sum_, ref_sqsum_, CV_64F, CV_64F);
  ref_smooth_ = ecc_image(reference.intensity);
  cv::erode(reference.mask, ref_mask_, cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5}));
  // ECC runs on the finger's bounding box (padded, even-sized for the half-scale pyramid).
  cv::Rect box = cv::boundingRect(reference.mask);
  box.x -= 8, box.y -= 8, box.width += 16, box.height += 16;
  box &= cv::Rect(0, 0, reference.mask.cols, reference.mask.rows);
  box.width -= box.width % 2, box.height -= box.height % 2;
  ref_box_ = box;
}

bool IntrafingerRegistrar::ecc(const cv::Mat& warped, const cv::Mat& warped_mask, const cv::Mat& frame_valid,
                               cv::Matx33d& E, double& rho, std::string& why) const {
  if (ref_box_.width < 16 || ref_box_.height < 16) {
    why = "finger too small for intensity alignment";
    return false;
  }
  // Half scale: ECC's cost falls 4×, and its precision (a fraction of a half-scale pixel)
  // stays below the silhouette's.
  cv::Mat tmpl, input, mask;
  cv::pyrDown(ref_smooth_(ref_box_), tmpl);
  cv::pyrDown(ecc_image(warped)(ref_box_), input);
  // Both fingers and a band around them: the outline (finger against the dark
  // background) is the strongest structure a textureless finger has.
  cv::Mat both = ref_mask_(ref_box_) | warped_mask(ref_box_);
  cv::dilate(both, both, cv::getStructuringElement(cv::MORPH_ELLIPSE, {9, 9}));
  // Not where either finger leaves its image: the image border cuts both silhouettes along
  // lines that do not correspond (they would pull the alignment along the finger).
  both.setTo(0, ~frame_valid(ref_box_));
  cv::resize(both, mask, tmpl.size(), 0, 0, cv::INTER_NEAREST);
  cv::Mat W = cv::Mat::eye(2, 3, CV_32F);
  try {
    rho = cv::findTransformECC(tmpl, input, W, cv::MOTION_EUCLIDEAN,
                               cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 40, 1e-4), mask, 3);
  } catch (const cv::Exception& e) {
    why = std::string("intensity alignment did not converge (") + e.err + ")";
    return false;
  }
  if (!(rho >= s_.ecc_min_correlation)) {
    why = "intensity alignment correlates " + std::to_string(rho) + ", need " + std::to_string(s_.ecc_min_correlation);
    return false;
  }
  // W maps half-scale box px of the reference to those of the frame. In full-scale
  // reference px: x_box = 2 x_half + 0.5 (pixel centres), x = x_box + box origin.
  const cv::Matx33d Wh(W.at<float>(0, 0), W.at<float>(0, 1), W.at<float>(0, 2), W.at<float>(1, 0), W.at<float>(1, 1),
                       W.at<float>(1, 2), 0, 0, 1);
  const cv::Matx33d up(2, 0, 0.5 + ref_box_.x, 0, 2, 0.5 + ref_box_.y, 0, 0, 1);
  const cv::Matx33d Wf = up * Wh * up.inv();  // reference px -> aligned-frame px
  E = Wf.inv();                               // aligned-frame px -> reference px
  double shift = 0;
  for (const cv::Point2d c : {cv::Point2d(ref_box_.tl()), cv::Point2d(ref_box_.br()),
                              cv::Point2d(ref_box_.x, ref_box_.br().y), cv::Point2d(ref_box_.br().x, ref_box_.y)}) {
    const cv::Point2d q = apply(E, c);
    shift = std::max(shift, std::hypot(q.x - c.x, q.y - c.y));
  }
  if (shift > s_.ecc_max_shift_px) {
    why = "intensity alignment moves the finger " + std::to_string(shift) + " px from its silhouette's, more than " +
          std::to_string(s_.ecc_max_shift_px);
    return false;
  }
  return true;
}

IntrafingerResult IntrafingerRegistrar::run(const FingerView& frame) const {
  IntrafingerResult r;
  if (!frame.ok) {
    r.failure = frame.failure;
    return r;
  }
  // Coarse: silhouette similarity, frame -> reference. Match in the reference's frame.
  const cv::Matx33d coarse = pose_similarity(frame.pose, ref_pose_);
  const cv::Matx23d S(coarse(0, 0), coarse(0, 1), coarse(0, 2), coarse(1, 0), coarse(1, 1), coarse(1, 2));
  cv::Mat warped, warped_mask;
  cv::warpAffine(frame.intensity, warped, S, ref_texture_.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  cv::warpAffine(frame.mask, warped_mask, S, ref_texture_.size(), cv::INTER_NEAREST, cv::BORDER_CONSTANT, 0);
  r = corners_path(warped, warped_mask);
  r.coarse = coarse;
  if (r.ok) {
    r.H = r.H * coarse;
    r.path = RegistrationPath::corners;
    return r;
  }
  if (!s_.fallbacks) return r;
  r.corner_failure = r.failure;
  r.failure.clear();
  cv::Matx33d E;
  std::string why;
  // Inside both images, 6 px clear of their borders.
  cv::Mat valid;
  cv::warpAffine(cv::Mat(frame.mask.size(), CV_8U, cv::Scalar(255)), valid, S, ref_texture_.size(), cv::INTER_NEAREST,
                 cv::BORDER_CONSTANT, 0);
  valid(cv::Rect(0, 0, valid.cols, 1)).setTo(0), valid(cv::Rect(0, valid.rows - 1, valid.cols, 1)).setTo(0);
  valid(cv::Rect(0, 0, 1, valid.rows)).setTo(0), valid(cv::Rect(valid.cols - 1, 0, 1, valid.rows)).setTo(0);
  cv::erode(valid, valid, cv::getStructuringElement(cv::MORPH_RECT, {13, 13}));
  if (ecc(warped, warped_mask, valid, E, r.ecc_correlation, why)) {
    r.H = E * coarse;
    r.path = RegistrationPath::intensity;
  } else {
    r.H = coarse;
    r.path = RegistrationPath::contour;
    r.corner_failure += "; " + why;
  }
  r.ok = true;
  return r;
}

// Corner correlation pairs and RANSAC; H is the refinement of the coarse alignment.
IntrafingerResult IntrafingerRegistrar::corners_path(const cv::Mat& warped, const cv::Mat& warped_mask) const {
  IntrafingerResult r;
  if (ref_pts_.size() < size_t(s_.min_inliers)) {
    r.failure =
        "reference image has " + std::to_string(ref_pts_.size()) + " corners, need " + std::to_string(s_.min_inliers);
    return r;
  }
  const cv::Mat sm = texture(warped);
  // Pairs: each reference corner's window is correlated over the search disk in the
  // coarsely aligned frame; the peak (refined to sub-pixel) must correlate at least
  // min_correlation, and the frame window there, correlated back over the reference,
  // must peak at the corner again (mutual best match).
  const int w = s_.window_px, rad = int(std::ceil(s_.search_px)), side = 2 * rad + 1;
  cv::Mat sum, sqsum;
  cv::integral(sm, sum, sqsum, CV_64F, CV_64F);
  std::vector<cv::Point2f> src, dst;
  std::vector<float> score(size_t(side * side)), back(size_t(side * side)), tmpl(size_t(w * w));
  const int margin = w / 2 + rad + 1;
  auto inside = [&](cv::Point p) {
    return p.x >= margin && p.y >= margin && p.x < sm.cols - margin && p.y < sm.rows - margin;
  };
  for (size_t i = 0; i < ref_pts_.size(); ++i) {
    const cv::Point2f& pr = ref_pts_[i];
    const cv::Point c(int(std::lround(pr.x)), int(std::lround(pr.y)));
    if (!ref_ok_[i] || !inside(c)) continue;
    // The frame's finger must cover the whole search region.
    if (cv::countNonZero(warped_mask(cv::Rect(c.x - margin + 1, c.y - margin + 1, 2 * margin - 1, 2 * margin - 1))) <
        (2 * margin - 1) * (2 * margin - 1))
      continue;
    ncc_search(sm, sum, sqsum, c, ref_windows_.ptr<float>(int(i)), w, rad, score.data());
    float best = 0;
    const cv::Point2d off = peak(score, rad, best);
    if (!(best >= s_.min_correlation) || std::hypot(off.x, off.y) > s_.search_px) continue;
    const cv::Point2d q(c.x + off.x, c.y + off.y);  // frame point of corner c
    // Back: the frame window at q over the reference must peak at c again.
    const cv::Point qc(int(std::lround(q.x)), int(std::lround(q.y)));
    if (!inside(qc) || !window(sm, qc, w, tmpl.data())) continue;
    ncc_search(ref_texture_, ref_sum_, ref_sqsum_, qc, tmpl.data(), w, rad, back.data());
    float back_best = 0;
    const cv::Point2d boff = peak(back, rad, back_best);
    const cv::Point2d p_back(qc.x + boff.x + (q.x - qc.x), qc.y + boff.y + (q.y - qc.y));
    if (std::hypot(p_back.x - c.x, p_back.y - c.y) > 1.0) continue;
    // Sub-pixel: the corner sits at pr, not at its rounded pixel c.
    src.push_back(cv::Point2f(float(q.x + (pr.x - c.x)), float(q.y + (pr.y - c.y))));
    dst.push_back(pr);
  }
  r.features = int(ref_pts_.size());
  r.pairs = int(src.size());
  if (src.size() < size_t(s_.min_inliers)) {
    r.failure = "too few correlated pairs (" + std::to_string(src.size()) + " of " + std::to_string(ref_pts_.size()) +
                " corners, need " + std::to_string(s_.min_inliers) + ")";
    return r;
  }
  std::vector<uchar> inl;
  cv::Matx33d Hf = cv::Matx33d::eye();
  if (s_.model == IntrafingerModel::homography) {
    const cv::Mat Hm = cv::findHomography(src, dst, cv::RANSAC, s_.ransac_px, inl, 2000, 0.995);
    if (Hm.empty()) {
      r.failure = "RANSAC found no homography";
      return r;
    }
    Hf = cv::Matx33d(Hm);
  } else {
    const cv::Mat A = s_.model == IntrafingerModel::affine
                          ? cv::estimateAffine2D(src, dst, inl, cv::RANSAC, s_.ransac_px, 2000, 0.995, 10)
                          : cv::estimateAffinePartial2D(src, dst, inl, cv::RANSAC, s_.ransac_px, 2000, 0.995, 10);
    if (A.empty()) {
      r.failure = "RANSAC found no transform";
      return r;
    }
    const cv::Matx23d a(A);
    Hf = cv::Matx33d(a(0, 0), a(0, 1), a(0, 2), a(1, 0), a(1, 1), a(1, 2), 0, 0, 1);
  }
  double sse = 0;
  for (size_t i = 0; i < src.size(); ++i) {
    if (!inl[i]) continue;
    ++r.inliers;
    const cv::Point2d e = apply(Hf, src[i]) - cv::Point2d(dst[i]);
    sse += e.dot(e);
  }
  r.rms_px = r.inliers ? std::sqrt(sse / r.inliers) : 0;
  if (r.inliers < s_.min_inliers) {
    r.failure =
        "too few RANSAC inliers (" + std::to_string(r.inliers) + ", need " + std::to_string(s_.min_inliers) + ")";
    return r;
  }
  const cv::Matx33d Hn = Hf * (1.0 / Hf(2, 2));
  if (std::abs(Hn(2, 0)) > s_.max_perspective || std::abs(Hn(2, 1)) > s_.max_perspective) {
    r.failure =
        "implausible homography (perspective terms " + std::to_string(Hn(2, 0)) + ", " + std::to_string(Hn(2, 1)) + ")";
    return r;
  }
  r.H = Hn;
  r.ok = true;
  return r;
}

}  // namespace nf::direction
