#pragma once
// The supervisor owns the OutputStage, so it owns the only path to the amplifiers. It runs the
// lifecycle, every watchdog and plausibility check, latches faults until an explicit reset, and
// keeps a black box of the last 2 s of ticks. Nothing in tick() blocks, allocates, logs or
// throws: fault records and events leave through lock-free single-producer queues.
#include <array>
#include <atomic>
#include <bitset>
#include <boost/lockfree/spsc_queue.hpp>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

#include "hasel/drivers/sensing_daq.h"
#include "hasel/safety/fault.h"
#include "hasel/drivers/digital_io.h"
#include "hasel/safety/output_stage.h"
#include "hasel/safety/sensing_expectation.h"
#include "hasel/safety/watchdog.h"

namespace hasel::safety {

enum class SupervisorState : std::uint8_t { kDisarmed, kArming, kArmed, kRunning, kStopping, kFault, kEStopped };
std::string_view to_string(SupervisorState s);

/// The timing bounds as a stated profile (docs/SAFETY.md says why each is safe).
///   strict:   a PREEMPT_RT host: 3 late ticks in a row or 10 in 1 s fault; 20 ms hard freeze bound.
///   standard: a stock kernel (the rig config's default): 10 in a row or 40 in 1 s; 50 ms freeze bound.
enum class TimingProfile : std::uint8_t { kStrict, kStandard };
std::string_view to_string(TimingProfile p);

/// Each check's threshold. docs/SAFETY.md gives the response and the test of each. The timing
/// defaults here are the strict profile's; `apply_timing_profile` sets either.
struct SafetyThresholds {
  int deadline_misses_to_fault = 3;       ///< one late tick: hold and count; N missed periods in a row (one long stall counts its length): fault
  double deadline_window_s = 1.0;         ///< ... or this many late ticks within this window:
  int deadline_misses_in_window = 10;     ///<     a host that keeps the loop late, stall after stall
  double watchdog_stale_s = 0.020;        ///< heartbeat age that trips the independent watchdog (the hard freeze bound)
  int daq_failures_to_fault = 2;          ///< consecutive read errors or timeouts (one: hold)
  int daq_stale_ticks = 2;                ///< ticks the sample counter may stand still
  double sensing_open_fraction = 0.95;    ///< V_H above this fraction of V_AC (rms): open
  double sensing_rail_V = 9.5;            ///< or above this: railed
  double sensing_short_V = 0.3;           ///< V_H below this: short (all channels: signal lost)
  int sensing_persist_ticks = 4;          ///< open/short/stuck must persist this long (20 ms)
  double sensing_model_tolerance_V = 1.5; ///< |V_H - expected(command)| beyond this ...
  double sensing_model_persist_s = 0.2;   ///< ... for this long: breakdown or torn pouch
  double sensing_model_min_kV = 1.0;      ///< the check runs above this (lagged) command
  double mocap_lost_s = 0.100;            ///< no valid frame for this long with mocap feedback
  double estimator_range_persist_s = 0.5; ///< estimator inputs out of range this long
  double tracking_error_mm = 40.0;        ///< tracking error above this (a runaway, not a slow controller) ...
  double tracking_persist_s = 2.0;        ///< ... for this long
  /// The tracking check above resets on every swing of a limit cycle; these two do not.
  double oscillation_window_s = 1.0;      ///< the tracking error's standard deviation over this window ...
  double oscillation_swing_mm = 15.0;     ///< ... above this, while Running: a limit cycle
  double saturation_fraction = 0.95;      ///< a channel "at the limit": command >= this x its limit_kV
  double workspace_limit_deg = 50.0;      ///< measured tip angle from rest above this with HV allowed: fault
  int workspace_persist_ticks = 2;        ///< ... on this many ticks in a row (one noisy frame is not a pose)
  double saturation_window_s = 1.0;       ///< antagonists trading places at the limit ...
  int saturation_alternations = 3;        ///< ... this many times within the window (3 Hz: 6 a second)
  int arming_ticks = 10;                  ///< Arming: consecutive good ticks before Armed
};

/// Sets the timing keys (deadline_*, watchdog_stale_s) of `t` to the profile's values.
void apply_timing_profile(SafetyThresholds& t, TimingProfile p);

/// Graded timing: what the loop's lateness cost without a fault (for GetInfo and the logs).
struct TimingCounters {
  std::uint64_t late_ticks = 0;               ///< ticks reported late (each held its outputs)
  std::uint64_t missed_periods = 0;           ///< loop periods those late ticks ran past, in all
  std::uint32_t longest_stall_periods = 0;    ///< the longest single stall, in loop periods
  std::uint64_t watchdog_trips_at_rest = 0;   ///< watchdog trips while Disarmed at 0 V: counted, not latched
};

struct SupervisorConfig {
  OutputConfig output;
  double discharge_rate_kV_per_s = 20.0;  ///< Stopping and ramped faults go to 0 at this rate
  SafetyThresholds thresholds;
};

/// What the loop saw this tick, for the checks and the black box. Plain data.
struct TickInputs {
  std::uint64_t tick = 0;
  double t_s = 0.0;             ///< rig time: the loop's tick x period since start (the DAQ's sample clock)
  double trajectory_t_s = 0.0;  ///< time into the trajectory being followed (0 at each run's start)
  double tick_s = 0.005;
  drivers::DaqStatus daq = drivers::DaqStatus::kOk;
  std::uint64_t first_sample = 0;
  std::size_t num_samples = 0, expected_samples = 0;
  PerChannel sensing_V{};
  std::array<bool, kNumChannels> sensing_stuck{};  ///< bit-identical to the previous block
  double excitation_rms_V = 7.0710678;
  bool estimator_in_use = false, estimate_in_range = true;
  double phi_est_rad = 0, theta_est_rad = 0;
  bool mocap_in_use = false, mocap_valid = false;
  double mocap_age_s = 0.0;
  double phi_mocap_rad = 0, theta_mocap_rad = 0;
  bool tracking_active = false;
  double tracking_error_mm = 0.0;
  std::array<bool, kNumChannels> amplifier_fault{};
  bool interlock_closed = true;
  /// Loop periods the previous tick's completion ran past (0: on time). A 400 ms whole-process
  /// stall (SIGSTOP, a swap storm) is 80 periods, not one late tick: the budget counts the stall's
  /// length, so such a stall with HV on faults at once.
  std::uint32_t missed_periods = 0;
};

/// A state change, a limit change, a reset or a refused command, for the safety log.
struct SafetyEvent {
  enum class Kind : std::uint8_t { kState, kLimits, kReset, kRefused } kind = Kind::kState;
  std::uint64_t tick = 0;
  SupervisorState from = SupervisorState::kDisarmed, to = SupervisorState::kDisarmed;
  int channel = -1;
  double old_value = 0, new_value = 0;
  std::array<char, 512> text{};  ///< reason, NUL-terminated, truncated (holds a refusal's whole text)
};

/// A command's answer. Fixed capacity: commands run on the loop thread, between ticks, and a
/// refusal must not allocate there.
struct CommandResult {
  bool ok = false;
  std::array<char, 512> text{};  ///< why not, naming what failed; NUL-terminated, truncated (holds a driver's
                                 ///< whole restart error: runtime.h's recovery_error_)
  std::string_view message() const { return text.data(); }
  static CommandResult accepted() noexcept { return {true, {}}; }
  [[gnu::format(printf, 1, 2)]] static CommandResult refused(const char* fmt, ...) noexcept;
};

class Supervisor {
 public:
  /// Starts Disarmed with 0 V written to every channel. The watchdog, if given, is started by the
  /// caller; the supervisor turns its trip into a latched fault and rearms it on reset.
  Supervisor(drivers::AmplifierOutputs& amps, const SupervisorConfig& cfg, Watchdog* watchdog = nullptr);

