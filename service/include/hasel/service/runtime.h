#pragma once
// The rig runtime behind shoulderd: the simulated rig (or real drivers), the supervisor, the
// watchdog, the rig loop on its real-time thread, the slots the loop publishes into, the command
// queue into the loop, the event history and the live calibration. It knows nothing of gRPC:
// service/src/grpc_service translates between the two.
//
// Threads: the loop thread (RealtimeRunner) ticks, and between ticks executes queued commands;
// the service's fan-out thread reads the slots and completes commands; the log thread drains the
// supervisor's queues into the safety log and the event history; a calibration thread collects
// and fits; gRPC threads only enqueue. The loop thread never takes a lock and never frees:
// whatever a command replaces (trajectory, controller, estimator) goes back inside the command and
// is destroyed by whoever completes it.
#include <array>
#include <atomic>
#include <boost/lockfree/queue.hpp>
#include <boost/lockfree/spsc_queue.hpp>
#include <chrono>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <semaphore>
#include <string>
#include <thread>

#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/rig_backend.h"
#include "hasel/drivers/sim/fault_script.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/realtime_runner.h"
#include "hasel/rig/rig_assembly.h"
#include "hasel/rig/rest_monitor.h"
#include "hasel/common/seqlock.h"
#include "hasel/common/wake_signal.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/backend_extras.h"
#include "hasel/service/recorder.h"

