#include <cstdarg>
#include "hasel/safety/supervisor.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <cstdio>
#include <cstring>

#include "hasel/common/error.h"

namespace hasel::safety {

namespace {
constexpr std::size_t idx(FaultCode c) { return static_cast<std::size_t>(c); }
constexpr int kNoChannel = static_cast<int>(kNumChannels);  // counter slot for rig-wide checks
}  // namespace

std::string_view to_string(TimingProfile p) { return p == TimingProfile::kStrict ? "strict" : "standard"; }

void apply_timing_profile(SafetyThresholds& t, TimingProfile p) {
  t.deadline_window_s = 1.0;
  if (p == TimingProfile::kStrict) {
    t.deadline_misses_to_fault = 3;
    t.deadline_misses_in_window = 10;
    t.watchdog_stale_s = 0.020;
  } else {
    t.deadline_misses_to_fault = 10;
    t.deadline_misses_in_window = 40;
    t.watchdog_stale_s = 0.050;
  }
}

std::string_view to_string(SupervisorState s) {
  switch (s) {
    case SupervisorState::kDisarmed: return "disarmed";
    case SupervisorState::kArming: return "arming";
    case SupervisorState::kArmed: return "armed";
    case SupervisorState::kRunning: return "running";
    case SupervisorState::kStopping: return "stopping";
    case SupervisorState::kFault: return "fault";
    case SupervisorState::kEStopped: return "estopped";
  }
  return "unknown";
}

Supervisor::Supervisor(drivers::AmplifierOutputs& amps, const SupervisorConfig& cfg, Watchdog* watchdog)
    : cfg_(cfg),
      out_(amps, cfg.output),
      watchdog_(watchdog),
      err_ring_(std::make_unique<std::array<double, kMaxWindowTicks>>()),
      ring_(std::make_unique<std::array<BlackBoxEntry, kBlackBoxTicks>>()),
      pool_(std::make_unique<std::array<FaultRecord, kPool>>()) {
  require(cfg.discharge_rate_kV_per_s > 0.0 && std::isfinite(cfg.discharge_rate_kV_per_s), "discharge_rate_kV_per_s",
          cfg.discharge_rate_kV_per_s, "must be positive");
  const auto& t = cfg.thresholds;
  require(t.deadline_misses_to_fault >= 1, "thresholds.deadline_misses_to_fault", t.deadline_misses_to_fault, "must be >= 1");
  require(std::isfinite(t.deadline_window_s) && t.deadline_window_s > 0.0 && t.deadline_window_s <= 10.0,
          "thresholds.deadline_window_s", t.deadline_window_s, "must be in (0, 10] s");
  require(t.deadline_misses_in_window >= 1 && t.deadline_misses_in_window <= kMaxLateInWindow,
          "thresholds.deadline_misses_in_window", t.deadline_misses_in_window,
          "must be 1.." + std::to_string(kMaxLateInWindow));
  require(std::isfinite(t.watchdog_stale_s) && t.watchdog_stale_s > 0.0, "thresholds.watchdog_stale_s",
          t.watchdog_stale_s, "must be positive");
  require(t.daq_failures_to_fault >= 1, "thresholds.daq_failures_to_fault", t.daq_failures_to_fault, "must be >= 1");
  require(t.sensing_persist_ticks >= 1, "thresholds.sensing_persist_ticks", t.sensing_persist_ticks, "must be >= 1");
  require(t.sensing_open_fraction > 0.5 && t.sensing_open_fraction < 1.0, "thresholds.sensing_open_fraction",
          t.sensing_open_fraction, "must be in (0.5, 1)");
  require(t.mocap_lost_s > 0.0, "thresholds.mocap_lost_s", t.mocap_lost_s, "must be positive");
  require(t.arming_ticks >= 1, "thresholds.arming_ticks", t.arming_ticks, "must be >= 1");
  const double tick_s = cfg.output.tick_s;
  const double max_window_s = static_cast<double>(kMaxWindowTicks) * tick_s;
  require(std::isfinite(t.oscillation_window_s) && t.oscillation_window_s >= 10.0 * tick_s &&
              t.oscillation_window_s <= max_window_s,
          "thresholds.oscillation_window_s", t.oscillation_window_s,
          "must be between 10 ticks and " + std::to_string(max_window_s) + " s");
  require(std::isfinite(t.oscillation_swing_mm) && t.oscillation_swing_mm > 0.0, "thresholds.oscillation_swing_mm",
          t.oscillation_swing_mm, "must be positive");
  require(std::isfinite(t.workspace_limit_deg) && t.workspace_limit_deg >= 45.0 && t.workspace_limit_deg <= 180.0,
          "thresholds.workspace_limit_deg", t.workspace_limit_deg, "must be in [45, 180] deg (the cone is 45; 180: off)");
  require(t.workspace_persist_ticks >= 1, "thresholds.workspace_persist_ticks", t.workspace_persist_ticks, "must be >= 1");
  require(t.saturation_fraction > 0.5 && t.saturation_fraction <= 1.0, "thresholds.saturation_fraction",
          t.saturation_fraction, "must be in (0.5, 1]");
  require(std::isfinite(t.saturation_window_s) && t.saturation_window_s > 0.0 && t.saturation_window_s <= 10.0,
          "thresholds.saturation_window_s", t.saturation_window_s, "must be in (0, 10] s");
  require(t.saturation_alternations >= 2 && t.saturation_alternations <= kMaxAlternations,
          "thresholds.saturation_alternations", t.saturation_alternations,
          "must be 2.." + std::to_string(kMaxAlternations));
  // On process start: Disarmed and 0 V, whatever the hardware held before (OutputStage wrote 0).
  amps.release_emergency();
}

void Supervisor::emit(const SafetyEvent& e) { events_q_.push(e); }  // full queue: the oldest survive

void Supervisor::log_refused(std::string_view command, const CommandResult& r) noexcept {
  if (r.ok) return;
  SafetyEvent e;
  e.kind = SafetyEvent::Kind::kRefused;
  e.tick = tick_;
  e.from = e.to = state_;
  const std::string_view why = r.message();
  std::snprintf(e.text.data(), e.text.size(), "%.*s: %.*s", static_cast<int>(command.size()), command.data(),
                static_cast<int>(why.size()), why.data());
  emit(e);
}

void Supervisor::transition(SupervisorState to, std::uint64_t tick, const char* why) {
  if (to == state_) return;
  SafetyEvent e;
  e.kind = SafetyEvent::Kind::kState;
  e.tick = tick;
  e.from = state_;
  e.to = to;
  std::strncpy(e.text.data(), why, e.text.size() - 1);
  state_ = to;
  emit(e);
}

CommandResult CommandResult::refused(const char* fmt, ...) noexcept {
  CommandResult r;
  va_list args;
  va_start(args, fmt);
  std::vsnprintf(r.text.data(), r.text.size(), fmt, args);
  va_end(args);
  return r;
}

CommandResult Supervisor::arm(bool needs_estimator, bool estimator_loaded) {
  if (state_ == SupervisorState::kFault || state_ == SupervisorState::kEStopped)
    return CommandResult::refused("refused: a fault is latched (%s); reset it first", to_string(latched_.code).data());
  if (state_ != SupervisorState::kDisarmed)
    return CommandResult::refused("refused: arming needs state disarmed, not %s", to_string(state_).data());
  if (needs_estimator && !estimator_loaded)
    return CommandResult::refused("refused: self-sensing feedback is selected and no estimator is loaded");
  // The last tick read the interlock open: say so now. Before, the arm was accepted and the self
  // test's first tick fell back to Disarmed, which a client waiting for Armed saw only as a
  // timeout (shoulderctl: 30 s, then "the rig stayed disarmed", exit 3: "no server").
  if (active_.test(idx(FaultCode::kInterlockOpen)))
    return CommandResult::refused("refused: the interlock is open (the door or the external e-stop loop); close it first");
  arming_good_ticks_ = 0;
  transition(SupervisorState::kArming, tick_, "arm requested");
  return CommandResult::accepted();
}

CommandResult Supervisor::start_running() {
  if (state_ != SupervisorState::kArmed)
    return CommandResult::refused("refused: running needs state armed, not %s", to_string(state_).data());
  transition(SupervisorState::kRunning, tick_, "trajectory started");
  return CommandResult::accepted();
}

void Supervisor::finish_running() {
  if (state_ == SupervisorState::kRunning) transition(SupervisorState::kArmed, tick_, "trajectory finished");
}

void Supervisor::stop() {
  if (state_ == SupervisorState::kArming) transition(SupervisorState::kDisarmed, tick_, "stop during arming");
  if (state_ == SupervisorState::kArmed || state_ == SupervisorState::kRunning)
    transition(SupervisorState::kStopping, tick_, "stop requested");
}

void Supervisor::disarm() {
  if (state_ == SupervisorState::kFault || state_ == SupervisorState::kEStopped) return;
  transition(SupervisorState::kDisarmed, tick_, "disarm requested");
  out_.apply(PerChannel{}, false);
}

void Supervisor::estop() noexcept {
  if (hv_enable_ != nullptr) hv_enable_->drop();  // the enable line gates the amplifiers: first
  out_.amplifiers().emergency_zero();  // thread-safe in every driver
  estop_requested_.store(true, std::memory_order_release);
}

void Supervisor::deadman_expired() noexcept { deadman_requested_.store(true, std::memory_order_release); }

namespace {
/// The checks whose condition latches whatever the state: the DAQ's and the sensing circuits'
/// (run_checks: `persistent` without an HV gate), and the amplifiers' own fault lines.
constexpr FaultCode kLatchesInAnyState[] = {
    FaultCode::kDaqError,         FaultCode::kDaqTimeout,   FaultCode::kDaqBlockSize, FaultCode::kDaqStaleCounter,
    FaultCode::kSensingNonFinite, FaultCode::kSensingOpen,  FaultCode::kSensingStuck, FaultCode::kSensingLost,
    FaultCode::kSensingShort,     FaultCode::kAmplifierFault};
}  // namespace

CommandResult Supervisor::reset(const std::string& reason) {
  if (state_ != SupervisorState::kFault && state_ != SupervisorState::kEStopped)
    return CommandResult::refused("refused: nothing to reset (state %s)", to_string(state_).data());
  if (reason.empty()) return CommandResult::refused("refused: a reset needs a reason");
  const FaultCode code = state_ == SupervisorState::kEStopped ? FaultCode::kEStop : latched_.code;
  if (code == FaultCode::kWatchdog && watchdog_ != nullptr) {
    watchdog_->rearm();  // the cause was a frozen loop; this call proves it runs again
  } else if (code != FaultCode::kEStop && code != FaultCode::kDeadman && active_.test(idx(code))) {
    return CommandResult::refused("refused: the cause is still present (%s)", to_string(code).data());
  }
  // A trip while latched for another cause (a stall after the fault) is stale as well: this reset
  // runs on the loop, so the loop runs again; the trip zeroed the outputs and Disarmed keeps them
  // at 0 V. Left tripped, it refused every reset for as long as the process ran.
  if (watchdog_ != nullptr && watchdog_->tripped()) watchdog_->rearm();
  // Another cause that latches in any state (HV or not) would latch again on the next tick: a
  // reset answered "ok" would be a lie. Refuse it and name the cause (the latched one is above).
  for (const FaultCode other : kLatchesInAnyState)
    if (other != code && active_.test(idx(other)))
      return CommandResult::refused("refused: another cause is present and would latch at once (%s)", to_string(other).data());
  out_.amplifiers().release_emergency();
  latched_ = FaultInfo{};
  for (auto& c : counters_) c.fill(0);
  reset_limit_cycle_checks();
  late_count_ = 0;
  SafetyEvent e;
  e.kind = SafetyEvent::Kind::kReset;
  e.tick = tick_;
  e.from = state_;
  e.to = SupervisorState::kDisarmed;
  std::strncpy(e.text.data(), reason.c_str(), e.text.size() - 1);
  emit(e);
  state_ = SupervisorState::kDisarmed;
  return CommandResult::accepted();
}

CommandResult Supervisor::set_limits(std::size_t ch, const ChannelLimits& l) {
  if (ch >= kNumChannels) return CommandResult::refused("channel %zu: no such channel", ch);
  if (state_ != SupervisorState::kDisarmed)
    return CommandResult::refused("refused: limits change only while disarmed (state %s)", to_string(state_).data());
  const char* name = kChannelNames[ch].data();
  if (!(std::isfinite(l.limit_kV) && l.limit_kV >= 0.0 && l.limit_kV <= kHardCeiling_kV))
    return CommandResult::refused("channels.%s.limit_kV = %g: must be in [0, 5.5] kV (the compiled-in ceiling)", name,
                                  l.limit_kV);
  if (!(std::isfinite(l.slew_kV_per_s) && l.slew_kV_per_s > 0.0))
    return CommandResult::refused("channels.%s.slew_kV_per_s = %g: must be positive", name, l.slew_kV_per_s);
  // What the channel's amplifier can do, here where the limits take effect, whoever asks (the
  // service checks the request first to answer INVALID_ARGUMENT). Allocation-free.
  const auto& amp = out_.amplifiers().info(static_cast<Channel>(ch));
  if (l.limit_kV > drivers::reach_kV(amp))
    return CommandResult::refused("channels.%s.limit_kV = %g: above what its amplifier (%s) reaches, %g kV", name,
                                  l.limit_kV, amp.model.c_str(), drivers::reach_kV(amp));
  if (l.slew_kV_per_s > amp.slew_rate_kV_per_s)
    return CommandResult::refused("channels.%s.slew_kV_per_s = %g: faster than its amplifier (%s) slews, %g kV/s", name,
                                  l.slew_kV_per_s, amp.model.c_str(), amp.slew_rate_kV_per_s);
  SafetyEvent e;
  e.kind = SafetyEvent::Kind::kLimits;
  e.tick = tick_;
  e.channel = static_cast<int>(ch);
  e.old_value = out_.config().channel[ch].limit_kV;
  e.new_value = l.limit_kV;
  std::snprintf(e.text.data(), e.text.size(), "slew %.3g -> %.3g kV/s", out_.config().channel[ch].slew_kV_per_s,
                l.slew_kV_per_s);
  out_.set_limits(ch, l);
  emit(e);
  return CommandResult::accepted();
}

void Supervisor::reset_limit_cycle_checks() {
  err_head_ = err_len_ = 0;
  err_sum_ = err2_sum_ = 0.0;
  pairs_ = {};
}

bool Supervisor::persistent(std::size_t code, int channel, bool condition, int ticks_needed, bool relevant) {
  int& c = counters_[code][static_cast<std::size_t>(channel < 0 ? kNoChannel : channel)];
  c = condition && relevant ? c + 1 : 0;
  if (condition) active_.set(code);
  return c >= ticks_needed;
}

void Supervisor::latch(FaultCode code, int channel, double value, double threshold, const TickInputs& in) {
  active_.set(idx(code));
  if (state_ == SupervisorState::kFault || state_ == SupervisorState::kEStopped) return;  // first cause wins
  latched_ = {code, channel, value, threshold, static_cast<std::uint8_t>(state_), in.tick, in.t_s, in.trajectory_t_s};
  // Snapshot the black box, oldest first, into a pooled record for the fault log.
  FaultRecord& p = (*pool_)[pool_next_];
  pool_next_ = (pool_next_ + 1) % kPool;
  const std::size_t start = (ring_head_ + kBlackBoxTicks - ring_len_) % kBlackBoxTicks;
  for (std::size_t i = 0; i < ring_len_; ++i) p.black_box[i] = (*ring_)[(start + i) % kBlackBoxTicks];
  p.black_box_len = ring_len_;
  static_cast<FaultInfo&>(p) = latched_;
  faults_q_.push(static_cast<std::uint8_t>(&p - pool_->data()));
  transition(code == FaultCode::kEStop ? SupervisorState::kEStopped : SupervisorState::kFault, in.tick,
             to_string(code).data());
}

void Supervisor::record_black_box(const PerChannel& request_kV, const TickInputs& in) {
  BlackBoxEntry& e = (*ring_)[ring_head_];
  e.tick = in.tick;
  e.t_s = in.t_s;
  e.request_kV = request_kV;
  e.commanded_kV = out_.commanded_kV();
  e.sensing_V = in.sensing_V;
  e.phi_est_rad = in.phi_est_rad;
  e.theta_est_rad = in.theta_est_rad;
  e.phi_mocap_rad = in.phi_mocap_rad;
  e.theta_mocap_rad = in.theta_mocap_rad;
  e.mocap_valid = in.mocap_valid;
  e.estimate_in_range = in.estimate_in_range;
  e.state = static_cast<std::uint8_t>(state_);
  ring_head_ = (ring_head_ + 1) % kBlackBoxTicks;
  ring_len_ = std::min(ring_len_ + 1, kBlackBoxTicks);
}

void Supervisor::run_checks(const PerChannel& request_kV, const TickInputs& in) {
  const auto& t = cfg_.thresholds;
  const bool hv = hv_allowed();
  const auto per_s = [&](double s) { return std::max(1, static_cast<int>(std::ceil(s / in.tick_s - 1e-9))); };

  // The independent watchdog already zeroed the outputs; make it a latched fault.
  const bool at_rest = state_ == SupervisorState::kDisarmed &&
                       std::all_of(out_.commanded_kV().begin(), out_.commanded_kV().end(), [](double v) { return v == 0.0; });
  if (watchdog_ != nullptr && watchdog_->tripped()) {
    if (at_rest) {
      // Disarmed at 0 V a stall puts nothing at risk: count it, rearm the watchdog and lift the
      // enable line it dropped (the outputs are 0 and Disarmed keeps them there). Graded, not latched.
      ++timing_.watchdog_trips_at_rest;
      watchdog_->rearm();
      out_.amplifiers().release_emergency();
    } else {
      active_.set(idx(FaultCode::kWatchdog));
      latch(FaultCode::kWatchdog, -1, std::chrono::duration<double>(watchdog_->trip_age()).count(), t.watchdog_stale_s, in);
    }
  }
  // Loop deadline, graded: a late tick holds its outputs (tick()) and is counted; the fault comes
  // from the budget: N missed periods in a row (one stall of N periods counts as N: its length is
  // what left HV unsupervised), or M late periods within the window. Counted only with HV on.
  const std::uint32_t missed = in.missed_periods;
  if (missed > 0) {
    ++timing_.late_ticks;
    timing_.missed_periods += missed;
    timing_.longest_stall_periods = std::max(timing_.longest_stall_periods, missed);
    active_.set(idx(FaultCode::kLoopDeadline));
  }
  int& in_a_row = counters_[idx(FaultCode::kLoopDeadline)][kNoChannel];
  in_a_row = missed > 0 && hv ? static_cast<int>(std::min<std::uint32_t>(static_cast<std::uint32_t>(in_a_row) + missed, 1u << 30)) : 0;
  if (in_a_row >= t.deadline_misses_to_fault) latch(FaultCode::kLoopDeadline, -1, in_a_row, t.deadline_misses_to_fault, in);
  if (!hv) {
    late_count_ = 0;
  } else if (missed > 0) {
    // Each missed period is one entry (at most the ring's size: more already exceeds any budget).
    for (std::uint32_t k = 0; k < std::min<std::uint32_t>(missed, kMaxLateInWindow); ++k) {
      late_ticks_[late_head_] = in.tick;
      late_head_ = (late_head_ + 1) % kMaxLateInWindow;
      late_count_ = std::min<std::size_t>(late_count_ + 1, kMaxLateInWindow);
    }
    const auto m = static_cast<std::size_t>(t.deadline_misses_in_window);
    const auto window_ticks = static_cast<std::uint64_t>(per_s(t.deadline_window_s));
    if (late_count_ >= m && in.tick - late_ticks_[(late_head_ + kMaxLateInWindow - m) % kMaxLateInWindow] < window_ticks) {
      active_.set(idx(FaultCode::kLoopDeadline));
      latch(FaultCode::kLoopDeadline, -1, static_cast<double>(m), t.deadline_window_s, in);
    }
  }
  // DAQ.
  if (persistent(idx(FaultCode::kDaqError), -1, in.daq == drivers::DaqStatus::kError, t.daq_failures_to_fault))
    latch(FaultCode::kDaqError, -1, t.daq_failures_to_fault, t.daq_failures_to_fault, in);
  if (persistent(idx(FaultCode::kDaqTimeout), -1, in.daq == drivers::DaqStatus::kTimeout, t.daq_failures_to_fault))
    latch(FaultCode::kDaqTimeout, -1, t.daq_failures_to_fault, t.daq_failures_to_fault, in);
  const bool daq_ok = in.daq == drivers::DaqStatus::kOk;
  if (daq_ok) {
    const bool size_bad = in.num_samples != in.expected_samples;
    if (size_bad) active_.set(idx(FaultCode::kDaqBlockSize));
    if (size_bad) latch(FaultCode::kDaqBlockSize, -1, static_cast<double>(in.num_samples), static_cast<double>(in.expected_samples), in);
    const bool stale = have_last_sample_ && in.first_sample == last_first_sample_;
    if (persistent(idx(FaultCode::kDaqStaleCounter), -1, stale, t.daq_stale_ticks))
      latch(FaultCode::kDaqStaleCounter, -1, static_cast<double>(in.first_sample), static_cast<double>(last_first_sample_), in);
    last_first_sample_ = in.first_sample;
    have_last_sample_ = true;

    // Sensing plausibility, per channel.
    int shorted = 0;
    for (std::size_t c = 0; c < kNumChannels; ++c) {
      const int ch = static_cast<int>(c);
      const double v = in.sensing_V[c];
      if (persistent(idx(FaultCode::kSensingNonFinite), ch, !std::isfinite(v), 1))
        latch(FaultCode::kSensingNonFinite, ch, v, 0.0, in);
      if (!std::isfinite(v)) continue;
      const double open_V = std::min(t.sensing_rail_V, t.sensing_open_fraction * in.excitation_rms_V);
      if (persistent(idx(FaultCode::kSensingOpen), ch, v > open_V, t.sensing_persist_ticks))
        latch(FaultCode::kSensingOpen, ch, v, open_V, in);
      if (v < t.sensing_short_V) ++shorted;
      if (persistent(idx(FaultCode::kSensingStuck), ch, in.sensing_stuck[c], t.sensing_persist_ticks))
        latch(FaultCode::kSensingStuck, ch, v, 0.0, in);
    }
    // One channel near 0: its electrodes are shorted. All of them: the excitation is gone.
    const bool lost = shorted == static_cast<int>(kNumChannels);
    if (persistent(idx(FaultCode::kSensingLost), -1, lost, t.sensing_persist_ticks))
      latch(FaultCode::kSensingLost, -1, in.sensing_V[0], t.sensing_short_V, in);
    for (std::size_t c = 0; c < kNumChannels && !lost; ++c) {
      const double v = in.sensing_V[c];
      if (persistent(idx(FaultCode::kSensingShort), static_cast<int>(c), std::isfinite(v) && v < t.sensing_short_V,
                     t.sensing_persist_ticks))
        latch(FaultCode::kSensingShort, static_cast<int>(c), v, t.sensing_short_V, in);
    }
    // Sensing vs model: the HV commanded should show in the channel's own sensing signal. The
    // command is lagged by the actuator's response (50 ms) before the comparison.
    const double a = sensing_lag_alpha(in.tick_s);
    for (std::size_t c = 0; c < kNumChannels; ++c) {
      lagged_cmd_kV_[c] += a * (out_.commanded_kV()[c] - lagged_cmd_kV_[c]);
      double expect = 0.0;
      const bool checkable = expectation_ != nullptr && hv && lagged_cmd_kV_[c] >= t.sensing_model_min_kV &&
                             std::isfinite(in.sensing_V[c]) && expectation_->expected_V(c, lagged_cmd_kV_[c], expect);
      const double residual = checkable ? std::abs(in.sensing_V[c] - expect) : 0.0;
      if (persistent(idx(FaultCode::kSensingModel), static_cast<int>(c), checkable && residual > t.sensing_model_tolerance_V,
                     per_s(t.sensing_model_persist_s)))
        latch(FaultCode::kSensingModel, static_cast<int>(c), residual, t.sensing_model_tolerance_V, in);
    }
  }
  // Feedback sources and the interlock. The condition is evaluated in every state (a reset is
  // refused while it holds); it latches only while HV is on, when it matters, and during the
  // self test: arming on mocap feedback without fresh frames must not reach Armed.
  const bool mocap_lost = in.mocap_in_use && in.mocap_age_s > t.mocap_lost_s;
  if (persistent(idx(FaultCode::kMocapLost), -1, mocap_lost, 1, hv || state_ == SupervisorState::kArming))
    latch(FaultCode::kMocapLost, -1, in.mocap_age_s, t.mocap_lost_s, in);
  // The estimator's range only matters while HV is on: at 0 V nothing moves, and an estimate
  // outside its range at rest (a model trained without the rest pose) must not keep the fault
  // from being reset into a state the rig can be armed from. So the condition is evaluated only
  // while a channel is commanded above 0 V (a reset waits for the ramp-down to finish).
  const bool hv_on = std::any_of(out_.commanded_kV().begin(), out_.commanded_kV().end(), [](double v) { return v > 0.0; });
  const bool out_of_range = in.estimator_in_use && !in.estimate_in_range && hv_on;
  if (persistent(idx(FaultCode::kEstimatorRange), -1, out_of_range, per_s(t.estimator_range_persist_s), hv))
    latch(FaultCode::kEstimatorRange, -1, 0.0, t.estimator_range_persist_s, in);
  // Tracking is judged whenever HV is allowed: Armed holds a pose with the same controller, and a
  // controller that cannot hold it (gains configured while Armed) must not swing the arm unseen.
  if (persistent(idx(FaultCode::kTrackingError), -1,
                 hv && in.tracking_active && in.tracking_error_mm > t.tracking_error_mm,
                 per_s(t.tracking_persist_s)))
    latch(FaultCode::kTrackingError, -1, in.tracking_error_mm, t.tracking_error_mm, in);
  // Limit cycles: the check above wants 2 s in a row and an oscillation resets it every swing.
  // (1) How much the tracking error swings: its standard deviation over a sliding window, while
  // HV is allowed and tracking (Armed holding, or Running). A steady error has none (the check above owns that); a limit cycle
  // swings the error between ~0 and its amplitude on every half period. The window restarts
  // whenever tracking stops, so a run's start is never judged on the previous one. An estimate
  // outside its training range is not a measurement: its ticks are left out (estimator_range
  // covers them), and so are non-finite errors.
  const bool tracking = hv && in.tracking_active;
  const bool measured = std::isfinite(in.tracking_error_mm) && (!in.estimator_in_use || in.estimate_in_range);
  if (!tracking) {
    err_head_ = err_len_ = 0;
    err_sum_ = err2_sum_ = 0.0;
  } else if (measured) {
    const std::size_t window = std::min(kMaxWindowTicks, static_cast<std::size_t>(per_s(t.oscillation_window_s)));
    auto& ring = *err_ring_;
    if (err_len_ == window) {
      const double old = ring[(err_head_ + kMaxWindowTicks - window) % kMaxWindowTicks];
      err_sum_ -= old;
      err2_sum_ -= old * old;
      --err_len_;
    }
    const double e = in.tracking_error_mm;
    ring[err_head_] = e;
    err_head_ = (err_head_ + 1) % kMaxWindowTicks;
    ++err_len_;
    err_sum_ += e;
    err2_sum_ += e * e;
    if (err_len_ == window) {  // judged on a full window only
      const double n = static_cast<double>(window), mean = err_sum_ / n;
      const double swing = std::sqrt(std::max(0.0, err2_sum_ / n - mean * mean));
      peaks_.window_swing_mm = std::max(peaks_.window_swing_mm, swing);
      if (swing > t.oscillation_swing_mm) {
        active_.set(idx(FaultCode::kOscillation));
        latch(FaultCode::kOscillation, -1, swing, t.oscillation_swing_mm, in);
      }
    }
  }
  // (2) Antagonists trading places at the limit: one of a pair at the limit, then the other, N
  // times within the window. The commands are this supervisor's own (last tick's output).
  if (hv) {
    const std::uint64_t window_ticks = static_cast<std::uint64_t>(std::max(1, per_s(t.saturation_window_s)));
    for (std::size_t p = 0; p < pairs_.size(); ++p) {
      const std::size_t a = 2 * p, b = 2 * p + 1;
      const auto& lim = out_.config().channel;
      const bool a_at = out_.commanded_kV()[a] >= t.saturation_fraction * lim[a].limit_kV;
      const bool b_at = out_.commanded_kV()[b] >= t.saturation_fraction * lim[b].limit_kV;
      const int side = a_at && !b_at ? 1 : (b_at && !a_at ? -1 : 0);
      auto& pr = pairs_[p];
      if (side != 0 && side != pr.side) {
        if (pr.side != 0) {
          pr.flips[pr.head] = in.tick;
          pr.head = (pr.head + 1) % kMaxAlternations;
          pr.count = std::min<std::size_t>(pr.count + 1, kMaxAlternations);
        }
        pr.side = side;
      }
      std::size_t in_window = 0;  // alternations within the window, newest first
      while (in_window < pr.count &&
             in.tick - pr.flips[(pr.head + kMaxAlternations - 1 - in_window) % kMaxAlternations] < window_ticks)
        ++in_window;
      peaks_.alternations = std::max(peaks_.alternations, static_cast<int>(in_window));
      const auto n = static_cast<std::size_t>(t.saturation_alternations);
      if (pr.count >= n) {
        const std::uint64_t nth = pr.flips[(pr.head + kMaxAlternations - n) % kMaxAlternations];
        if (in.tick - nth < window_ticks) {
          active_.set(idx(FaultCode::kSaturation));
          latch(FaultCode::kSaturation, static_cast<int>(a), static_cast<double>(n), t.saturation_window_s, in);
        }
      }
    }
  } else {
    pairs_ = {};
  }
  // The arm itself outside the workspace: every reference is inside the 45 deg cone (validation
  // and the reference limiter), so a measured pose beyond it plus a margin is a controller that
  // does not hold (gains configured while Armed, a plant slower than modelled). The pose is the
  // mocap's, else an in-range estimate's.
  {
    const bool have_pose = in.mocap_valid || (in.estimator_in_use && in.estimate_in_range);
    const double phi = in.mocap_valid ? in.phi_mocap_rad : in.phi_est_rad;
    const double theta = in.mocap_valid ? in.theta_mocap_rad : in.theta_est_rad;
    const double angle_deg =
        have_pose ? std::acos(std::clamp(std::cos(phi) * std::cos(theta), -1.0, 1.0)) * 180.0 / std::numbers::pi : 0.0;
    if (persistent(idx(FaultCode::kWorkspace), -1, have_pose && angle_deg > t.workspace_limit_deg, t.workspace_persist_ticks, hv))
      latch(FaultCode::kWorkspace, -1, angle_deg, t.workspace_limit_deg, in);
  }
  for (std::size_t c = 0; c < kNumChannels; ++c)
    if (persistent(idx(FaultCode::kAmplifierFault), static_cast<int>(c), in.amplifier_fault[c], 1))
      latch(FaultCode::kAmplifierFault, static_cast<int>(c), 1.0, 0.0, in);
  // The interlock (a door, the external e-stop loop) latches wherever HV enable is on: Stopping
  // too, whose ramp-down from 5.5 kV can last 275 ms. Before, only Armed and Running counted, and
  // an interlock that opened during a ramp left HV enable on until the ramp ended.
  if (persistent(idx(FaultCode::kInterlockOpen), -1, !in.interlock_closed, 1, hv || state_ == SupervisorState::kStopping))
    latch(FaultCode::kInterlockOpen, -1, 0.0, 0.0, in);
  // The request itself: evaluated in every state, so a reset is refused while the controller
  // keeps producing non-finite values.
  for (double r : request_kV)
    if (!std::isfinite(r)) active_.set(idx(FaultCode::kNonFiniteRequest));
}

OutputReport Supervisor::tick(const PerChannel& request_kV, const TickInputs& in) {
  tick_ = in.tick;
  active_.reset();
  if (estop_requested_.exchange(false, std::memory_order_acq_rel)) {
    if (state_ == SupervisorState::kFault) {  // an e-stop overrides a latched fault
      transition(SupervisorState::kEStopped, in.tick, "estop");
      latched_.code = FaultCode::kEStop;
    } else {
      latch(FaultCode::kEStop, -1, 0.0, 0.0, in);
    }
  }
  if (deadman_requested_.exchange(false, std::memory_order_acq_rel) &&
      (hv_allowed() || state_ == SupervisorState::kArming))
    latch(FaultCode::kDeadman, -1, 0.0, 0.0, in);
  run_checks(request_kV, in);

  // Arming: preconditions over consecutive good ticks, 0 V meanwhile.
  if (state_ == SupervisorState::kArming) {
    const bool sensing_ok = !active_.test(idx(FaultCode::kSensingNonFinite)) && !active_.test(idx(FaultCode::kSensingOpen)) &&
                            !active_.test(idx(FaultCode::kSensingShort)) && !active_.test(idx(FaultCode::kSensingLost)) &&
                            !active_.test(idx(FaultCode::kSensingStuck)) && in.daq == drivers::DaqStatus::kOk;
    if (!in.interlock_closed) {
      transition(SupervisorState::kDisarmed, in.tick, "arming failed: interlock open");
      SafetyEvent e;
      e.kind = SafetyEvent::Kind::kRefused;
      e.tick = in.tick;
      std::strncpy(e.text.data(), "arm: interlock open", e.text.size() - 1);
      emit(e);
    } else if (sensing_ok && ++arming_good_ticks_ >= cfg_.thresholds.arming_ticks) {
      transition(SupervisorState::kArmed, in.tick, "self test passed");
    } else if (!sensing_ok) {
      arming_good_ticks_ = 0;
    }
  }

  OutputReport rep;
  switch (state_) {
    case SupervisorState::kArmed:
    case SupervisorState::kRunning: {
      // A late tick holds the outputs: the controller's request was computed off its period,
      // and the held value is inside every limit. The budget above decides when it is a fault.
      const PerChannel held = out_.commanded_kV();
      rep = out_.apply(in.missed_periods > 0 ? held : request_kV, true);
      if (rep.any_fault()) {
        for (std::size_t c = 0; c < kNumChannels; ++c) {
          if (rep.non_finite[c]) latch(FaultCode::kNonFiniteRequest, static_cast<int>(c), request_kV[c], 0.0, in);
          if (rep.out_of_range[c]) latch(FaultCode::kOutputRange, static_cast<int>(c), request_kV[c], 0.0, in);
        }
        if (rep.driver_error) latch(FaultCode::kDriverWrite, -1, 0.0, 0.0, in);
        // Act on it in this very tick.
        rep = out_.apply(PerChannel{}, false);
      }
      break;
    }
    case SupervisorState::kStopping: {
      rep = out_.ramp_down(cfg_.discharge_rate_kV_per_s);
      if (std::all_of(out_.commanded_kV().begin(), out_.commanded_kV().end(), [](double v) { return v == 0.0; }))
        transition(SupervisorState::kDisarmed, in.tick, "ramp-down complete");
      break;
    }
    case SupervisorState::kFault:
      rep = response_of(latched_.code) == FaultResponse::kImmediate ? out_.apply(PerChannel{}, false)
                                                                      : out_.ramp_down(cfg_.discharge_rate_kV_per_s);
      break;
    case SupervisorState::kEStopped:
    case SupervisorState::kDisarmed:
    case SupervisorState::kArming:
      rep = out_.apply(PerChannel{}, false);
      break;
  }
  // The HV-enable line follows the state, set on a change only: on in Armed, Running and Stopping
  // (where HV may act), off everywhere else, so a fault or an e-stop drops it in the tick that
  // latches it. estop() and the watchdog drop it from their own threads before that.
  const bool hv_wanted = state_ == SupervisorState::kArmed || state_ == SupervisorState::kRunning ||
                         state_ == SupervisorState::kStopping;
  // A drop the line did not take (its device gone: an unplugged myDAQ) is retried every tick
  // until it does. Before, the failed drop counted as done and was never tried again, so a device
  // plugged back in kept HV enable high in Fault until a reset.
  if (hv_enable_ != nullptr && (hv_wanted != hv_enable_on_ || hv_drop_unconfirmed_)) {
    const bool ok = hv_enable_->set(hv_wanted);
    hv_enable_on_ = hv_wanted && ok;
    hv_drop_unconfirmed_ = !hv_wanted && !ok;
    if (!ok && hv_wanted) {  // the line cannot be raised: HV cannot act, and the driver is suspect
      latch(FaultCode::kDriverWrite, -1, 1.0, 0.0, in);
      rep = out_.apply(PerChannel{}, false);
    }
  }
  record_black_box(request_kV, in);
  return rep;
}

bool Supervisor::pop_fault(FaultRecord& out) {
  std::uint8_t i = 0;
  if (!faults_q_.pop(i)) return false;
  out = (*pool_)[i];
  return true;
}

bool Supervisor::pop_event(SafetyEvent& out) { return events_q_.pop(out); }

}  // namespace hasel::safety