  CommandResult arm(bool needs_estimator, bool estimator_loaded);  ///< Disarmed -> Arming
  CommandResult start_running();                                   ///< Armed -> Running
  void finish_running();                                           ///< Running -> Armed (trajectory done)
  void stop();                                                     ///< Arming/Armed/Running -> Stopping
  void disarm();                                                   ///< to Disarmed, 0 V at once (not from a latch)
  /// Any state -> EStopped. Callable from any thread and never blocks: it drops the amplifiers'
  /// enable line at once (the driver's emergency path) and the next tick latches EStopped and
  /// commands 0 V. Never refused.
  void estop() noexcept;
  /// The operator dead-man (lease heartbeat) expired: a controlled ramp-down, latched at the next
  /// tick. Callable from any thread.
  void deadman_expired() noexcept;
  /// Fault/EStopped -> Disarmed, with a reason, only once the cause has cleared.
  /// Writes a refused command to the safety log ("arm: refused: a fault is latched (...)"), for
  /// refusals decided outside the supervisor too. Loop thread; never allocates.
  void log_refused(std::string_view command, const CommandResult& r) noexcept;
  CommandResult reset(const std::string& reason);
  /// Lowers (or restores up to the ceiling) a channel's limits. Only while Disarmed; logged.
  CommandResult set_limits(std::size_t channel, const ChannelLimits& limits);
  /// Loads the sensing-vs-model expectation used by the breakdown check.
  void set_sensing_expectation(const SensingExpectation* e) { expectation_ = e; }
  /// The HV-enable line (issue 12): the supervisor alone drives it, on only in Armed, Running and
  /// Stopping; estop() drops it from any thread. Null: the rig has none (tests, experiments).
  void set_hv_enable(drivers::HvEnableOutput* hv) {
    hv_enable_ = hv;
    hv_enable_on_ = false;
    hv_drop_unconfirmed_ = hv_enable_ != nullptr && !hv_enable_->set(false);
  }