namespace hasel::service {

/// One tick as published to clients. Plain data for the seqlock.
struct StateSample {
  std::uint64_t sequence = 0;
  double t_s = 0.0;
  safety::SupervisorState state = safety::SupervisorState::kDisarmed;
  double ref_mm[3]{}, est_mm[3]{}, mocap_mm[3]{};
  bool estimate_valid = false, estimate_in_range = false, mocap_valid = false;
  /// The true tip, where the rig is simulated (the tracking metrics against it; not recorded).
  double truth_mm[3]{};
  bool truth_valid = false;
  PerChannel q_ref_mm{}, q_est_mm{}, commanded_kV{}, sensing_V{};
  safety::FaultCode latched = safety::FaultCode::kNone;
  int latched_channel = -1;
  double compute_s = 0.0;
  std::uint64_t overruns = 0;
  /// steady_clock time the loop published this sample (tick-to-client latency), ns since epoch.
  std::int64_t published_ns = 0;
  /// The loop's number of the run this tick belongs to (0: none), and on the tick the run ends,
  /// how it ended (a RunEnd; the recorder's end marker).
  std::uint32_t run = 0;
  std::uint8_t run_end = 0;
};

/// One tick's raw sensing block, for the waveform stream. Plain data for the seqlock; copied only
/// while someone subscribes.
struct WaveformSample {
  static constexpr std::size_t kMaxCodes = 4 * 1000;  // 4 channels x one 200 Hz block
  std::uint64_t sequence = 0;
  double t_s = 0.0;
  double sample_rate_Hz = 0.0, volts_per_code = 0.0;
  std::uint32_t num_samples = 0;  // per channel
  std::array<std::int16_t, kMaxCodes> codes{};
};

/// The shape a Table II gain set was tuned on ([P] Table II: the lemniscate and the star).
enum class PaperShape : std::uint8_t { kLemniscate, kStar };

/// Feedback, controller and gains: what Configure changes.
struct ControllerSettings {
  rig::Feedback feedback = rig::Feedback::kSelfSensing;
  experiments::ControllerKind controller = experiments::ControllerKind::kFfPi;
  control::FfPiGains ff_pi;
  control::PaperGainSet paper;
  /// The paper controller's gains follow Table II: the set for `paper_shape` (the shape of the
  /// last run; other trajectories take the lemniscate's) and the feedback. Off once Configure sets
  /// paper gains of its own. Regression (issue 13): the set was fixed at start-up from --feedback,
  /// so a mocap run used the self-sensing lemniscate gains.
  bool paper_table_ii = true;
  PaperShape paper_shape = PaperShape::kLemniscate;
};

/// The Table II run for a shape and a feedback.
control::PaperRun table_ii_run(PaperShape shape, rig::Feedback f);
/// With paper_table_ii, sets s.paper to Table II's set for s's shape and feedback.
void follow_table_ii(ControllerSettings& s);
/// Which gains the paper controller has: "table II: star, mocap", or "configured".
std::string paper_gain_set(const ControllerSettings& s);


enum class CommandKind : std::uint8_t {
  kArm, kDisarm, kRun, kCancel, kReset, kConfigure, kCalibrate, kLoadModel, kLimits, kInjectFault
};

/// A command travelling into the loop and back. Created by a gRPC thread, executed by the loop
/// thread, completed by the fan-out thread once `done` is set.
/// Who frees a command once the loop has run it: the fan-out thread (which then completes it
/// through its completion), or the submitter that waits for `done` itself.
enum class CommandOwner : std::uint8_t { kFanout, kSubmitter };

/// What the transport needs to answer a command once the loop has run it (service/'s gRPC
/// completion derives from it). Owned by the command, freed with it.
struct CommandCompletion {
  virtual ~CommandCompletion() = default;
};

struct Command {
  CommandKind kind = CommandKind::kArm;
  /// kRun/kCancel/kCalibrate: the new trajectory, built and validated by the caller; afterwards the
  /// one it replaced.
  std::unique_ptr<control::Trajectory> trajectory;
  /// kConfigure/kLoadModel: the new controller (or none to keep it); afterwards the replaced one.
  std::unique_ptr<control::Controller> controller;
  /// kLoadModel: the new estimator etc.; afterwards the replaced one.
  std::unique_ptr<experiments::LiveCalibrationFit> fit;
  ControllerSettings settings;                       // kConfigure, and kRun with a controller: in effect after it
  std::uint64_t settings_version = 0;                // kRun with a controller: the Configure it was built after
  // kConfigure: the paper's model (Runtime::startup_paper_model), for a loaded fit without one.
  std::optional<estimation::PolynomialModel> paper_model;
  bool paper_model_installed = false;                // kConfigure: the loop took c.paper_model
  std::string reason;                                // kReset
  std::string description;                           // kRun/kCalibrate: the request, for meta.json
  std::size_t channel = 0;                           // kLimits
  safety::ChannelLimits limits;                      // kLimits
  double lead_in_s = 0.0, duration_s = 0.0;          // kRun: for the recording and the answer
  double last_period_from_s = 0.0;                   // kRun: the last period's start (the metrics)
  // kRun: the reference's largest angle from rest and when (validated). The loop refuses a
  // self-sensing run that leaves the estimator's calibrated region (issue 13).
  double max_angle_deg = 0.0, max_angle_at_s = 0.0;
  double rest_from_s = 0.0;                          // kCalibrate: trajectory time the rest phase starts
  std::uint32_t run_number = 0;                      // kRun/kCalibrate: the loop's number for the run it started
  drivers::sim::FaultScript script;                  // kInjectFault: swapped in; the old one comes back
  std::vector<bool> fired;                           // kInjectFault: one per event
  bool clear_faults = false;                         // kInjectFault
  std::atomic<bool> done{false};
  safety::CommandResult result;     // fixed capacity: written on the loop thread
  safety::SupervisorState state_after = safety::SupervisorState::kDisarmed;
  std::unique_ptr<CommandCompletion> completion;  // the transport's, if it answers someone
  CommandOwner owner = CommandOwner::kFanout;     // kSubmitter: whoever pops it from done must not delete it
  bool shutdown = false;            // kDisarm: shoulderd is shutting down (a run then ends "interrupted")
  bool ok() const { return result.ok; }
  std::string_view message_view() const { return result.message(); }
};

/// What an event is about. The first five come from the safety log (safety::LoggedEntry::Kind);
/// the rest from the service. The API names them (to_string); nothing parses them back.
enum class EventKind : std::uint8_t {
  kState, kFault, kReset, kLimits, kRefused,  // the supervisor's, through the safety log
  kLease, kCalibration, kEStop, kInject, kMocap, kRecording, kRecovery, kTeleop,
};
std::string_view to_string(EventKind k);
EventKind event_kind(safety::LoggedEntry::Kind k);

/// One entry of the event history, typed: the edge converts it (StreamEvents).
struct EventRecord {
  std::uint64_t sequence = 0;
  double wall_time_s = 0.0;
  EventKind kind = EventKind::kState;
  std::optional<safety::SupervisorState> from, to;  ///< kState and kReset
  std::optional<safety::FaultCode> fault;           ///< kFault
  int channel = -1;                                 ///< an index into kChannelNames, or -1
  std::string text, json;
  std::size_t bytes() const;  ///< what it holds in memory, for the history's byte budget
};

/// An event's text is cut to this (sanitize()): the history's byte budget counts whole events.
inline constexpr std::size_t kMaxEventTextBytes = 4096;

/// The live calibration's progress, for the Calibrate stream.
/// The live calibration's phases. The API names them (to_string) but nothing parses them back.
enum class CalibrationPhase : std::uint8_t { kIdle, kMoving, kFitting, kLoaded, kCancelled, kFailed };
std::string_view to_string(CalibrationPhase p);

struct CalibrationProgress {
  std::uint64_t version = 0;  // bumps on every change
  CalibrationPhase phase = CalibrationPhase::kIdle;
  double fraction = 0.0;
  std::uint64_t samples = 0;
  double test_rmse_phi_deg = 0.0, test_rmse_theta_deg = 0.0;
  std::string message;
  bool terminal() const {
    return phase == CalibrationPhase::kLoaded || phase == CalibrationPhase::kCancelled || phase == CalibrationPhase::kFailed;
  }
};

struct RuntimeConfig {
  experiments::ProtocolConfig protocol;   // rig, supervisor, loop, gains
  double time_scale = 1.0;
  int loop_cpu = -1;       ///< --loop-cpu: pin the loop thread to this core (-1: leave it)
  /// The profile the supervisor's timing thresholds (in protocol) came from, for GetInfo.
  safety::TimingProfile timing_profile = safety::TimingProfile::kStandard;
  double deadman_s = 0.5;
  double recording_flush_s = 0.05;  ///< the recorder's cadence (service.recording_flush_s)
  rig::Feedback feedback = rig::Feedback::kSelfSensing;
  control::MotionLimits motion_limits;
  control::TeleopConfig teleop;
  rig::MocapConfig mocap;  ///< the simulated rig's cameras in process, or a QTM (docs/MOCAP.md)
  rig::SimPlantOverrides sim_plant;  ///< sim.plant as the config gave it (in the protocol's rig already): for meta.json
  std::string runs_dir = "runs";
  /// The event history (StreamEvents replay): at most this many events and this many bytes,
  /// the oldest dropped first (service.event_history in the rig config).
  std::size_t event_history_max_events = 1000;
  std::size_t event_history_max_bytes = 4 * 1024 * 1024;
};

/// The motion-capture source and, for a QTM, what its client has seen (GetInfo).
struct MocapStatus {
  rig::MocapSource source = rig::MocapSource::kSim;
  bool simulated_qtm = false;
  std::string host, body, transport;
  int port = 0;  ///< the port the client talks to (base+1, or base+2 big-endian)
  bool connected = false;
  double rate_Hz = 0.0;
  std::uint64_t lockstep_waits = 0;  ///< simulated QTM under --time-scale: slots waited for frames
  drivers::qtm::QtmClientStats stats;
};

/// Whether a live calibration started, and if not why: a typed refusal the service maps to a
/// status, never by reading the message.
struct CalibrationStart {
  enum class Refusal : std::uint8_t { kNone, kBusy, kQueueFull, kInvalid };
  Refusal refusal = Refusal::kNone;
  std::string message;
  bool started() const { return refusal == Refusal::kNone; }
};

class Runtime {
 public:
  /// Runs `backend` (null: the simulated rig built from cfg.protocol.rig), Disarmed at 0 V with HV
  /// enable off. On the simulated rig the estimator, the inverse model and the sensing expectation
  /// come from a calibration in virtual time; on any other backend the same calibration of the
  /// configured model is only a placeholder: self-sensing is refused and the sensing-model check
  /// is off until a live calibration (Calibrate) has fitted this rig. Throws on bad config.
  explicit Runtime(const RuntimeConfig& cfg, std::unique_ptr<drivers::RigBackend> backend = nullptr);
  ~Runtime();

