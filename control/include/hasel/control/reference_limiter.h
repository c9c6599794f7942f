#pragma once
// The last line behind trajectory validation: whatever reference a trajectory produces, the
// controller gets one whose speed and acceleration stay within the motion limits. A validated
// trajectory passes through unchanged (up to a few ticks at a velocity step, such as a star's
// corner); a reference that jumps (a trajectory swapped in elsewhere than the arm is, a shape that
// slipped past validation) is followed at no more than max speed and max acceleration, and
// stopped on it without overshoot. A target outside the workspace cone is replaced by the cone's
// edge on the same side. Allocation-free; runs in the tick.
#include <Eigen/Core>

#include "hasel/control/trajectory.h"

namespace hasel::control {

/// p if it lies within `cone_half_angle_rad` of the rest direction (-z), else the cone's edge on
/// the same side, at the same distance from the centre. Allocation-free.
Eigen::Vector3d into_cone(const Eigen::Vector3d& p, double cone_half_angle_rad);

struct ReferenceLimits {
  double max_speed_mm_per_s = 100.0;     ///< MotionLimits::max_speed_mm_per_s
  double max_accel_mm_per_s2 = 1000.0;   ///< MotionLimits::max_accel_mm_per_s2
  double cone_half_angle_rad = kWorkspaceConeRad;  ///< a target outside is taken to its edge
};

class ReferenceLimiter {
 public:
  /// Throws InvalidArgument naming the field for a non-positive limit, tick or radius.
  ReferenceLimiter(double l_m_mm, double tick_s, const ReferenceLimits& limits);

  /// Starts at rest at p (projected onto the sphere): the next step() moves from here.
  void reset(const Eigen::Vector3d& p_mm);
  bool started() const { return started_; }

  /// One tick: the limited reference toward `target_mm`, on the sphere. The first call after
  /// construction starts at the target.
  const Eigen::Vector3d& step(const Eigen::Vector3d& target_mm);
  /// True when the last step's output differs from its target (the limits acted).
  bool limiting() const { return limiting_; }
  const Eigen::Vector3d& velocity_mm_per_s() const { return v_; }
  const Eigen::Vector3d& position_mm() const { return p_; }
  const ReferenceLimits& limits() const { return lim_; }

 private:
  double l_m_, dt_;
  ReferenceLimits lim_;
  bool started_ = false, limiting_ = false;
  Eigen::Vector3d p_ = Eigen::Vector3d::Zero(), v_ = Eigen::Vector3d::Zero(), prev_target_ = Eigen::Vector3d::Zero();
};

}  // namespace hasel::control
