#pragma once
// One control tick: sense -> estimate -> control -> supervisor -> amplifiers ([P] Fig. 6B). The same
// code runs on the experiment runner's virtual clock and in shoulderd's real-time thread. Nothing in
// tick() blocks, allocates, logs or throws.
#include <Eigen/Core>
#include <chrono>
#include <cstdint>

#include "hasel/control/controller.h"
#include "hasel/control/kinematics.h"
#include "hasel/control/reference_limiter.h"
#include "hasel/control/trajectory.h"
#include "hasel/drivers/digital_io.h"
#include "hasel/drivers/motion_capture.h"
#include "hasel/drivers/sensing_daq.h"
#include "hasel/estimation/estimator.h"
#include "hasel/estimation/front_end.h"
#include "hasel/safety/supervisor.h"
#include "hasel/safety/watchdog.h"

namespace hasel::rig {

enum class Feedback : std::uint8_t { kMocap, kSelfSensing };

/// Which front end's output the estimator reads: the main one (also the supervisor's sensing
/// checks and the recording) or the auxiliary one. shoulderd keeps the lock-in as the main front
/// end and runs the paper's as the auxiliary, which the paper's controller estimates from on
/// self-sensing ([P] Fig. 6B: its RMS chain and its own model).
enum class EstimatorInput : std::uint8_t { kFrontEnd, kAuxFrontEnd };

struct RigLoopConfig {
  double tick_s = 0.005;               ///< [P] 200 Hz
  double l_m_mm = 100.0;
  control::TendonMapParams tendon_map;
  double mocap_stale_s = 0.1;          ///< a frame older than this is not feedback
  /// The reference the controller gets never moves faster than these, whatever the trajectory
  /// asks (shoulderd sets them to its motion limits).
  control::ReferenceLimits reference_limits;
};

/// Everything one tick saw and did. Plain data, copied out of the loop.
struct TickRecord {
  std::uint64_t tick = 0;
  double t_s = 0.0;                    ///< time since the trajectory started
  Eigen::Vector3d p_ref_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d p_est_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d p_mocap_mm = Eigen::Vector3d::Zero();
  double phi_est_rad = 0, theta_est_rad = 0, phi_mocap_rad = 0, theta_mocap_rad = 0;
  PerChannel q_ref_mm{}, q_est_mm{}, q_mocap_mm{};
  PerChannel request_kV{}, commanded_kV{};
  PerChannel sensing_V{};              ///< the active front end's output
  PerChannel sensing_aux_V{};          ///< the auxiliary front end's output (calibration)
  bool estimate_valid = false, estimate_in_range = false, mocap_valid = false;
  bool reference_limited = false;      ///< the limiter changed the trajectory's reference this tick
  safety::SupervisorState state = safety::SupervisorState::kDisarmed;
  drivers::DaqStatus daq = drivers::DaqStatus::kOk;
};

class RigLoop {
 public:
  RigLoop(drivers::SensingDaq& daq, drivers::MotionCapture& mocap, drivers::AmplifierOutputs& amps,
          safety::Supervisor& supervisor, const RigLoopConfig& cfg);

  void set_front_end(estimation::SensingFrontEnd* fe) { front_end_ = fe; }
  void set_aux_front_end(estimation::SensingFrontEnd* fe) { aux_front_end_ = fe; }
  void set_estimator(const estimation::PolynomialModel* model) { model_ = model; }
  /// The front end the estimator reads (the main one unless told otherwise).
  void set_estimator_input(EstimatorInput i) { estimator_input_ = i; }
  EstimatorInput estimator_input() const { return estimator_input_; }
  void set_controller(control::Controller* c) { controller_ = c; }
  /// On its next control tick the controller takes over from what the amplifiers were last
  /// commanded (Controller::take_over): a run that starts from a held pose, a new controller
  /// while Armed. Arming from 0 V resets the controller instead.
  void take_over_on_next_tick() { take_over_ = true; }
  /// A start from 0 V after all (arming): the controller was reset, nothing to take over.
  void cancel_take_over() { take_over_ = false; }
  /// Restarts trajectory time at 0. The reference limiter carries on from where it was, so a
  /// trajectory that starts elsewhere is reached at the motion limits, never as a step.
  void set_trajectory(const control::Trajectory* t) { trajectory_ = t; traj_tick_ = 0; }
  /// The reference starts again at rest at p (where the arm is), e.g. on arming.
  void reset_reference(const Eigen::Vector3d& p_mm) { limiter_.reset(p_mm); }
  /// Where the reference is now (the limiter's output): a live run starts from here.
  const Eigen::Vector3d& reference_mm() const { return limiter_.position_mm(); }
  /// Ticks on which the limiter changed the trajectory's reference.
  std::uint64_t reference_limited_ticks() const { return limited_ticks_; }
  void set_feedback(Feedback f) { feedback_ = f; }
  Feedback feedback() const { return feedback_; }
  /// The independent watchdog gets a heartbeat at the start of every tick.
  void set_watchdog(safety::Watchdog* w) { watchdog_ = w; }
  /// The real-time runner reports, before the next tick, how many loop periods the previous tick
  /// ran past its deadline (a stall's length, not just that there was one).
  void note_missed_periods(std::uint32_t periods) { missed_periods_ = std::max(missed_periods_, periods); }
  /// The rig's interlock line, read every tick (set_interlock_closed() is for tests without one).
  void set_interlock(drivers::InterlockInput* i) { interlock_ = i; }
  void set_interlock_closed(bool closed) { interlock_closed_ = closed; }

  /// Runs one tick and fills `out`. Returns false when the DAQ failed (outputs then go through the
  /// supervisor with a zero request).
  bool tick(TickRecord& out);

  const RigLoopConfig& config() const { return cfg_; }
  /// The last tick's raw sensing block (the waveform stream copies it out).
  const drivers::SensingBlock& last_block() const { return block_; }

 private:
  drivers::SensingDaq& daq_;
  drivers::MotionCapture& mocap_;
  drivers::AmplifierOutputs& amps_;
  safety::Watchdog* watchdog_ = nullptr;
  std::uint32_t missed_periods_ = 0;
  drivers::InterlockInput* interlock_ = nullptr;
  bool interlock_closed_ = true;
  safety::TickInputs inputs_;
  std::vector<std::int16_t> previous_codes_;
  bool have_previous_ = false;
  PerChannel last_request_kV_{};
  std::chrono::nanoseconds last_valid_frame_{-1};
  safety::Supervisor& supervisor_;
  std::chrono::nanoseconds block_end_{0};  // the rig clock at the last tick (mocap age)
  RigLoopConfig cfg_;
  estimation::SensingFrontEnd* front_end_ = nullptr;
  estimation::SensingFrontEnd* aux_front_end_ = nullptr;
  const estimation::PolynomialModel* model_ = nullptr;
  EstimatorInput estimator_input_ = EstimatorInput::kFrontEnd;
  control::Controller* controller_ = nullptr;
  bool take_over_ = false;
  const control::Trajectory* trajectory_ = nullptr;
  control::ReferenceLimiter limiter_;
  std::uint64_t limited_ticks_ = 0;
  Feedback feedback_ = Feedback::kMocap;
  drivers::SensingBlock block_;
  drivers::MocapFrame frame_;
  std::uint64_t tick_ = 0, traj_tick_ = 0;
};

}  // namespace hasel::rig