  std::vector<std::string> start();  ///< starts the loop thread; returns privilege warnings
  void stop();                       ///< ramps down (Stopping), then stops the loop thread

  /// Any thread. False when the queue is full (the caller answers RESOURCE_EXHAUSTED).
  bool submit(Command* c) { return commands_.push(c); }
  /// Any thread, never blocks.
  void estop() noexcept { supervisor_->estop(); }
  void deadman_expired() noexcept { supervisor_->deadman_expired(); }
  /// Any thread: a controlled ramp-down through the loop (a Disarm nobody waits for), or the
  /// dead-man's ramp when the queue is full. Posts `why` as an event. Used when a run cannot go
  /// on, e.g. its recording failed.
  void ramp_down(const std::string& why);

  bool latest(StateSample& out, std::uint64_t* version = nullptr) const { return slot_.read(out, version); }
  /// Every tick's sample in order, for the fan-out thread (the one consumer). The loop pushes
  /// wait-free; when the consumer falls 4096 ticks behind, the loop drops (subscribers see a gap).
  bool pop_state(StateSample& out) { return state_q_->pop(out); }
  /// The fan-out thread's wake-up: returns once the loop has published since the last call, or
  /// after `timeout`. The loop's side never blocks (it signals only when the last signal was taken).
  bool wait_published(std::chrono::microseconds timeout) { return published_.wait_for(timeout); }
  bool latest_waveform(WaveformSample& out, std::uint64_t* version = nullptr) const {
    return wave_slot_.read(out, version);
  }
  /// The loop copies the raw block only while this is non-zero.
  void add_waveform_subscriber(int delta) { wave_subs_.fetch_add(delta, std::memory_order_relaxed); }
  /// Completed commands come back through here (fan-out thread). Call completed() on each.
  bool pop_done(Command*& c) { return done_.pop(c); }
  /// Fan-out thread: the side effects of a completed command (settings now in effect).
  void completed(const Command& c);

