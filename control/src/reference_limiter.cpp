#include "hasel/control/reference_limiter.h"

#include <algorithm>
#include <cmath>

#include "hasel/common/error.h"

namespace hasel::control {

ReferenceLimiter::ReferenceLimiter(double l_m_mm, double tick_s, const ReferenceLimits& limits)
    : l_m_(l_m_mm), dt_(tick_s), lim_(limits) {
  require(std::isfinite(l_m_mm) && l_m_mm > 0.0, "l_m_mm", l_m_mm, "must be positive");
  require(std::isfinite(tick_s) && tick_s > 0.0, "tick_s", tick_s, "must be positive");
  require(std::isfinite(limits.max_speed_mm_per_s) && limits.max_speed_mm_per_s > 0.0, "max_speed_mm_per_s",
          limits.max_speed_mm_per_s, "must be positive");
  require(std::isfinite(limits.max_accel_mm_per_s2) && limits.max_accel_mm_per_s2 > 0.0, "max_accel_mm_per_s2",
          limits.max_accel_mm_per_s2, "must be positive");
  require(std::isfinite(limits.cone_half_angle_rad) && limits.cone_half_angle_rad > 0.0 && limits.cone_half_angle_rad < 1.5,
          "cone_half_angle_rad", limits.cone_half_angle_rad, "must be in (0, 1.5) rad");
}

Eigen::Vector3d into_cone(const Eigen::Vector3d& p, double cone_half_angle_rad) {
  // The rest direction is -z; the tip's angle from it is acos(-z / |p|).
  const double n = p.norm();
  const Eigen::Vector3d d = p / n;
  const double c = cone_half_angle_rad;
  if (-d.z() >= std::cos(c)) return p;
  Eigen::Vector3d side(d.x(), d.y(), 0.0);
  const double s = side.norm();
  if (s < 1e-12) side = Eigen::Vector3d::UnitX();  // straight up: any side will do
  else side /= s;
  return n * (std::sin(c) * side - std::cos(c) * Eigen::Vector3d::UnitZ());
}

void ReferenceLimiter::reset(const Eigen::Vector3d& p_mm) {
  const double n = p_mm.norm();
  p_ = n > 0.0 && p_mm.allFinite() ? into_cone(Eigen::Vector3d(l_m_ * p_mm / n), lim_.cone_half_angle_rad)
                                   : Eigen::Vector3d(0.0, 0.0, -l_m_);
  v_.setZero();
  prev_target_ = p_;
  started_ = true;
  limiting_ = false;
}

const Eigen::Vector3d& ReferenceLimiter::step(const Eigen::Vector3d& target_in_mm) {
  if (!target_in_mm.allFinite() || target_in_mm.norm() <= 0.0) {  // never follow a non-finite target: hold
    v_.setZero();
    limiting_ = true;
    return p_;
  }
  const Eigen::Vector3d target_mm = into_cone(target_in_mm, lim_.cone_half_angle_rad);
  if (!started_) {
    reset(target_mm);
    return p_;
  }
  const double v_max = lim_.max_speed_mm_per_s, a_max = lim_.max_accel_mm_per_s2;
  // Follow the target's own motion (exactly, while it moves within the limits), plus closing the
  // gap left from before: at most the speed from which the acceleration limit can still stop on
  // it (v^2 = 2 a d), so a jump is approached without overshoot.
  // A target that moved faster than the limit did not move: it jumped, and all of it is gap.
  Eigen::Vector3d v_target = (target_mm - prev_target_) / dt_;
  if (v_target.norm() > v_max) v_target.setZero();
  const Eigen::Vector3d gap = target_mm - v_target * dt_ - p_;
  Eigen::Vector3d v_close = gap / dt_;
  // In whole ticks, braking at b from v covers v^2 / 2b + v dt / 2: solve that for v. On the
  // sphere the velocity turns as it goes, and turning it takes part of the acceleration budget:
  // the braking plan uses half of it.
  const double b = 0.5 * a_max, h = 0.5 * b * dt_;
  const double cap = std::min(v_max, std::sqrt(h * h + 2.0 * b * gap.norm()) - h);
  if (v_close.norm() > cap) v_close *= cap / v_close.norm();
  Eigen::Vector3d v_want = v_target + v_close;
  if (v_want.norm() > v_max) v_want *= v_max / v_want.norm();
  prev_target_ = target_mm;
  Eigen::Vector3d dv = v_want - v_;
  const double dv_max = a_max * dt_;
  if (dv.norm() > dv_max) dv *= dv_max / dv.norm();
  v_ += dv;
  if (v_.norm() > v_max) v_ *= v_max / v_.norm();
  Eigen::Vector3d next = p_ + v_ * dt_;
  // Back onto the sphere (the radial projection only shortens a tangential step), and never past
  // the cone's edge.
  next = into_cone(next * (l_m_ / next.norm()), lim_.cone_half_angle_rad);
  limiting_ = (next - target_in_mm).norm() > 1e-9 * l_m_;
  if (!limiting_) next = target_mm;
  v_ = (next - p_) / dt_;
  p_ = next;
  return p_;
}

}  // namespace hasel::control
