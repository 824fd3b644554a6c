#include "daemon/runtime/estimator_thread.h"

#include <pthread.h>

#include <algorithm>
#include <cmath>

#include "daemon/runtime/log.h"

namespace nf::rt {

EstimatorThread::EstimatorThread(Clock& clock, FrameQueue& frames, SpscRing<ForceSample>& forces,
                                 ModelSlot& model, const EstimatorConfig& cfg, Sink sink)
    : clock_(clock), queue_(frames), ring_(forces), model_(model), cfg_(cfg), sink_(std::move(sink)) {
  history_.reserve(ring_.capacity() + 2048);
}

EstimatorThread::~EstimatorThread() { stop(); }

void EstimatorThread::start() {
  stop_ = false;
  thread_ = std::thread([this] { run(); });
  pthread_setname_np(thread_.native_handle(), "nf-estimator");
}

void EstimatorThread::stop() {
  stop_ = true;
  queue_.close();
  if (thread_.joinable()) thread_.join();
}

void EstimatorThread::set_tuning(const EstimatorConfig& cfg) {
  std::lock_guard lock(tuning_mu_);
  const std::string model = cfg_.model;
  const int frame_queue = cfg_.frame_queue;
  cfg_ = cfg;
  cfg_.model = model;
  cfg_.frame_queue = frame_queue;
}

EstimatorConfig EstimatorThread::tuning() const {
  std::lock_guard lock(tuning_mu_);
  return cfg_;
}

void EstimatorThread::drain_forces() {
  ForceSample s;
  while (ring_.pop(s)) {
    // Strictly increasing times (pair_force needs it); a sensor never goes back, but a
    // restarted sim could.
    if (!history_.empty() && s.t_ns <= history_.back().t_ns) history_.clear();
    history_.push_back(s);
  }
}

void EstimatorThread::run() {
  while (!stop_) {
    drain_forces();
    camera::FrameHandle h = queue_.pop(50);
    if (!h) continue;
    FrameResult r = process(*h);
    if (sink_) sink_(r, *h);
  }
}

FrameResult EstimatorThread::process(const camera::Frame& f) {
  FrameResult r;
  r.seq = ++seq_;
  r.frame_id = f.frame_id;
  r.frame_seq = f.seq;
  r.frame_t_ns = f.mid_exposure_t_ns;
  r.delivered_t_ns = f.host_t_ns;
  r.exposure_us = f.exposure_us;
  frames_.fetch_add(1);
  last_frame_t_ns_.store(f.mid_exposure_t_ns);

  const EstimatorConfig cfg = tuning();
  PairingSettings ps;
  ps.half_window_ns = cfg.half_window_ms >= 0 ? int64_t(cfg.half_window_ms * 1e6)
                                              : int64_t(f.exposure_us * 500.0);
  ps.max_gap_ns = int64_t(cfg.max_gap_ms * 1e6);
  // Wait (bounded, on the injected clock) for the sensor to deliver samples past the
  // window's end.
  const int64_t need = f.mid_exposure_t_ns + ps.half_window_ns;
  drain_forces();
  const int64_t give_up = clock_.now_ns() + int64_t(cfg.coverage_wait_ms) * 1'000'000;
  while ((history_.empty() || history_.back().t_ns < need) && !stop_) {
    const int64_t now = clock_.now_ns();
    if (now >= give_up) break;
    clock_.sleep_until(std::min(now + 500'000, give_up));
    drain_forces();
  }
  r.paired = pair_force(history_, f.mid_exposure_t_ns, ps);
  r.half_window_ns = ps.half_window_ns;
  if (r.paired.covered) r.flags |= kFlagCovered;
  else uncovered_.fetch_add(1);
  // Keep the last 2 s of samples.
  const int64_t keep_from = f.mid_exposure_t_ns - 2'000'000'000;
  size_t drop = 0;
  while (drop < history_.size() && history_[drop].t_ns < keep_from) ++drop;
  if (drop > 0) history_.erase(history_.begin(), history_.begin() + std::ptrdiff_t(drop));

  if (f.status == camera::FrameStatus::kOk) r.flags |= kFlagFrameOk;
  auto m = model_.get();
  if (m != current_) {
    current_ = m;
    live_.reset();
    if (m) live_ = std::make_unique<LivePredictor>(m->file, *m->predictor);
  }
  if (!current_) {
    r.failure = "no model loaded";
  } else if (!(r.flags & kFlagFrameOk)) {
    r.model_id = current_->id;
    r.flags |= kFlagModel;
    r.failure = std::string("frame ") + camera::to_string(f.status);
  } else {
    r.model_id = current_->id;
    r.flags |= kFlagModel;
    // The causal path `nailforce validate --live` replays (estimator/live_predictor.h).
    const LiveResult lr = live_->process(f.mid_exposure_t_ns, f.image, cfg.lag_compensation);
    const Registration& reg = lr.registration;
    if (!reg.ok) {
      r.failure = reg.failure;
      unregistered_.fetch_add(1);
    } else {
      r.has_roi = true;
      for (int i = 0; i < 4; ++i) r.roi_corners[2 * i] = reg.crop_corners[i].x, r.roi_corners[2 * i + 1] = reg.crop_corners[i].y;
      r.roi_cx = reg.centroid_x, r.roi_cy = reg.centroid_y, r.roi_axis_deg = reg.axis_deg, r.roi_width_px = reg.width_px;
      const Prediction& p = lr.raw;
      r.flags |= kFlagRegistered;
      if (!p.usable) {
        // Range gating (linear_model.h): too few pixels inside the calibrated intensity
        // range. f and cov are NaN; published with force null and this failure.
        r.failure = "outside the model's calibrated range: " + std::to_string(p.gated) +
                    " pixels gated out, too few usable (model min_usable_fraction " +
                    std::to_string(current_->file.model.min_usable_fraction) + ")";
      } else {
        r.force = lr.force;
        r.cov = lr.cov;
        r.quality = p.quality;
        if (lr.lag_compensated) {
          r.force_raw = p.f;
          r.lag_compensated = true;
        }
        r.flags |= kFlagUsable;
        if (p.f[2] >= current_->fz_lo_n - 0.5 && p.f[2] <= current_->fz_hi_n + 0.5) r.flags |= kFlagInRange;
        if (p.quality <= cfg.max_quality) r.flags |= kFlagResidualOk;
        predicted_.fetch_add(1);
      }
    }
  }
  classify_direction(f, r);
  r.publish_t_ns = clock_.now_ns();
  return r;
}

void EstimatorThread::set_atlas(std::shared_ptr<const direction::Atlas> atlas) {
  std::lock_guard lock(dir_mu_);
  pending_atlas_ = std::move(atlas);
  ++atlas_gen_;
}

bool EstimatorThread::request_reference(const std::string& subject, ReferenceDone done) {
  std::lock_guard lock(dir_mu_);
  if (ref_pending_) return false;
  ref_pending_ = true;
  ref_request_subject_ = subject;
  ref_done_ = std::move(done);
  return true;
}

void EstimatorThread::classify_direction(const camera::Frame& f, FrameResult& r) {
  bool new_atlas = false, pending = false;
  std::shared_ptr<const direction::Atlas> atlas;
  std::string request_subject;
  {
    std::lock_guard lock(dir_mu_);
    if (atlas_gen_ != atlas_gen_seen_) {
      atlas_gen_seen_ = atlas_gen_;
      atlas = pending_atlas_;
      new_atlas = true;
    }
    pending = ref_pending_;
    if (pending) request_subject = ref_request_subject_;
  }
  auto finish_request = [this](const std::string& err, const nlohmann::json& info) {
    ReferenceDone done;
    {
      std::lock_guard lock(dir_mu_);
      ref_pending_ = false;
      done = std::move(ref_done_);
      ref_done_ = nullptr;
    }
    ref_waited_ = 0;
    if (done) done(err, info);
  };
  if (new_atlas) {
    dir_.reset();
    run_label_ = -1, run_n_ = 0, decided_ = -1;
    if (atlas) {
      dir_ = std::make_unique<direction::DirectionClassifier>(atlas);
      if (!ref_frame_.empty()) {
        try {
          dir_->set_reference(ref_frame_, ref_subject_);
        } catch (const std::exception& e) {
          NF_LOG_WARN("direction: the reference does not fit the new atlas: %s (send atlas_reference again)",
                         e.what());
          ref_frame_.release();
        }
      }
    }
  }
  if (pending) {
    if (!dir_) {
      finish_request("no direction atlas loaded (atlas_load or estimator.atlas first)", nullptr);
    } else if (f.status == camera::FrameStatus::kOk &&
               (!r.paired.covered || std::hypot(r.paired.mean.w[0], r.paired.mean.w[1], r.paired.mean.w[2]) < kReferenceMaxForceN)) {
      try {
        cv::Mat keep = f.image.clone();
        dir_->set_reference(keep, request_subject);
        ref_frame_ = keep;
        ref_subject_ = request_subject;
        run_label_ = -1, run_n_ = 0, decided_ = -1;
        nlohmann::json info = {{"subject", request_subject},
                               {"frame_id", f.frame_id},
                               {"frame_t_ns", f.mid_exposure_t_ns},
                               {"width", f.image.cols},
                               {"height", f.image.rows},
                               {"own_layer", false}};
        if (r.paired.covered) {
          const auto& w = r.paired.mean.w;
          info["measured_force"] = {w[0], w[1], w[2]};
        } else {
          info["measured_force"] = nullptr;
        }
        if (!request_subject.empty() && dir_->atlas().subject_layer(request_subject)) info["own_layer"] = true;
        finish_request("", info);
      } catch (const std::exception& e) {
        finish_request(std::string("frame ") + std::to_string(f.frame_id) + " refused as a reference: " + e.what(),
                       nullptr);
      }
    } else if (++ref_waited_ >= kReferenceMaxFrames) {
      finish_request("no frame at rest in " + std::to_string(kReferenceMaxFrames) +
                         " frames (need a complete frame whose measured |f| < 0.5 N): rest the finger and retry",
                     nullptr);
    }
  }
  if (!dir_ || !dir_->has_reference()) return;
  DirectionOutput& d = r.direction;
  d.present = true;
  if (f.status != camera::FrameStatus::kOk) {
    d.failure = std::string("frame ") + camera::to_string(f.status);
  } else {
    const direction::DirectionResult res = dir_->classify(f.image);
    d.ok = res.ok;
    if (res.ok) {
      d.label = res.label;
      for (size_t k = 0; k < d.probabilities.size(); ++k) d.probabilities[k] = res.probabilities[k];
    } else {
      d.failure = res.failure;
    }
  }
  if (d.ok && d.label == run_label_) {
    ++run_n_;
  } else {
    run_label_ = d.ok ? d.label : -1;
    run_n_ = d.ok ? 1 : 0;
  }
  if (run_n_ >= kDirectionDebounce && run_label_ != decided_) {
    decided_ = run_label_;
    d.changed = true;
  }
  d.decided = decided_;
}

}  // namespace nf::rt