  const RuntimeConfig& config() const { return cfg_; }
  const rig::RealtimeRunner& runner() const { return *runner_; }
  /// The backend's name, devices and amplifiers (GetInfo).
  drivers::BackendInfo backend_info() const { return backend_->info(); }
  /// The backend's DAQ sample rate (GetInfo: the sensing and waveform rates).
  double sensing_rate_Hz() const { return backend_->daq().sample_rate_Hz(); }
  /// Device restarts that resets performed (a hardware backend after a driver error).
  std::uint64_t device_recoveries() const { return recoveries_.load(std::memory_order_relaxed); }
  /// A reset is restarting the backend's devices (the worker owns them; no state is published).
  bool devices_restarting() const { return recovery_.load(std::memory_order_acquire) == kRecoveryRequested; }
  /// Fault scripts (InjectFault) reach the rig: the simulated backend only.
  bool fault_injection() const { return extras_->fault_injection(); }
  /// False until the loaded estimator was fitted on this rig (always true on the simulated rig).
  bool estimator_fitted_on_this_rig() const { return estimator_fitted_.load(std::memory_order_acquire); }
  /// The supervisor's graded-timing counters, as of the last tick (any thread).
  struct TimingTally {
    std::uint64_t late_ticks_held = 0;          ///< late ticks reported to the supervisor (each held its outputs)
    std::uint64_t watchdog_trips_at_rest = 0;   ///< counted, not latched (Disarmed at 0 V)
  };
  TimingTally timing_tally() const {
    return {late_held_.load(std::memory_order_relaxed), wd_trips_at_rest_.load(std::memory_order_relaxed)};
  }
  /// Any thread: as of the last tick, the arm hangs still and an Arm would not be refused for
  /// moving (rig/rest_monitor.h). The Arm handler waits on it, bounded.
  bool arm_at_rest() const { return arm_at_rest_.load(std::memory_order_acquire); }
  void reset_loop_statistics() { runner_->reset_statistics(); }
  Recorder& recorder() { return *recorder_; }
  const std::string& fault_log_path() const { return log_->path(); }
  /// meta.json for a run, without its status (the recorder adds it). A calibration closes the loop
  /// on mocap whatever feedback is selected, and its meta.json says so.
  std::string run_meta(const std::string& trajectory, bool calibration = false) const;
  double l_m_mm() const { return cfg_.protocol.loop.l_m_mm; }
  /// The loop's current pose estimate for a lead-in (any thread; from the slot).
  EulerAngles current_pose() const;