  /// One tick: checks, state machine, the output pipeline. Allocation-free, never throws.
  OutputReport tick(const PerChannel& request_kV, const TickInputs& in);

  SupervisorState state() const { return state_; }
  bool hv_allowed() const { return state_ == SupervisorState::kArmed || state_ == SupervisorState::kRunning; }
  const PerChannel& commanded_kV() const { return out_.commanded_kV(); }
  const OutputStage& output() const { return out_; }
  /// The latched fault (code kNone when none).
  const FaultInfo& latched() const { return latched_; }
  /// Conditions true on the last tick.
  const std::bitset<kNumFaultCodes>& active_conditions() const { return active_; }
  const SupervisorConfig& config() const { return cfg_; }
  /// The limit-cycle checks' peaks since construction (how close a run came to their bounds).
  struct LimitCyclePeaks {
    double window_swing_mm = 0.0;  ///< highest full-window standard deviation of the tracking error
    int alternations = 0;        ///< most antagonist alternations at the limit within one window
  };
  const LimitCyclePeaks& limit_cycle_peaks() const { return peaks_; }
  /// Late ticks and at-rest watchdog trips so far. Loop thread; copy out through the tick record.
  const TimingCounters& timing_counters() const { return timing_; }

  /// Consumer side (a non-real-time thread): fault records and events, oldest first.
  bool pop_fault(FaultRecord& out);
  bool pop_event(SafetyEvent& out);

 private:
  void latch(FaultCode code, int channel, double value, double threshold, const TickInputs& in);
  void transition(SupervisorState to, std::uint64_t tick, const char* why);
  void emit(const SafetyEvent& e);
  void run_checks(const PerChannel& request_kV, const TickInputs& in);
  void record_black_box(const PerChannel& request_kV, const TickInputs& in);
  /// Sets the condition's active bit whenever it holds (a reset is refused while it does), and
  /// counts persistence only while the check is relevant (e.g. with HV on).
  bool persistent(std::size_t code, int channel, bool condition, int ticks_needed, bool relevant = true);

  std::atomic<bool> estop_requested_{false};
  std::atomic<bool> deadman_requested_{false};

  SupervisorConfig cfg_;
  OutputStage out_;
  Watchdog* watchdog_;
  const SensingExpectation* expectation_ = nullptr;
  SupervisorState state_ = SupervisorState::kDisarmed;
  FaultInfo latched_;
  std::bitset<kNumFaultCodes> active_;
  std::array<std::array<int, kNumChannels + 1>, kNumFaultCodes> counters_{};
  int arming_good_ticks_ = 0;
  bool have_last_sample_ = false;
  drivers::HvEnableOutput* hv_enable_ = nullptr;
  bool hv_enable_on_ = false;  // what the loop last drove the line to
  bool hv_drop_unconfirmed_ = false;  // the last drop failed: retried every tick until it takes
  std::uint64_t last_first_sample_ = 0;
  PerChannel lagged_cmd_kV_{};
  std::uint64_t tick_ = 0;
  // The oscillation check's window of tracking errors, preallocated (kMaxWindowTicks).
  static constexpr std::size_t kMaxWindowTicks = 2000;  ///< 10 s at 200 Hz
  std::unique_ptr<std::array<double, kMaxWindowTicks>> err_ring_;
  std::size_t err_head_ = 0, err_len_ = 0;
  double err_sum_ = 0.0, err2_sum_ = 0.0;
  // The saturation check: per antagonist pair, which side was last at the limit and the ticks of
  // its last side changes (a ring of kMaxAlternations).
  static constexpr int kMaxAlternations = 32;
  struct PairAtLimit {
    int side = 0;  ///< +1: the first of the pair at the limit, -1: the second, 0: neither yet
    std::array<std::uint64_t, kMaxAlternations> flips{};
    std::size_t head = 0, count = 0;
  };
  std::array<PairAtLimit, 2> pairs_{};
  LimitCyclePeaks peaks_;
  TimingCounters timing_;
  // The late-tick budget: the ticks of the last late ticks (a ring of kMaxLateInWindow).
  static constexpr int kMaxLateInWindow = 200;
  std::array<std::uint64_t, kMaxLateInWindow> late_ticks_{};
  std::size_t late_head_ = 0, late_count_ = 0;
  void reset_limit_cycle_checks();
  // Black box ring, preallocated.
  std::unique_ptr<std::array<BlackBoxEntry, kBlackBoxTicks>> ring_;
  std::size_t ring_head_ = 0, ring_len_ = 0;
  // Outbound queues and the fault-record pool they hand out.
  static constexpr std::size_t kPool = 8;
  std::unique_ptr<std::array<FaultRecord, kPool>> pool_;
  std::size_t pool_next_ = 0;
  boost::lockfree::spsc_queue<std::uint8_t, boost::lockfree::capacity<kPool>> faults_q_;
  boost::lockfree::spsc_queue<SafetyEvent, boost::lockfree::capacity<256>> events_q_;
};

}  // namespace hasel::safety
