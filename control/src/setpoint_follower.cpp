#include "hasel/control/setpoint_follower.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <numbers>

#include "hasel/common/error.h"
#include "hasel/common/rotation.h"
#include "hasel/control/reference_limiter.h"

namespace hasel::control {

SetpointFilter::SetpointFilter(double l_m_mm, double tick_s, const SetpointLimits& limits)
    : l_m_(l_m_mm), dt_(tick_s), lim_(limits) {
  require(std::isfinite(l_m_mm) && l_m_mm > 0.0, "l_m_mm", l_m_mm, "must be positive");
  require(std::isfinite(tick_s) && tick_s > 0.0, "tick_s", tick_s, "must be positive");
  for (const auto& [name, v] : {std::pair{"max_speed_mm_per_s", limits.max_speed_mm_per_s},
                                std::pair{"max_accel_mm_per_s2", limits.max_accel_mm_per_s2},
                                std::pair{"max_jerk_mm_per_s3", limits.max_jerk_mm_per_s3}})
    require(std::isfinite(v) && v > 0.0, name, v, "must be positive");
  require(std::isfinite(limits.cone_half_angle_rad) && limits.cone_half_angle_rad > 0.0 && limits.cone_half_angle_rad < 1.5,
          "cone_half_angle_rad", limits.cone_half_angle_rad, "must be in (0, 1.5) rad");
  // The velocity follows its demand with the time the jerk limit needs to build full acceleration
  // (at least two ticks): a demand that steps is met by an acceleration that ramps.
  tau_v_s_ = std::max(2.0 * dt_, lim_.max_accel_mm_per_s2 / lim_.max_jerk_mm_per_s3);
  // The braking plan uses half the acceleration, as the reference limiter does: on the sphere the
  // velocity turns as it goes (v^2 / l_m is 100 mm/s^2 at 100 mm/s), and that takes the rest.
  brake_ = 0.5 * lim_.max_accel_mm_per_s2;
  // The braking curve v(d) solves v^2 / 2b + v k / b = d: near the target it is v = d b / k, a
  // position loop of time constant k / b. At least four times the velocity loop's keeps the pair
  // critically damped (no overshoot), plus the acceleration's ramp and a tick of delay.
  brake_k_ = brake_ * (4.0 * tau_v_s_ + brake_ / lim_.max_jerk_mm_per_s3 + dt_);
  reset(Eigen::Vector3d(0.0, 0.0, -l_m_));
}

Eigen::Vector3d SetpointFilter::admissible(const Eigen::Vector3d& p_mm) const {
  const double n = p_mm.norm();
  if (!(n > 0.0) || !p_mm.allFinite()) return {0.0, 0.0, -l_m_};
  return into_cone(Eigen::Vector3d(l_m_ * p_mm / n), lim_.cone_half_angle_rad);  // the reference limiter's
}

void SetpointFilter::reset(const Eigen::Vector3d& p_mm) {
  p_ = admissible(p_mm);
  v_.setZero();
  a_.setZero();
  braking_ = false;
}

double SetpointFilter::braking_speed(double d_mm) const {
  // The speed from which braking at b, started late by the lags above, stops within d:
  // v^2 / 2b + v k / b = d.
  const double k = brake_k_;
  return std::max(0.0, -k + std::sqrt(k * k + 2.0 * brake_ * d_mm));
}

Eigen::Vector3d SetpointFilter::stopping_point() const {
  const double v = v_.norm();
  if (v <= 0.0) return p_;
  return admissible(p_ + v_ * (v / (2.0 * brake_) + brake_k_ / brake_));
}

const Eigen::Vector3d& SetpointFilter::step(const Eigen::Vector3d& target_in_mm) {
  // A non-finite target brakes to the point where the arm can stop, fixed once (a point that
  // moved with the arm would never be reached).
  const bool finite = target_in_mm.allFinite() && target_in_mm.norm() > 0.0;
  if (!finite && !braking_) brake_target_ = stopping_point();
  braking_ = !finite;
  const Eigen::Vector3d target = finite ? admissible(target_in_mm) : brake_target_;
  // The filter plans within 97 % of the speed and 90 % of the acceleration and the jerk. What the
  // loop sees also holds the sphere's own curvature (v^2 / l_m), and a velocity whose direction
  // turns while the jerk limit still ramps its acceleration gains up to 1.5 % of speed; the
  // guard below then never acts (when it did, its correction was a jerk of its own).
  const double v_limit = lim_.max_speed_mm_per_s, v_max = 0.97 * v_limit, a_max = 0.9 * lim_.max_accel_mm_per_s2,
               j_max = 0.9 * lim_.max_jerk_mm_per_s3;
  // 1. The velocity wanted: toward the target, no faster than braking can stop from.
  const Eigen::Vector3d gap = target - p_;
  const double d = gap.norm();
  Eigen::Vector3d v_want = Eigen::Vector3d::Zero();
  if (d > 0.0) v_want = gap * (std::min(v_max, braking_speed(d)) / d);
  // 2. The acceleration wanted, within a_max, and no more along the velocity than the jerk limit
  //    can take back before the speed reaches v_max.
  Eigen::Vector3d a_want = (v_want - v_) / tau_v_s_;
  const double speed = v_.norm();
  if (speed > 0.0) {
    const Eigen::Vector3d u = v_ / speed;
    // In whole ticks: this tick adds a dt, and taking a back at j per tick adds a^2 / 2j + a dt / 2.
    const double h = 1.5 * dt_, left = std::max(0.0, v_max - speed);
    const double along = a_want.dot(u), room = j_max * (std::sqrt(h * h + 2.0 * left / j_max) - h);
    if (along > room) a_want -= (along - room) * u;
  }
  if (a_want.norm() > a_max) a_want *= a_max / a_want.norm();
  // 3. The jerk: the acceleration moves toward that at no more than j_max. Position, velocity and
  //    acceleration then integrate it, so the differences the loop sees are bounded by
  //    construction.
  Eigen::Vector3d da = a_want - a_;
  const double da_max = j_max * dt_;
  if (da.norm() > da_max) da *= da_max / da.norm();
  a_ += da;
  Eigen::Vector3d v_next = v_ + a_ * dt_;
  if (v_next.norm() > v_limit) {  // a guard: the margins above keep it from acting
    v_next *= v_limit / v_next.norm();
    a_ = (v_next - v_) / dt_;
  }
  v_ = v_next;
  Eigen::Vector3d next = p_ + v_ * dt_;
  // 4. Onto the sphere and into the cone; velocity and acceleration stay tangent to it.
  next = admissible(next);
  const Eigen::Vector3d radial = next / next.norm();
  v_ -= v_.dot(radial) * radial;
  a_ -= a_.dot(radial) * radial;
  // Arrived: rest on it exactly. The threshold is far below what the loop could resolve, so the
  // last step's change of acceleration is tiny.
  if ((target - next).norm() < 1e-6 && v_.norm() < 1e-4 && a_.norm() < 1e-2) {
    next = target;
    v_.setZero();
    a_.setZero();
  }
  p_ = next;
  return p_;
}

// ---- the mailbox ---------------------------------------------------------------------------------

void SetpointMailbox::put(double phi_rad, double theta_rad, std::chrono::steady_clock::time_point received) {
  const auto lo = std::bit_cast<std::uint32_t>(static_cast<float>(phi_rad));
  const auto hi = std::bit_cast<std::uint32_t>(static_cast<float>(theta_rad));
  received_ns_.store(std::chrono::duration_cast<std::chrono::nanoseconds>(received.time_since_epoch()).count(),
                     std::memory_order_relaxed);
  packed_.store(static_cast<std::uint64_t>(lo) | (static_cast<std::uint64_t>(hi) << 32), std::memory_order_relaxed);
  count_.fetch_add(1, std::memory_order_release);
}

bool SetpointMailbox::get(double& phi_rad, double& theta_rad, std::uint64_t& count, std::int64_t& received_ns) const {
  count = count_.load(std::memory_order_acquire);
  if (count == 0) return false;
  const std::uint64_t w = packed_.load(std::memory_order_relaxed);
  phi_rad = std::bit_cast<float>(static_cast<std::uint32_t>(w & 0xffffffffu));
  theta_rad = std::bit_cast<float>(static_cast<std::uint32_t>(w >> 32));
  received_ns = received_ns_.load(std::memory_order_relaxed);
  return true;
}

// ---- the session's trajectory ---------------------------------------------------------------------

LiveTrajectory::LiveTrajectory(double l_m_mm, double tick_s, const SetpointLimits& limits, EulerAngles from,
                               double duration_s, double hold_after_s, std::shared_ptr<SetpointMailbox> mailbox)
    : filter_(l_m_mm, tick_s, limits),
      l_m_(l_m_mm),
      tick_s_(tick_s),
      duration_s_(duration_s),
      hold_after_s_(hold_after_s),
      mailbox_(std::move(mailbox)) {
  require(std::isfinite(duration_s) && duration_s > 0.0, "duration_s", duration_s, "must be positive");
  require(std::isfinite(hold_after_s) && hold_after_s > 0.0, "hold_after_s", hold_after_s, "must be positive");
  require(mailbox_ != nullptr, "mailbox", "null", "a live trajectory needs its mailbox");
  begin_at(tip_position_mm(rotation_from_euler(from.phi_rad, from.theta_rad), l_m_mm));
}

void LiveTrajectory::begin_at(const Eigen::Vector3d& p_mm) const {
  filter_.reset(p_mm);
  target_ = filter_.position_mm();
  // The setpoints already in the mailbox count from the start (they were sent for this session).
  last_new_s_ = t_s_ = 0.0;
  holding_ = stopped_ = stop_placed_ = false;
}

void LiveTrajectory::advance(double t_s) const {
  t_s_ = t_s;
  if (stopped_) {  // Cancel: where it can stop from here, jerk-limited, and nothing after
    if (!stop_placed_) target_ = filter_.stopping_point();
    stop_placed_ = true;
    holding_ = true;
    mailbox_->holding.store(true, std::memory_order_relaxed);
    filter_.step(target_);
    return;
  }
  double phi = 0.0, theta = 0.0;
  std::uint64_t count = 0;
  std::int64_t received_ns = 0;
  const bool fresh = mailbox_->get(phi, theta, count, received_ns) && count != seen_;
  // The stream validates every setpoint; the loop still never follows one that is not a joint
  // pose (non-finite, or more than a quarter turn): it keeps the last target.
  const bool sane = std::isfinite(phi) && std::isfinite(theta) && std::abs(phi) <= std::numbers::pi / 2.0 &&
                    std::abs(theta) <= std::numbers::pi / 2.0;
  if (fresh) seen_ = count;
  if (fresh && sane) {
    last_new_s_ = t_s;
    holding_ = false;
    target_ = filter_.admissible(tip_position_mm(rotation_from_euler(phi, theta), l_m_));
    const auto now = std::chrono::steady_clock::now().time_since_epoch();
    mailbox_->last_latency_ns.store(std::chrono::duration_cast<std::chrono::nanoseconds>(now).count() - received_ns,
                                    std::memory_order_relaxed);
    mailbox_->used.store(count, std::memory_order_relaxed);
  } else if (!holding_ && t_s - last_new_s_ > hold_after_s_) {
    // The stream stalled: stop as soon as the limits allow and hold there, not at a setpoint that
    // may be long out of date; but never past the last setpoint, when it is nearer than that.
    holding_ = true;
    const Eigen::Vector3d stop = filter_.stopping_point(), p = filter_.position_mm();
    if ((stop - p).norm() < (target_ - p).norm()) target_ = stop;
  }
  mailbox_->holding.store(holding_, std::memory_order_relaxed);
  filter_.step(target_);
}

bool LiveTrajectory::stopped() const {
  return stopped_ && stop_placed_ && filter_.velocity_mm_per_s().norm() < 0.5 &&
         (filter_.position_mm() - target_).norm() < 0.05;
}

TrajectoryPoint LiveTrajectory::sample(double t_s) const {
  TrajectoryPoint out;
  const double ahead = std::max(0.0, t_s - t_s_);
  out.p_mm = filter_.admissible(filter_.position_mm() + filter_.velocity_mm_per_s() * ahead);
  out.v_mm_per_s = filter_.velocity_mm_per_s();
  const auto e = euler_from_tip(out.p_mm);
  out.phi_rad = e.phi_rad;
  out.theta_rad = e.theta_rad;
  return out;
}

}  // namespace hasel::control