  /// Settings in effect, and a copy of the loaded estimator's metrics and provenance.
  ControllerSettings settings() const;
  /// The same, with the version of the Configure it reflects (a run that brings a controller
  /// built from them carries it: the loop refuses it if a Configure came in between).
  ControllerSettings settings(std::uint64_t& version) const;
  estimation::FitMetrics estimator_metrics() const;
  /// The channel limits in effect (SetLimits changes them).
  std::array<safety::ChannelLimits, kNumChannels> channel_limits() const;
  std::string estimator_json() const;
  MocapStatus mocap_status() const;
  /// Builds the controller `s` asks for, with the loaded inverse model (any non-loop thread).
  std::unique_ptr<control::Controller> build_controller(const ControllerSettings& s) const;
  /// True when `s` runs the paper's controller on self-sensing and the loaded fit lacks the paper's
  /// model but the start-up can fit it (the simulated rig): Configure then brings
  /// startup_paper_model() along (any thread).
  bool needs_paper_model(const ControllerSettings& s) const;
  /// The paper's model by the paper's recipe, fitted on the first call (0.6 s; not on the loop,
  /// nor on a gRPC thread) and kept. Throws Error when it cannot be fitted.
  estimation::PolynomialModel startup_paper_model();

  /// Event history: appends (any thread) and reads the events after `after_sequence`.
  void post_event(EventKind kind, const std::string& text);
  std::vector<EventRecord> events_after(std::uint64_t after_sequence, std::size_t max) const;
  std::uint64_t last_event_sequence() const;

  /// Starts a live calibration: the caller has checked the lease. Progress through
  /// calibration_progress().
  CalibrationStart start_calibration(double duration_s, std::uint64_t seed);
  CalibrationProgress calibration_progress() const;

 private:
  void tick(std::uint32_t missed_periods);
  void execute(Command& c);
  /// The end of a command on the loop thread: its result, the safety log's refusal line, and the
  /// hand-back to its owner.
  void finish(Command& c, const safety::CommandResult& r);
  /// The hand-back alone: the result, the state after, done, and the fan-out's queue when it owns
  /// `c` (also after the loop has stopped, from stop()).
  void hand_back(Command& c, const safety::CommandResult& r);
  /// A reset on a backend whose devices need restarting (a DAQmx error): true while the recovery
  /// worker owns the devices, and the tick must not touch them (the loop's, each tick).
  bool reset_recovering();
  void recovery_worker();
  void calibration_worker(double duration_s, std::uint64_t seed);
  void set_progress(const std::function<void(CalibrationProgress&)>& f);
  void append_event(EventRecord e);
  void on_logged(const safety::LoggedEntry& le);  // the log thread's: a safety-log entry as an event

