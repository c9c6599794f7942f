// Live calibration over the API (Calibrate): the loop runs the calibration path and a rest phase
// at 0 V; its samples leave the loop wait-free, and this file's worker thread fits the estimator,
// the inverse model and the sensing expectation, then hands them to the loop as a command.
#include "hasel/service/runtime.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "hasel/common/error.h"
#include "hasel/common/thread_name.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/request_limits.h"


namespace hasel::service {

// ---- live calibration ---------------------------------------------------------------------------

std::string_view to_string(CalibrationPhase p) {
  switch (p) {
    case CalibrationPhase::kIdle: return "idle";
    case CalibrationPhase::kMoving: return "moving";
    case CalibrationPhase::kFitting: return "fitting";
    case CalibrationPhase::kLoaded: return "loaded";
    case CalibrationPhase::kCancelled: return "cancelled";
    case CalibrationPhase::kFailed: return "failed";
  }
  return "unknown";
}

CalibrationProgress Runtime::calibration_progress() const {
  std::lock_guard<std::mutex> lock(cal_mu_);
  return progress_;
}

void Runtime::set_progress(const std::function<void(CalibrationProgress&)>& f) {
  std::lock_guard<std::mutex> lock(cal_mu_);
  f(progress_);
  ++progress_.version;
}

CalibrationStart Runtime::start_calibration(double duration_s, std::uint64_t seed) {
  using R = CalibrationStart::Refusal;
  if (cal_busy_.exchange(true)) return {R::kBusy, "a calibration is already in progress"};
  std::unique_ptr<control::Trajectory> traj;
  double c_rest_from_s = 0.0;
  try {
    auto w = experiments::live_calibration_waypoints(l_m_mm(), duration_s, seed, config().protocol.calibration);
    // Then the rest pose at 0 V (the loop swaps in a zero controller from duration_s on), as the
    // boot calibration's phase R: else the fitted estimator has never seen the pose every run
    // starts from, and reads it out of range (issue 11, item 5).
    w.push_back({duration_s + experiments::kLiveCalibrationRest_s, 0.0, 0.0});
    traj = control::make_waypoints(l_m_mm(), w);
    // Start where the arm is (a 2 s lead-in), like every run.
    auto seq = std::make_unique<control::Sequenced>(l_m_mm(), current_pose(), std::move(traj), 2.0, 0.0, 1);
    c_rest_from_s = seq->main_start_s() + duration_s;
    traj = std::move(seq);
    control::check_motion_limits(*traj, cfg_.motion_limits, cfg_.protocol.loop.tick_s, "calibration");
  } catch (const InvalidArgument& e) {
    cal_busy_ = false;
    return {R::kInvalid, e.what()};
  }
  if (cal_thread_.joinable()) cal_thread_.join();
  cal_end_ = 0;
  experiments::LiveCalibrationSample drop;
  while (cal_q_->pop(drop)) {
  }
  set_progress([](CalibrationProgress& p) {
    const auto v = p.version;
    p = CalibrationProgress{};
    p.version = v;
    p.phase = CalibrationPhase::kMoving;
  });
  auto* c = new Command;
  c->kind = CommandKind::kCalibrate;
  c->trajectory = std::move(traj);
  c->rest_from_s = c_rest_from_s;
  {  // as a run's (grpc_trajectories.cpp): its name, then its parameters (ListRuns, meta.json)
    std::ostringstream d;
    d << "calibration duration_s=" << duration_s << " seed=" << seed;
    c->description = d.str();
  }
  c->owner = CommandOwner::kSubmitter;  // the calibration thread waits for it and frees it
  if (!submit(c)) {
    delete c;
    cal_busy_ = false;
    set_progress([](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = "the command queue is full; retry"; });
    return {R::kQueueFull, "the command queue is full; retry"};
  }
  post_event(EventKind::kCalibration, c->description);
  cal_thread_ = std::thread([this, c, duration_s, seed] {
    name_this_thread("hasel-calibrate");
    std::unique_ptr<Command> own(c);
    // done is set by the loop, or by stop() for a command the loop never ran.
    while (!c->done.load(std::memory_order_acquire)) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    if (!c->ok()) {
      set_progress([&](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = std::string(c->message_view()); });
      post_event(EventKind::kCalibration, "refused: " + std::string(c->message_view()));
      cal_busy_ = false;
      return;
    }
    std::string error;
    // A calibration is a recorded run too; it has no period (the last-period figures stay unknown).
    const control::TrackingWindows w{2.0, std::numeric_limits<double>::infinity()};
    if (recorder_->begin_run(c->run_number, run_meta(c->description, true), w, error).empty()) {
      ramp_down("recording failed: " + error + "; the calibration is stopped and the rig ramps down");
      set_progress([&](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = "recording failed: " + error; });
      cal_busy_ = false;
      return;
    }
    calibration_worker(duration_s, seed);
    cal_busy_ = false;
  });
  return {};
}

void Runtime::calibration_worker(double duration_s, std::uint64_t seed) {
  std::vector<experiments::LiveCalibrationSample> samples;
  samples.reserve(static_cast<std::size_t>((duration_s + 3.0) / cfg_.protocol.loop.tick_s));
  const double total_s = duration_s + 2.0 + experiments::kLiveCalibrationRest_s;  // lead-in, path, rest
  auto drain = [&] {
    experiments::LiveCalibrationSample s;
    while (cal_q_->pop(s)) samples.push_back(s);
  };
  int end = 0;
  while ((end = cal_end_.load(std::memory_order_acquire)) == 0 && runner_->running()) {
    drain();
    const double f = std::min(1.0, static_cast<double>(samples.size()) * cfg_.protocol.loop.tick_s / total_s);
    set_progress([&](CalibrationProgress& p) {
      p.fraction = f;
      p.samples = samples.size();
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  drain();
  if (end != 1) {
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kCancelled;
      p.samples = samples.size();
      p.message = "the rig left Running before the calibration path ended (cancel, stop or fault); nothing was loaded";
    });
    post_event(EventKind::kCalibration, "cancelled; nothing loaded");
    return;
  }
  set_progress([&](CalibrationProgress& p) {
    p.phase = CalibrationPhase::kFitting;
    p.fraction = 1.0;
    p.samples = samples.size();
  });
  auto* c = new Command;
  c->kind = CommandKind::kLoadModel;
  c->owner = CommandOwner::kSubmitter;
  std::unique_ptr<Command> own(c);
  try {
    c->fit = std::make_unique<experiments::LiveCalibrationFit>(experiments::fit_live_calibration(
        samples, cfg_.protocol, "live: spiral + random hops over " + std::to_string(duration_s) + " s", seed));
  } catch (const Error& e) {
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kFailed;
      p.message = e.what();
    });
    post_event(EventKind::kCalibration, std::string("fit failed: ") + e.what());
    return;
  }
  const auto metrics = c->fit->model.metrics();
  const auto json = c->fit->model.to_json();
  const auto inverse = c->fit->inverse;
  control::ActuatorInverseModel model_inverse_before;
  {
    std::lock_guard<std::mutex> lock(settings_mu_);
    model_inverse_before = inverse_;
    inverse_ = inverse;  // controllers built from now on use the new inverse model
  }
  auto s = settings();
  if (s.controller == experiments::ControllerKind::kFfPi) c->controller = build_controller(s);
  // The loop may be stopping (shutdown): then the command is answered as refused by stop().
  while (!submit(c)) {
    if (!runner_->running()) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  while (!c->done.load(std::memory_order_acquire)) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  if (!c->ok()) {
    {
      std::lock_guard<std::mutex> lock(settings_mu_);
      inverse_ = model_inverse_before;
    }
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kFailed;
      p.message = "fitted, but not loaded: " + std::string(c->message_view());
    });
    post_event(EventKind::kCalibration, "fitted, not loaded: " + std::string(c->message_view()));
    return;
  }
  {
    std::lock_guard<std::mutex> lock(settings_mu_);
    metrics_ = metrics;
    estimator_json_ = json;
  }
  set_progress([&](CalibrationProgress& p) {
    p.phase = CalibrationPhase::kLoaded;
    p.test_rmse_phi_deg = metrics.test_rmse_phi_deg;
    p.test_rmse_theta_deg = metrics.test_rmse_theta_deg;
    p.message = "estimator, inverse model and sensing expectation loaded";
  });
  char buf[160];
  std::snprintf(buf, sizeof buf, "loaded: test RMSE phi %.3f deg, theta %.3f deg (%zu samples)", metrics.test_rmse_phi_deg,
                metrics.test_rmse_theta_deg, samples.size());
  post_event(EventKind::kCalibration, buf);
}

}  // namespace hasel::service
