// The loop thread: the tick (sense -> estimate -> control -> supervisor, then publishing), the
// commands it executes between ticks, and the reset that restarts a hardware backend's devices.
#include "hasel/service/runtime.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <thread>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "hasel/common/error.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/request_limits.h"


namespace hasel::service {

// ---- the loop thread ----------------------------------------------------------------------------

// Runs on the loop thread, between ticks. Allocation-free: every object a command brings in was
// built by the submitter, and what it replaces goes back in the command.
namespace {
std::string_view command_name(CommandKind k) {
  switch (k) {
    case CommandKind::kArm: return "arm";
    case CommandKind::kDisarm: return "disarm";
    case CommandKind::kRun: return "run";
    case CommandKind::kCancel: return "cancel";
    case CommandKind::kReset: return "reset";
    case CommandKind::kConfigure: return "configure";
    case CommandKind::kCalibrate: return "calibrate";
    case CommandKind::kLoadModel: return "load_model";
    case CommandKind::kLimits: return "set_limits";
    case CommandKind::kInjectFault: return "inject_fault";
  }
  return "command";
}
}  // namespace

namespace {
constexpr const char* kNoRigEstimator =
    "refused: self-sensing needs an estimator fitted on this rig; run Calibrate (it closes the loop on mocap) first";
}  // namespace

// What the amplifiers hold passes to the controller in charge from the next tick (a run's start,
// a new controller while Armed). The controller in charge takes them over, bumpless, when they
// are a pose held that it can carry on (carries_over); otherwise it engages from its reset, the
// feedforward's co-contraction at once.
// - Held by a controller still engaging after arming from 0 V, they are that start-up's first
//   volts. Regression (issue 13): arm() then run() at once on self-sensing took ~0 V over as the
//   pose held; the integrators cancelled the feedforward, the GoTo's error wound up on slack
//   tendons, and runs ended 10.9 mm RMSE or latched `oscillation`.
// - Held by the paper's PID, they are not co-contracted, and ff-pi taking them over held ~0 V for
//   good. Regression (an outside test): Armed on paper, Configure(ff-pi), then a self-sensing
//   lemniscate latched `oscillation` (21.9 mm; 0.3 mm armed on ff-pi).
bool Runtime::carries_over(const control::Controller& from, const control::Controller& to) noexcept {
  return from.engaged() && (from.co_contracts() || !to.co_contracts());
}

void Runtime::hand_over(bool carry) noexcept {
  if (carry)
    loop_->take_over_on_next_tick();
  else
    loop_->cancel_take_over();
}

void Runtime::execute(Command& c) {
  auto r = safety::CommandResult::accepted();
  bool carry = true;
  using S = safety::SupervisorState;
  const S st = supervisor_->state();
  switch (c.kind) {
    case CommandKind::kArm:
      if (loop_->feedback() == rig::Feedback::kSelfSensing && !estimator_fitted_.load(std::memory_order_relaxed)) {
        r = safety::CommandResult::refused("%s", kNoRigEstimator);
        break;
      }
      if (st == S::kDisarmed) {  // arming never moves the arm: it must hang still first
        const double t = std::chrono::duration<double>(rig_time()).count();
        if (!rest_.at_rest(t)) {
          if (rest_.seen(t))
            r = safety::CommandResult::refused(
                "refused: arming needs the arm hanging still: by mocap it has been still for %.2f s of the %.2f s "
                "needed (its last step %.2f mm, beyond the %.2f mm still band); it swings back to rest after a "
                "ramp-down and settles on its own at 0 V",
                rest_.still_for_s(t), rest_.needed_s(t), rest_.last_move_mm(), rest_.config().band_mm);
          else
            r = safety::CommandResult::refused(
                "refused: arming needs the arm hanging still: without mocap nothing sees it, so the outputs must "
                "have held 0 V for %.1f s; they have for %.2f s",
                rest_.needed_s(t), rest_.still_for_s(t));
          break;
        }
      }
      r = supervisor_->arm(loop_->feedback() == rig::Feedback::kSelfSensing, true);
      if (r.ok && c.trajectory) {
        // Arming never moves the arm. Disarmed has held 0 V, so the arm hangs at rest: Armed holds
        // the rest pose (c.trajectory, built by the submitter) from a reference at rest, never the
        // last run's end, and the controller starts afresh. Only a run moves it from here.
        std::swap(trajectory_, c.trajectory);
        loop_->set_trajectory(trajectory_.get());
        loop_->reset_reference(trajectory_->sample(0.0).p_mm);
        controller_->reset();
        loop_->cancel_take_over();
      }
      break;
    case CommandKind::kDisarm:
      if (c.shutdown && st == S::kRunning) run_interrupted_ = true;
      if (st == S::kArming || st == S::kArmed || st == S::kRunning) supervisor_->stop();  // a ramp: the arm hangs on gravity
      break;
    case CommandKind::kRun:
    case CommandKind::kCalibrate:
      if (st != S::kArmed) {
        r = safety::CommandResult::refused("refused: running needs state armed, not %s", safety::to_string(st).data());
        break;
      }
      // Where the estimate is fitted (issue 13): a self-sensing run beyond the calibrated region
      // extrapolates the estimator, and estimator_range latches mid-run with the arm out there.
      // Judged here, with the estimator and the feedback in effect, so that neither a Configure
      // nor a Calibrate after the validation can slip a run past it.
      // Our estimator's region only. The paper's model (the paper's controller on self-sensing) is
      // the paper's, run as the paper ran it: fitted on its own lemniscate's mocap log, it covers
      // 18.0 deg, the paper PID's arm 4.4 mm behind the lemniscate's 19.3 deg reference. Its
      // estimator_range check guards it, as in shoulder-sim.
      if (c.kind == CommandKind::kRun && loop_->feedback() == rig::Feedback::kSelfSensing &&
          &estimator_for(loop_controller_, loop_->feedback()) == &model_->model &&
          c.max_angle_deg > calibrated_region_deg(model_->model)) {
        r = safety::CommandResult::refused(
            "refused: trajectory.angle_from_rest_deg: %.2f deg at t_s = %.2f, outside the estimator's calibrated region "
            "(%.2f deg: covered_cone_deg %.2f + %.0f); widen it (calibration.cone_deg, now %.0f, then Calibrate) or run "
            "on mocap feedback",
            c.max_angle_deg, c.max_angle_at_s, calibrated_region_deg(model_->model),
            model_->model.metrics().covered_cone_deg, estimation::kCalibratedRegionMargin_deg,
            cfg_.protocol.calibration.cone_deg);
        break;
      }
      if (c.controller && c.settings_version != configures_) {
        r = safety::CommandResult::refused(
            "refused: Configure changed the controller while this run was validated; run it again");
        break;
      }
      carry = carries_over(*controller_, c.controller ? *c.controller : *controller_);
      std::swap(trajectory_, c.trajectory);
      loop_->set_trajectory(trajectory_.get());
      // A live run (teleop) starts at rest on the reference Armed holds: nothing steps.
      trajectory_->begin_at(loop_->reference_mm());
      if (c.controller) {  // the paper's, on the Table II set for this run's shape (issue 13)
        std::swap(controller_, c.controller);
        loop_->set_controller(controller_.get());
      }
      if (c.kind == CommandKind::kCalibrate) {
        feedback_before_cal_ = loop_->feedback();
        loop_->set_feedback(rig::Feedback::kMocap);  // calibration closes the loop on mocap ([P])
        select_estimator();
        calibrating_ = true;
        cal_rest_from_s_ = c.rest_from_s;
        cal_resting_ = false;
      }
      r = supervisor_->start_running();
      if (!r.ok && c.controller) {  // the run's controller goes back with it
        std::swap(controller_, c.controller);
        loop_->set_controller(controller_.get());
      }
      // The run starts from the pose Armed holds: the controller takes the held voltages over
      // (a reset here dropped the integrators, and a run from 33 deg sagged 7 mm; issue 13).
      // Not while the Armed controller still engages after arming (hand_over()).
      if (r.ok) hand_over(carry);
      if (r.ok) {
        c.run_number = active_run_ = ++run_seq_;
        run_cancelled_ = false;
        run_interrupted_ = false;
      }
      break;
    case CommandKind::kCancel:
      if (st != S::kRunning) {
        r = safety::CommandResult::refused("refused: nothing is running (state %s)", safety::to_string(st).data());
        break;
      }
      run_cancelled_ = true;
      if (trajectory_ && trajectory_->live()) {
        // A teleop session stops through its own filter, jerk-limited, and then holds: swapping
        // in the hold at the pose below made the reference limiter brake at full acceleration in
        // one tick, 4 mm past it and back (an outside test: 240 000 mm/s^3 at 91 mm/s). The run
        // goes on, recorded, until the arm is at rest (tick()): ended at once, the rig said
        // Armed while the reference coasted 16 mm, and a run sent then braked at 4x the jerk
        // limit (the next outside test).
        trajectory_->stop_following();
        live_stop_from_s_ = rec_.t_s;
        live_stopping_ = true;
        break;
      }
      std::swap(trajectory_, c.trajectory);
      loop_->set_trajectory(trajectory_.get());
      supervisor_->finish_running();  // hold where it is
      break;
    case CommandKind::kReset:
      if (backend_->needs_recovery() && (st == S::kFault || st == S::kEStopped) && !c.reason.empty()) {
        // Latched, so the outputs are at 0 V and HV enable is off: the devices can be restarted.
        // The worker does it; tick() finishes this command once it has answered.
        if (pending_reset_ != nullptr) {
          r = safety::CommandResult::refused("refused: a reset is already restarting the DAQ");
          break;
        }
        pending_reset_ = &c;
        reset_from_state_ = st;
        reset_from_code_ = supervisor_->latched().code;
        recovery_.store(kRecoveryRequested, std::memory_order_release);
        recovery_.notify_one();
        return;
      }
      r = supervisor_->reset(c.reason);
      break;
    case CommandKind::kConfigure:
      if (st == S::kArming || st == S::kRunning || st == S::kStopping) {
        r = safety::CommandResult::refused("refused: configure only while not running (state %s)",
                                           safety::to_string(st).data());
        break;
      }
      // A change to self-sensing needs an estimator fitted on this rig, in any state. Regression
      // (an outside test): it was accepted while Disarmed or latched, though the docs said
      // refused; Arm then refused it. (shoulderd may start on self-sensing: that is no change.)
      if (c.settings.feedback == rig::Feedback::kSelfSensing && !estimator_fitted_.load(std::memory_order_relaxed) &&
          loop_->feedback() != rig::Feedback::kSelfSensing) {
        r = safety::CommandResult::refused("%s", kNoRigEstimator);
        break;
      }
      {
        // The paper's model this Configure brings goes into the loaded fit if it has none.
        const bool install = c.paper_model && !model_->paper_model;
        const estimation::PolynomialModel* paper = model_->paper_model ? &*model_->paper_model
                                                   : c.paper_model   ? &*c.paper_model
                                                                     : nullptr;
        const bool paper_ss = c.settings.controller == experiments::ControllerKind::kPaper &&
                              c.settings.feedback == rig::Feedback::kSelfSensing;
        if (paper_ss && paper == nullptr) {
          r = safety::CommandResult::refused(
              "refused: controller: the paper's controller on self-sensing estimates with the paper's model (its own "
              "front end's), fitted by the paper's recipe, which only the simulated rig runs (in virtual time); on "
              "this rig run the paper's controller on mocap feedback");
          break;
        }
        const estimation::PolynomialModel& est = paper_ss ? *paper : model_->model;
        // Nor onto self-sensing, or onto another estimator, with the arm held outside that
        // estimator's calibrated region (issue 13, an outside test): Armed on mocap at 35 deg, a
        // Configure to self-sensing closed the loop on an estimate 1 deg off, and every run back
        // was then refused for starting out there.
        const bool onto = loop_->feedback() != rig::Feedback::kSelfSensing ||
                          &est != &estimator_for(loop_controller_, loop_->feedback());
        if (c.settings.feedback == rig::Feedback::kSelfSensing && onto && st == S::kArmed) {
          const double at_deg = (rec_.mocap_valid ? control::workspace_angle_rad(rec_.phi_mocap_rad, rec_.theta_mocap_rad)
                                                  : control::workspace_angle_rad(rec_.p_est_mm)) *
                                180.0 / std::numbers::pi;
          if (!(at_deg <= calibrated_region_deg(est))) {
            // Name what the request changed: the feedback, or (already on self-sensing) the
            // controller that brings another estimator. Regression (an outside test): a
            // controller-only Configure was refused naming `feedback`.
            r = safety::CommandResult::refused(
                "refused: %s: the arm is %.2f deg from rest, outside the %s calibrated region (%.2f deg: "
                "covered_cone_deg %.2f + %.0f); move it inside on mocap feedback first",
                loop_->feedback() != rig::Feedback::kSelfSensing ? "feedback" : "controller", at_deg,
                paper_ss ? "paper model's" : "estimator's", calibrated_region_deg(est),
                est.metrics().covered_cone_deg, estimation::kCalibratedRegionMargin_deg);
            break;
          }
        }
        if (install) {
          model_->paper_model.swap(c.paper_model);  // moves, no allocation: c keeps an empty one
          c.paper_model_installed = true;
        }
      }
      loop_->set_feedback(c.settings.feedback);
      loop_controller_ = c.settings.controller;
      select_estimator();
      if (c.controller) {  // the new controller takes over what Armed holds, bumpless
        const bool carries = carries_over(*controller_, *c.controller);
        std::swap(controller_, c.controller);
        hand_over(carries);
        loop_->set_controller(controller_.get());
      }
      c.settings_version = ++configures_;
      break;
    case CommandKind::kLoadModel:
      if (st == S::kRunning || st == S::kArming) {
        // Between runs only; the calibration thread submits it once the path has ended.
        r = safety::CommandResult::refused("refused: a model loads only while not running (state %s)",
                                           safety::to_string(st).data());
        break;
      }
      // The paper's model stays: it is the paper's recipe's, not this calibration's path's (a paper
      // model fitted on our path ran away under the paper's PID; an outside test).
      if (!c.fit->paper_model) c.fit->paper_model.swap(model_->paper_model);
      std::swap(model_, c.fit);
      select_estimator();
      supervisor_->set_sensing_expectation(&model_->expectation);
      estimator_fitted_.store(true, std::memory_order_release);  // fitted on this rig, live
      if (c.controller) {  // the new controller takes over what Armed holds, bumpless
        const bool carries = carries_over(*controller_, *c.controller);
        std::swap(controller_, c.controller);
        hand_over(carries);
        loop_->set_controller(controller_.get());
      }
      break;
    case CommandKind::kLimits:
      r = supervisor_->set_limits(c.channel, c.limits);
      break;
    case CommandKind::kInjectFault:
      r = extras_->inject(c.script, c.fired, c.clear_faults);  // the old script leaves with c
      break;
  }
  finish(c, r);
}

void Runtime::select_estimator() noexcept {
  const auto& est = estimator_for(loop_controller_, loop_->feedback());
  loop_->set_estimator(&est);
  loop_->set_estimator_input(&est == &model_->model ? rig::EstimatorInput::kFrontEnd : rig::EstimatorInput::kAuxFrontEnd);
}

void Runtime::finish(Command& c, const safety::CommandResult& r) {
  if (!r.ok) supervisor_->log_refused(command_name(c.kind), r);  // every refusal is in the safety log
  hand_back(c, r);
}

void Runtime::hand_back(Command& c, const safety::CommandResult& r) {
  c.result = r;
  c.state_after = supervisor_->state();
  // Read the ownership before done: once done is set, a submitter that owns `c` may free it.
  const bool to_fanout = c.owner == CommandOwner::kFanout;
  c.done.store(true, std::memory_order_release);
  if (to_fanout) done_.push(&c);
}

bool Runtime::reset_recovering() {
  switch (recovery_.load(std::memory_order_acquire)) {
    case kRecoveryRequested:
      // The worker owns the devices. The loop is alive and keeps the watchdog fed; on a DAQ-paced
      // loop there is no read to wait in, so the slot is slept instead of spun.
      watchdog_->heartbeat();
      if (daq_paced_)
        std::this_thread::sleep_for(std::chrono::nanoseconds(static_cast<std::int64_t>(cfg_.protocol.loop.tick_s * 1e9)));
      return true;
    case kRecovered:
      recovery_.store(kRecoveryIdle, std::memory_order_relaxed);
      reset_settle_ticks_ = kResetSettleTicks;
      return false;
    case kRecoveryFailed: {
      recovery_.store(kRecoveryIdle, std::memory_order_relaxed);
      Command& c = *pending_reset_;
      pending_reset_ = nullptr;
      finish(c, safety::CommandResult::refused("refused: the %s backend did not restart: %s; the fault stays latched",
                                               backend_name_.c_str(), recovery_error_.data()));
      return false;
    }
    default: return false;
  }
}

void Runtime::recovery_worker() {
  for (;;) {
    recovery_.wait(kRecoveryIdle, std::memory_order_acquire);
    const int rs = recovery_.load(std::memory_order_acquire);
    if (rs == kRecoveryStop) return;
    if (rs != kRecoveryRequested) {  // an answer the loop has not taken yet
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
      continue;
    }
    // The driver error that left the devices needing a restart, named in the event (the event log
    // is what an operator reads afterwards; the loop's fault code alone does not say which device).
    const std::string cause = backend_->last_error();
    // The error that first needed the restart, kept across restarts that fail (their own error
    // then becomes the last one, and the first was lost from the events).
    if (recovery_cause_.empty()) recovery_cause_ = cause;
    spdlog::warn("reset: restarting the {} backend's devices (outputs at 0 V, HV enable off) after: {}", backend_name_,
                 cause.empty() ? "no error text" : cause);
    const bool ok = backend_->recover();
    std::string err = ok ? std::string() : backend_->last_error();
    if (err.empty() && !ok) err = "no error text";
    std::snprintf(recovery_error_.data(), recovery_error_.size(), "%s", err.c_str());
    if (ok) recoveries_.fetch_add(1, std::memory_order_relaxed);
    if (ok) spdlog::info("reset: the {} backend restarted", backend_name_);
    else spdlog::error("reset: the {} backend did not restart: {}", backend_name_, err);
    const std::string first = recovery_cause_ != cause && !recovery_cause_.empty() ? "; first: " + recovery_cause_ : "";
    const std::string after = cause.empty() ? std::string() : " (after: " + cause + first + ")";
    if (ok) recovery_cause_.clear();
    post_event(EventKind::kRecovery, ok ? "devices restarted for a reset" + after : "the devices did not restart: " + err + after);
    recovery_.store(ok ? kRecovered : kRecoveryFailed, std::memory_order_release);
  }
}

void Runtime::tick(std::uint32_t missed_periods) {
  // Lock-step with the simulated QTM under --time-scale: this slot passes without a tick
  // (backend_extras.cpp, SimExtras::hold_tick).
  if (extras_->hold_tick(qtm_.get())) return;
  if (pending_reset_ != nullptr && reset_recovering()) return;
  const auto started = std::chrono::steady_clock::now();
  // A deadline is physical only in real time. The simulated rig's plant advances inside the tick,
  // so under --time-scale a late tick cannot let HV act unsupervised: misses are then counted by
  // the runner but not reported to the supervisor.
  if (missed_periods > 0 && cfg_.time_scale == 1.0) loop_->note_missed_periods(missed_periods);
  // Commands between sense-to-output passes: a few per tick, never blocking.
  for (int i = 0; i < 4; ++i) {
    Command* c = nullptr;
    if (!commands_.pop(c)) break;
    execute(*c);
  }
  // A reset just handed the devices to the recovery thread: this tick must not touch them either.
  // Regression (a crash under load, hasel-loop in DaqmxAmplifiers::write): the tick that executed
  // the reset went on to read and write the devices while the worker was clearing their tasks.
  if (pending_reset_ != nullptr && reset_recovering()) return;
  // The reset a device restart held back, judged on the blocks the restarted devices delivered,
  // before this tick: the state it publishes is the reset's. Regression (an outside test): judged
  // after the tick, one published state said Fault with no fault latched.
  if (pending_reset_ != nullptr && reset_settle_ticks_ > 0 && --reset_settle_ticks_ == 0) {
    Command& c = *pending_reset_;
    pending_reset_ = nullptr;
    // Regression (an outside test): an e-stop pressed while the devices restarted was cleared by
    // this reset, which the operator had asked for the earlier fault. It stays latched now, and
    // so does a fault that latched meanwhile; the operator resets it on its own.
    if (supervisor_->state() != reset_from_state_ || supervisor_->latched().code != reset_from_code_)
      finish(c, safety::CommandResult::refused(
                    "refused: %s (%s) latched while the devices restarted for this reset; the devices are restarted, "
                    "reset again to clear it",
                    safety::to_string(supervisor_->state()).data(), safety::to_string(supervisor_->latched().code).data()));
    else
      finish(c, supervisor_->reset(c.reason));  // on blocks the restarted devices delivered
  }
  loop_->tick(rec_);
  {
    bool zero = true;
    for (const double kV : rec_.commanded_kV) zero = zero && std::abs(kV) <= 1e-6;
    const double t = std::chrono::duration<double>(rig_time()).count();
    rest_.update(t, zero, rec_.mocap_valid, rec_.p_mocap_mm);
    arm_at_rest_.store(rest_.at_rest(t), std::memory_order_release);
  }
  // A DAQ-paced loop waits in its read. A read that fails at once (an overflowed, removed or
  // invalid task: latched, 0 V, HV off) waits for nothing, and the loop spun at ~50k ticks/s on a
  // core, its history and subscribers flooded with the same failure, until a reset. Such a tick
  // takes its period from the host clock instead: never longer than a period, so never late.
  const bool unpaced = daq_paced_ && rec_.daq != drivers::DaqStatus::kOk;
  late_held_.store(supervisor_->timing_counters().late_ticks, std::memory_order_relaxed);
  wd_trips_at_rest_.store(supervisor_->timing_counters().watchdog_trips_at_rest, std::memory_order_relaxed);
  rig_now_ns_.store(rig_time().count(), std::memory_order_release);  // the QTM client's clock
  extras_->after_tick();  // the simulated QTM: this block's camera frames go out
  if (supervisor_->state() == safety::SupervisorState::kRunning && trajectory_ && rec_.t_s >= trajectory_->duration_s())
    supervisor_->finish_running();
  // A cancelled teleop session ends once its filter has brought the arm to rest (at most 3 s).
  if (live_stopping_ && supervisor_->state() == safety::SupervisorState::kRunning && trajectory_ &&
      (trajectory_->stopped() || rec_.t_s - live_stop_from_s_ > kLiveStopLimit_s)) {
    supervisor_->finish_running();
    live_stopping_ = false;
  }
  if (supervisor_->state() != safety::SupervisorState::kRunning) live_stopping_ = false;

  if (calibrating_) {
    if (rec_.state == safety::SupervisorState::kRunning && !cal_resting_ && rec_.t_s >= cal_rest_from_s_) {
      loop_->set_controller(&rest_controller_);  // the rest phase: 0 V from the next tick
      cal_resting_ = true;
    }
    if (rec_.state == safety::SupervisorState::kRunning) {
      experiments::LiveCalibrationSample cs;
      cs.at_rest = rec_.t_s >= cal_rest_from_s_ + experiments::kLiveCalibrationRestSettle_s;
      cs.sensing_V = rec_.sensing_V;
      cs.commanded_kV = rec_.commanded_kV;
      cs.q_mocap_mm = rec_.q_mocap_mm;
      cs.phi_mocap_rad = rec_.phi_mocap_rad;
      cs.theta_mocap_rad = rec_.theta_mocap_rad;
      cs.mocap_valid = rec_.mocap_valid;
      cal_q_->push(cs);  // wait-free; the calibration thread drains it every 20 ms
    }
    if (supervisor_->state() != safety::SupervisorState::kRunning) {
      calibrating_ = false;
      loop_->set_feedback(feedback_before_cal_);
      select_estimator();
      if (cal_resting_) {  // Armed holds with the run's controller again, from 0 V and at rest
        controller_->reset();
        loop_->cancel_take_over();
        loop_->set_controller(controller_.get());
        cal_resting_ = false;
      }
      const bool completed = trajectory_ && rec_.t_s >= trajectory_->duration_s() &&
                             supervisor_->state() == safety::SupervisorState::kArmed;
      cal_end_.store(completed ? 1 : 2, std::memory_order_release);
    }
  }

  StateSample s;
  s.sequence = rec_.tick;
  s.t_s = std::chrono::duration<double>(rig_time()).count();
  s.state = rec_.state;
  for (int i = 0; i < 3; ++i) {
    s.ref_mm[i] = rec_.p_ref_mm(i);
    s.est_mm[i] = rec_.p_est_mm(i);
    s.mocap_mm[i] = rec_.p_mocap_mm(i);
  }
  s.estimate_valid = rec_.estimate_valid;
  s.estimate_in_range = rec_.estimate_in_range;
  s.mocap_valid = rec_.mocap_valid;
  s.truth_valid = extras_->truth_tip_mm(s.truth_mm);
  s.q_ref_mm = rec_.q_ref_mm;
  s.q_est_mm = rec_.q_est_mm;
  s.commanded_kV = rec_.commanded_kV;
  s.sensing_V = rec_.sensing_V;
  s.latched = supervisor_->latched().code;
  s.latched_channel = supervisor_->latched().channel;
  s.overruns = runner_->overruns();
  s.compute_s = runner_->last_compute_s();
  s.published_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                       std::chrono::steady_clock::now().time_since_epoch()).count();
  // Recording: every Running tick, tagged with its run; the tick the run ends, an end marker that
  // says how. The recorder routes rows by these, never by a later look at the state. Tagged before
  // publishing, so the fan-out thread sees the end too.
  const bool recorded = active_run_ != 0;
  if (recorded) {
    s.run = active_run_;
    if (s.state != safety::SupervisorState::kRunning) {
      using S = safety::SupervisorState;
      const RunEnd end = run_cancelled_      ? RunEnd::kCancelled
                         : run_interrupted_ ? RunEnd::kInterrupted
                         : s.state == S::kArmed    ? RunEnd::kCompleted
                         : s.state == S::kFault    ? RunEnd::kFault
                         : s.state == S::kEStopped ? RunEnd::kEStopped
                                                   : RunEnd::kStopped;
      s.run_end = static_cast<std::uint8_t>(end);
      active_run_ = 0;
    }
  }
  // To the recorder before anyone can see the tick: the fan-out thread, woken below, writes an
  // ended run out (its final status) before it hands clients the state that follows. Pushed after
  // publishing, a loop thread preempted between the two (a busy host) let the fan-out look too
  // early, and a client that saw Armed read the run "running", without its figures (the busy-host
  // suite of issue 15: test_semantics, test_teleop).
  if (recorded) recorder_->push(s);  // wait-free
  slot_.publish(s);
  state_q_->push(s);  // wait-free; full means the fan-out thread is behind: subscribers see a gap
  // Wake the fan-out thread: a futex wake at most, never a wait (released only when taken).
  published_.notify();

  if (wave_subs_.load(std::memory_order_relaxed) > 0) {
    const auto& b = loop_->last_block();
    auto& w = *wave_scratch_;
    w.sequence = rec_.tick;
    w.t_s = s.t_s;
    w.sample_rate_Hz = b.sample_rate_Hz;
    w.volts_per_code = b.volts_per_code;
    const std::size_t n = std::min(b.num_samples, WaveformSample::kMaxCodes / kNumChannels);
    w.num_samples = static_cast<std::uint32_t>(n);
    std::copy_n(b.codes.begin(), static_cast<std::ptrdiff_t>(n * kNumChannels), w.codes.begin());
    wave_slot_.publish(w);
  }
  if (unpaced)
    std::this_thread::sleep_until(started + std::chrono::nanoseconds(static_cast<std::int64_t>(cfg_.protocol.loop.tick_s * 1e9)));
}

}  // namespace hasel::service