  RuntimeConfig cfg_;
  std::unique_ptr<drivers::RigBackend> backend_;
  std::unique_ptr<BackendExtras> extras_;  // after backend_: it refers to the backend
  std::atomic<bool> estimator_fitted_{true};
  std::chrono::nanoseconds rig_time() const;  // the loop's: the plant's clock, or ticks x period
  // mocap.source qtm: the loop reads qtm_ (with simulated_qtm, from the simulated rig's cameras,
  // which extras_ serves). qtm_ stamps frames in the rig's clock (the DAQ's), which the loop
  // publishes here.
  std::atomic<std::int64_t> rig_now_ns_{0};
  std::unique_ptr<drivers::qtm::QtmClient> qtm_;
  bool qtm_was_connected_ = false;  // the log thread's, for the connect/lost events
  std::atomic<std::uint64_t> late_held_{0}, wd_trips_at_rest_{0};  // the supervisor's, published per tick
  rig::RestMonitor rest_;                     // the loop's: is the arm still (Arm)?
  std::atomic<bool> arm_at_rest_{false};      // rest_, published per tick
  std::unique_ptr<rig::RigAssembly> assembly_;  // the watchdog, the supervisor and the loop, wired
  safety::Watchdog* watchdog_ = nullptr;
  safety::Supervisor* supervisor_ = nullptr;
  rig::RigLoop* loop_ = nullptr;
  std::unique_ptr<estimation::LockInFrontEnd> fe_;
  /// The paper's front end, the loop's auxiliary one: the paper controller estimates from it on
  /// self-sensing, with the fit's paper model ([P]); everything else reads the lock-in.
  std::unique_ptr<estimation::PaperFrontEnd> paper_fe_;
  std::unique_ptr<experiments::LiveCalibrationFit> model_;  // loop-owned after start()
  /// The loop's: the estimator a controller and feedback close the loop on. The paper's controller
  /// on self-sensing uses the paper's model on the paper front end, as shoulder-sim runs it.
  const estimation::PolynomialModel& estimator_for(experiments::ControllerKind k, rig::Feedback f) const noexcept {
    return k == experiments::ControllerKind::kPaper && f == rig::Feedback::kSelfSensing && model_->paper_model
               ? *model_->paper_model
               : model_->model;
  }
  /// The loop's: points the loop at the estimator and front end the settings in effect use.
  void select_estimator() noexcept;
  /// Loop thread: the held voltages pass to the controller in charge (runtime_loop.cpp): taken
  /// over when `carry`, else it engages from its reset.
  void hand_over(bool carry) noexcept;
  /// Whether `to` can take over what `from` holds, bumpless (runtime_loop.cpp).
  static bool carries_over(const control::Controller& from, const control::Controller& to) noexcept;
  /// An estimator's covered cone plus kCalibratedRegionMargin_deg: where it may close the loop.
  static double calibrated_region_deg(const estimation::PolynomialModel& m) noexcept {
    return m.metrics().covered_cone_deg + estimation::kCalibratedRegionMargin_deg;
  }
  experiments::ControllerKind loop_controller_ = experiments::ControllerKind::kFfPi;  // the loop's: in effect
  // The paper's model by the paper's recipe, fitted on first use (the simulated rig only).
  std::function<estimation::PolynomialModel()> startup_paper_fn_;
  std::mutex paper_fit_mu_;  // held while the paper's model is fitted
  std::optional<estimation::PolynomialModel> startup_paper_;
  std::unique_ptr<control::Controller> controller_;        // loop-owned after start()
  std::unique_ptr<control::Trajectory> trajectory_;        // loop-owned after start()
  std::unique_ptr<rig::RealtimeRunner> runner_;
  std::unique_ptr<safety::FaultLog> log_;
  std::unique_ptr<Recorder> recorder_;
  SeqlockSlot<StateSample> slot_;
  WakeSignal published_;
  std::unique_ptr<boost::lockfree::spsc_queue<StateSample, boost::lockfree::capacity<4096>>> state_q_;
  SeqlockSlot<WaveformSample> wave_slot_;
  std::unique_ptr<WaveformSample> wave_scratch_;
  std::atomic<int> wave_subs_{0};
  boost::lockfree::queue<Command*, boost::lockfree::capacity<64>> commands_;
  boost::lockfree::queue<Command*, boost::lockfree::capacity<64>> done_;
  rig::TickRecord rec_;
  // The loop's runs: numbered as they start; the one in progress, and whether it was cancelled.
  std::uint32_t run_seq_ = 0, active_run_ = 0;
  bool run_cancelled_ = false;
  bool live_stopping_ = false;           // a cancelled teleop session braking to rest (loop thread)
  double live_stop_from_s_ = 0.0;
  static constexpr double kLiveStopLimit_s = 3.0;  // from full speed it takes ~0.6 s
  bool run_interrupted_ = false;  // the shutdown's Disarm came mid-run
  std::atomic<bool> log_thread_running_{false};
  std::thread log_thread_;

