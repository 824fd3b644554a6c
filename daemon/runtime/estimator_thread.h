#pragma once
// The estimator thread: pops frames from the FrameQueue, pairs each with the mean force
// over its exposure window from the force ring (estimator/pairing.h), registers and
// predicts with the loaded model, and hands the FrameResult to its sink (publish to
// clients, offer to the recorder). Registration, prediction and lag compensation are
// estimator/live_predictor.h's, the causal path `nailforce validate --live` replays.
// Not real-time; it never blocks the control thread or the camera (both hand off through
// drop-counting queues).
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "daemon/runtime/config.h"
#include "daemon/runtime/frame_queue.h"
#include "daemon/runtime/frame_result.h"
#include "daemon/runtime/model_slot.h"
#include "daemon/runtime/spsc_ring.h"
#include "drivers/camera/frame.h"
#include "common/clock.h"
#include "estimator/live_predictor.h"
#include "estimator/direction/classifier.h"

namespace nf::rt {

class EstimatorThread {
 public:
  // Called on the estimator thread for every frame; `frame` is valid only during the call.
  using Sink = std::function<void(const FrameResult&, const camera::Frame& frame)>;

  EstimatorThread(Clock& clock, FrameQueue& frames, SpscRing<ForceSample>& forces, ModelSlot& model,
                  const EstimatorConfig& cfg, Sink sink);
  ~EstimatorThread();
  void start();
  void stop();

  uint64_t frames() const { return frames_.load(); }
  uint64_t predicted() const { return predicted_.load(); }
  uint64_t uncovered() const { return uncovered_.load(); }
  uint64_t unregistered() const { return unregistered_.load(); }
  int64_t last_frame_t_ns() const { return last_frame_t_ns_.load(); }

  // One frame, synchronously (the thread calls it; tests may too, with no thread running).
  // Waits for force coverage on the injected Clock (a ManualClock jumps, so a test
  // runs the bounded wait instantly and exactly).
  FrameResult process(const camera::Frame& f);

  // Any thread (SIGHUP reload): the pairing and quality settings for the next frame.
  // estimator.model and estimator.frame_queue are not taken from here.
  void set_tuning(const EstimatorConfig& cfg);
  EstimatorConfig tuning() const;

  // Direction classification (docs/direction.md "Live use"), beside the model.
  // Any thread: the atlas for the next frame (nullptr: none). The classifier is rebuilt on
  // the estimator thread; a reference already taken is re-applied to the new atlas.
  void set_atlas(std::shared_ptr<const direction::Atlas> atlas);
  // Any thread: take the next suitable frame as the user's rest reference: a complete
  // frame whose paired |f| < 0.5 N when force samples cover it (any complete frame when
  // they do not). `done` runs on the estimator thread with "" and a description of the
  // reference, or the failure. False (done not called) while another request is pending.
  using ReferenceDone = std::function<void(const std::string& error, const nlohmann::json& info)>;
  bool request_reference(const std::string& subject, ReferenceDone done);
  static constexpr int kReferenceMaxFrames = 300;  // give up after this many unsuitable frames
  static constexpr double kReferenceMaxForceN = 0.5;
  static constexpr int kDirectionDebounce = 3;     // same label on this many ok frames decides

 private:
  void run();
  void drain_forces();
  void classify_direction(const camera::Frame& f, FrameResult& r);

  Clock& clock_;
  FrameQueue& queue_;
  SpscRing<ForceSample>& ring_;
  ModelSlot& model_;
  mutable std::mutex tuning_mu_;  // guards cfg_ (reload vs. the estimator thread)
  EstimatorConfig cfg_;
  Sink sink_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::vector<ForceSample> history_;  // sorted by t_ns, the last ~2 s
  std::shared_ptr<const LoadedModel> current_;
  std::unique_ptr<LivePredictor> live_;  // the current model's causal path
  uint64_t seq_ = 0;
  std::atomic<uint64_t> frames_{0}, predicted_{0}, uncovered_{0}, unregistered_{0};
  std::atomic<int64_t> last_frame_t_ns_{0};
  // Direction: what other threads hand over (under dir_mu_) ...
  std::mutex dir_mu_;
  std::shared_ptr<const direction::Atlas> pending_atlas_;
  uint64_t atlas_gen_ = 0;
  bool ref_pending_ = false;
  std::string ref_request_subject_;
  ReferenceDone ref_done_;
  // ... and the estimator thread's own state.
  uint64_t atlas_gen_seen_ = 0;
  std::unique_ptr<direction::DirectionClassifier> dir_;
  cv::Mat ref_frame_;  // the reference taken, kept to re-apply to a new atlas
  std::string ref_subject_;
  int ref_waited_ = 0;
  int run_label_ = -1, run_n_ = 0, decided_ = -1;
};

}  // namespace nf::rt
