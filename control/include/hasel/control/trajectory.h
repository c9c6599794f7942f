#pragma once
// Reference trajectories on the sphere of radius l_m ([P] "Task Space Control"). Shapes are drawn in
// the tangent plane at the rest pose (u along +x, v along +y, mm) and projected centrally onto the
// sphere, so every reference point lies on it exactly.
#include <Eigen/Core>
#include <atomic>
#include <memory>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

#include "hasel/common/rotation.h"

namespace hasel::control {

struct TrajectoryPoint {
  Eigen::Vector3d p_mm = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_mm_per_s = Eigen::Vector3d::Zero();
  double phi_rad = 0.0, theta_rad = 0.0;
};

class Trajectory {
 public:
  virtual ~Trajectory() = default;
  virtual double duration_s() const = 0;
  /// Reference at time t (clamped to [0, duration]). Allocation-free.
  virtual TrajectoryPoint sample(double t_s) const = 0;
  virtual std::string name() const = 0;
  /// An upper bound of the tip's speed over the whole trajectory, where the shape gives one in
  /// closed form (check_motion_limits then checks it as well as the samples).
  virtual std::optional<double> speed_bound_mm_per_s() const { return std::nullopt; }
  /// The loop calls this once per tick, before sample(t_s). A planned trajectory is a function of
  /// time and ignores it; a live one (LiveTrajectory: teleoperation) steps its filter here.
  virtual void advance(double /*t_s*/) const {}
  /// Whether the reference comes from a client live (it is followed, not validated in advance).
  virtual bool live() const { return false; }
  /// The loop calls this when the run starts, with its reference's position: a live trajectory
  /// starts there, at rest. A planned one starts where its validation said.
  virtual void begin_at(const Eigen::Vector3d& /*p_mm*/) const {}
  /// A live trajectory stops taking setpoints, brakes within its limits and holds (Cancel).
  virtual void stop_following() const {}
  /// After stop_following(): it has come to rest (within 0.05 mm and 0.5 mm/s of its hold).
  virtual bool stopped() const { return false; }
};

/// The workspace: a cone of this half-angle around the rest pose (0, 0, -l_m) ([P] +-40 deg of
/// travel, with margin). One check for every way of naming a pose: the tip's angle from rest.
inline constexpr double kWorkspaceConeRad = std::numbers::pi / 4.0;
/// The tip's angle from the rest pose: acos(cos(phi) cos(theta)), since z = -l c_theta c_phi.
double workspace_angle_rad(double phi_rad, double theta_rad);
double workspace_angle_rad(const Eigen::Vector3d& p_mm);

/// The fixed sizes of the evaluation trajectories. The paper does not give them; these use a good
/// part of the +-40 deg workspace and stay fixed so results stay comparable (docs/EXPERIMENTS.md).
struct LemniscateSpec {
  double period_s = 25.0;         ///< [P] T = 25 s
  double half_width_mm = 35.0;    ///< along u (x): +-35 mm, ~ +-19 deg of theta at l_m = 100 mm
  double half_height_mm = 15.0;   ///< along v (y): +-15 mm, ~ +-8.6 deg of phi
};
struct StarSpec {
  double period_s = 40.0;         ///< [P] T = 40 s
  double outer_radius_mm = 30.0;  ///< five tips at 30 mm (~17 deg)
  double inner_radius_mm = 12.0;  ///< five inner corners at 12 mm
  int points = 5;
};
struct CircleSpec {
  double period_s = 10.0;
  double radius_mm = 20.0;
  double center_u_mm = 0.0, center_v_mm = 0.0;
};

std::unique_ptr<Trajectory> make_lemniscate(double l_m_mm, const LemniscateSpec& s = {});
std::unique_ptr<Trajectory> make_star(double l_m_mm, const StarSpec& s = {});
std::unique_ptr<Trajectory> make_circle(double l_m_mm, const CircleSpec& s);
std::unique_ptr<Trajectory> make_hold(double l_m_mm, double phi_rad, double theta_rad, double duration_s);
/// Minimum-jerk move in joint space from one pose to another.
std::unique_ptr<Trajectory> make_goto(double l_m_mm, EulerAngles from, EulerAngles to, double duration_s);

struct Waypoint {
  double t_s = 0.0;
  double phi_rad = 0.0, theta_rad = 0.0;
};
/// Timed joint-space waypoints, interpolated by a C1 cubic Hermite (Catmull-Rom tangents, zero
/// velocity at both ends). Throws InvalidArgument for fewer than 2 points, non-finite values, a pose
/// outside the workspace cone or time that is not strictly increasing. sample() finds the segment
/// by binary search: O(log n), so validating n points at the loop's rate is O(samples log n).
/// Times are relative to the first point, which must be at t_s >= 0; consecutive points at least
/// kMinWaypointGap_s apart.
inline constexpr double kMinWaypointGap_s = 1e-3;
std::unique_ptr<Trajectory> make_waypoints(double l_m_mm, const std::vector<Waypoint>& points);

/// A trajectory that first moves smoothly from `from` to the start of `main` over `lead_in_s`, holds
/// there for `settle_s`, then runs `main` `repeats` times back to back (a closed shape repeats
/// seamlessly). sample() times are those of the whole; measured_start_s() is where the last
/// repetition begins: the steady-state period that results are measured on.
class Sequenced final : public Trajectory {
 public:
  Sequenced(double l_m_mm, EulerAngles from, std::unique_ptr<Trajectory> main, double lead_in_s, double settle_s,
            int repeats = 1);
  double duration_s() const override;
  TrajectoryPoint sample(double t_s) const override;
  std::string name() const override { return main_->name(); }
  std::optional<double> speed_bound_mm_per_s() const override;
  double main_start_s() const { return lead_in_s_ + settle_s_; }
  double measured_start_s() const { return main_start_s() + (repeats_ - 1) * main_->duration_s(); }
  const Trajectory& main() const { return *main_; }