  // Settings and the loaded model's description, for readers off the loop (guarded).
  mutable std::mutex settings_mu_;
  ControllerSettings settings_;
  std::uint64_t settings_version_ = 1;  // the loop's configures_ as of settings_ (guarded)
  std::uint64_t configures_ = 1;        // the loop's: Configures executed, + 1
  estimation::FitMetrics metrics_;
  std::string estimator_json_;
  bool paper_model_loaded_ = false;     // the loaded fit has the paper's model (guarded)
  std::string paper_estimator_json_;    // and its description, for meta.json (guarded)
  control::ActuatorInverseModel inverse_;  // a copy of the loaded one, to build controllers
  std::array<safety::ChannelLimits, kNumChannels> limits_{};

  // Events.
  mutable std::mutex ev_mu_;
  std::deque<EventRecord> events_;
  std::size_t ev_bytes_ = 0;
  std::uint64_t ev_seq_ = 0;

  // Live calibration. The loop pushes a sample per Running tick while calibrating_ (loop thread
  // only) and reports the end in cal_end_: 1 completed, 2 stopped early.
  bool calibrating_ = false;
  rig::Feedback feedback_before_cal_ = rig::Feedback::kSelfSensing;
  double cal_rest_from_s_ = 0.0;       // trajectory time the rest phase (0 V) starts
  bool cal_resting_ = false;           // the loop runs rest_controller_ now
  control::ZeroController rest_controller_;
  std::unique_ptr<boost::lockfree::spsc_queue<experiments::LiveCalibrationSample, boost::lockfree::capacity<16384>>> cal_q_;
  std::atomic<int> cal_end_{0};
  std::atomic<bool> cal_busy_{false};
  std::thread cal_thread_;

  // A reset that must restart the backend's devices first (issue 12: "recovery restarts the tasks
  // with the outputs at 0 V, and only on an explicit reset"). The restart blocks in the driver,
  // so it runs on recovery_thread_, never in a tick: the loop hands it over (recovery_ = kRequested,
  // a futex wake), skips the devices until the worker answers, then lets the loop read a few fresh
  // blocks (kResetSettleTicks) before the supervisor judges the reset, so "cause still present"
  // is decided on the restarted devices.
  enum RecoveryState : int { kRecoveryIdle, kRecoveryRequested, kRecovered, kRecoveryFailed, kRecoveryStop };
  std::atomic<int> recovery_{kRecoveryIdle};
  std::string recovery_cause_;              // the worker's: the driver error that first needed a restart
  std::array<char, 480> recovery_error_{};  // the worker's, published by the release store of recovery_
  Command* pending_reset_ = nullptr;        // the loop's
  int reset_settle_ticks_ = 0;              // the loop's
  // The loop's: what the pending reset was asked to clear. An e-stop or a new fault during the
  // restart is not what the operator reset, and must stay latched.
  safety::SupervisorState reset_from_state_ = safety::SupervisorState::kFault;
  safety::FaultCode reset_from_code_ = safety::FaultCode::kNone;
  static constexpr int kResetSettleTicks = 5;  // counted before each tick: 4 blocks judged
  std::string backend_name_;  // backend_->info().name, kept: info() allocates
  bool daq_paced_ = false;
  std::atomic<std::uint64_t> recoveries_{0};
  std::thread recovery_thread_;
  mutable std::mutex cal_mu_;
  CalibrationProgress progress_;
};

}  // namespace hasel::service
