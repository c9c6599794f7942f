#pragma once
// Live setpoints (teleoperation, issue 14): a client streams where the arm should go, and the loop
// follows through a jerk-limited filter. A joystick jumps; the reference never does: its speed,
// acceleration and jerk stay within the limits whatever the setpoints do, it stops on a setpoint
// without overshoot, and it never leaves its cone. Allocation-free; runs in the tick.
//
//  - SetpointMailbox: the one place a gRPC thread and the loop share. The newest setpoint, packed
//    into one lock-free 64-bit word, so the loop never sees half of one.
//  - SetpointFilter: the jerk-limited follower, pure (tested alone).
//  - LiveTrajectory: the Trajectory the loop runs for a teleop session. advance() is called once
//    per tick: it reads the mailbox, holds the pose when the setpoints stall, and steps the filter.
#include <Eigen/Core>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>

#include "hasel/control/trajectory.h"

namespace hasel::control {

struct SetpointLimits {
  double max_speed_mm_per_s = 100.0;      ///< MotionLimits::max_speed_mm_per_s
  double max_accel_mm_per_s2 = 1000.0;    ///< MotionLimits::max_accel_mm_per_s2
  double max_jerk_mm_per_s3 = 50000.0;    ///< service.teleop.max_jerk_mm_per_s3
  double cone_half_angle_rad = kWorkspaceConeRad;  ///< never beyond (the estimator's region on self-sensing)
};

/// service.teleop in the rig config (docs/SERVICE.md, "Teleoperation").
struct TeleopConfig {
  double hold_after_s = 0.25;             ///< no setpoint for this long (rig time): stop and hold
  double max_jerk_mm_per_s3 = 50000.0;    ///< full acceleration (1000 mm/s^2) in 20 ms; HASELs lag ~10 ms
};

class SetpointFilter {
 public:
  /// Throws InvalidArgument naming the field for a non-positive limit, tick or radius.
  SetpointFilter(double l_m_mm, double tick_s, const SetpointLimits& limits);
  /// At rest at p (onto the sphere, into the cone).
  void reset(const Eigen::Vector3d& p_mm);
  /// One tick toward target (onto the sphere, into the cone; a non-finite target brakes to a stop).
  const Eigen::Vector3d& step(const Eigen::Vector3d& target_mm);
  /// Where the filter would come to rest if braked from now (the pose a stall holds).
  Eigen::Vector3d stopping_point() const;
  const Eigen::Vector3d& position_mm() const { return p_; }
  const Eigen::Vector3d& velocity_mm_per_s() const { return v_; }
  const SetpointLimits& limits() const { return lim_; }
  /// A point on the sphere, in the cone.
  Eigen::Vector3d admissible(const Eigen::Vector3d& p_mm) const;

 private:
  double braking_speed(double distance_mm) const;
  double l_m_, dt_, tau_v_s_, brake_, brake_k_;
  SetpointLimits lim_;
  Eigen::Vector3d p_{0.0, 0.0, -1.0}, v_ = Eigen::Vector3d::Zero(), a_ = Eigen::Vector3d::Zero();
  bool braking_ = false;
  Eigen::Vector3d brake_target_ = Eigen::Vector3d::Zero();
};

/// The newest setpoint from the client, for the loop. One writer (the session's stream), one
/// reader (the loop).
class SetpointMailbox {
 public:
  /// Stores a setpoint (joint angles) received at `received` (steady clock).
  void put(double phi_rad, double theta_rad, std::chrono::steady_clock::time_point received);
  /// The newest one; false if none yet. count: how many were put so far.
  bool get(double& phi_rad, double& theta_rad, std::uint64_t& count, std::int64_t& received_ns) const;

  // What the loop reports back (written by the loop, read by the stream).
  std::atomic<bool> holding{false};                 ///< the setpoints stalled: the arm holds its pose
  std::atomic<bool> stopping{false};                ///< Cancel: the session brakes to rest and ends
  std::atomic<std::uint64_t> used{0};               ///< the newest count the loop has acted on
  std::atomic<std::int64_t> last_latency_ns{-1};    ///< received -> the tick that first used it

 private:
  std::atomic<std::uint64_t> packed_{0};  // phi and theta as two floats (~5e-8 rad: 5 nm at l_m)
  std::atomic<std::uint64_t> count_{0};
  std::atomic<std::int64_t> received_ns_{0};
};

/// A teleop session as a trajectory: it starts at rest where the arm is and follows the mailbox.
class LiveTrajectory final : public Trajectory {
 public:
  /// hold_after_s: with no new setpoint for this long (rig time), the arm stops and holds.
  LiveTrajectory(double l_m_mm, double tick_s, const SetpointLimits& limits, EulerAngles from, double duration_s,
                 double hold_after_s, std::shared_ptr<SetpointMailbox> mailbox);
  double duration_s() const override { return duration_s_; }
  /// The filter's pose; a later t (the controller's look-ahead) extrapolates along its velocity.
  TrajectoryPoint sample(double t_s) const override;
  std::string name() const override { return "teleop"; }
  bool live() const override { return true; }
  std::optional<double> speed_bound_mm_per_s() const override { return filter_.limits().max_speed_mm_per_s; }
  /// Once per tick, before sample(t_s) (RigLoop). const because the loop holds trajectories as
  /// const: the state it steps is the filter's, which only the loop touches.
  void advance(double t_s) const override;
  /// Starts the filter at rest at p (the loop's reference when the session begins).
  void begin_at(const Eigen::Vector3d& p_mm) const override;
  /// From the next tick: no more setpoints; it brakes to its stopping point and holds there.
  void stop_following() const override {
    stopped_ = true;
    mailbox_->stopping.store(true, std::memory_order_release);
  }
  bool stopped() const override;

 private:
  mutable SetpointFilter filter_;
  double l_m_, tick_s_, duration_s_, hold_after_s_;
  std::shared_ptr<SetpointMailbox> mailbox_;
  mutable Eigen::Vector3d target_;
  mutable std::uint64_t seen_ = 0;
  mutable double last_new_s_ = 0.0, t_s_ = 0.0;
  mutable bool holding_ = false, stopped_ = false, stop_placed_ = false;
};

}  // namespace hasel::control