 private:
  std::unique_ptr<Trajectory> lead_in_;
  std::unique_ptr<Trajectory> main_;
  double lead_in_s_, settle_s_;
  int repeats_;
};

/// What a submitted trajectory may ask of the arm (shoulderd validates every request against it
/// before anything moves). Speeds are the tip's along the reference.
struct MotionLimits {
  double max_speed_mm_per_s = 100.0;    ///< ~5x the lemniscate's peak; HASELs lag 10 ms ([P] Fig. 3)
  /// Averaged over `accel_window_s`: a polyline's corner (the star) is a velocity step, which the
  /// actuators' lag filters anyway; a step up to this size in a window passes.
  double max_accel_mm_per_s2 = 1000.0;
  double accel_window_s = 0.1;
  std::size_t max_points = 100000;      ///< waypoints per request
  double sphere_tolerance_mm = 1.0;     ///< task-space waypoints: | |p| - l_m | at most this
  double max_duration_s = 3600.0;       ///< the whole trajectory, repeats included
};

/// Validates what the loop will execute: the reference sampled at the loop's own instants
/// t = k tick_s (RigLoop samples exactly these), from 0 to the end. Throws InvalidArgument naming
/// `field`, the time and the value when
///   - a sample is not finite, or leaves the workspace cone;
///   - the executed speed (first differences at the loop's rate) or the trajectory's own speed at
///     a sample (its analytic velocity, so a shape that aliases with the loop's rate cannot hide)
///     or the shape's closed-form speed bound exceeds max_speed_mm_per_s;
///   - the executed acceleration (the change of the window-mean velocity) exceeds
///     max_accel_mm_per_s2;
///   - the duration is not in (0, max_duration_s].
/// One pass with a ring buffer: O(samples) time, O(window) memory. `cancelled`, when given, is
/// polled and aborts the check (shutdown).
/// What check_motion_limits saw of the executed reference.
struct MotionSummary {
  double max_angle_rad = 0.0;   ///< the largest angle from rest
  double max_angle_at_s = 0.0;  ///< when
};
void check_motion_limits(const Trajectory& t, const MotionLimits& lim, double tick_s, const std::string& field,
                         const std::atomic<bool>* cancelled = nullptr, MotionSummary* summary = nullptr);

/// Point on the sphere from tangent-plane coordinates at the rest pose.
Eigen::Vector3d project_to_sphere(double u_mm, double v_mm, double l_m_mm);

}  // namespace hasel::control
