#include "hasel/control/trajectory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include "hasel/common/error.h"

namespace hasel::control {

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;
constexpr double kMaxConeRad = kWorkspaceConeRad;  // the one workspace cone (trajectory.h)
// A pose computed at the cone's edge (a star of outer radius l_m) lands a few ulps either side of
// pi/4 after the round trip through the sphere and the Euler angles: one tolerance for every check.
constexpr double kConeTolerance_rad = 1e-9;

TrajectoryPoint from_angles(double phi, double theta, double phi_rate, double theta_rate, double l_m) {
  TrajectoryPoint p;
  p.phi_rad = phi;
  p.theta_rad = theta;
  p.p_mm = tip_position_mm(rotation_from_euler(phi, theta), l_m);
  // d/dt of (-l s_theta c_phi, l s_phi, -l c_theta c_phi)
  const double sp = std::sin(phi), cp = std::cos(phi), st = std::sin(theta), ct = std::cos(theta);
  p.v_mm_per_s = l_m * Eigen::Vector3d(-ct * cp * theta_rate + st * sp * phi_rate, cp * phi_rate,
                                       st * cp * theta_rate + ct * sp * phi_rate);
  return p;
}

// A shape in the tangent plane: (u, v) and its time derivative.
class PlanarShape : public Trajectory {
 public:
  PlanarShape(double l_m, double period) : l_m_(l_m), period_(period) {}
  double duration_s() const override { return period_; }
  TrajectoryPoint sample(double t) const override {
    t = std::clamp(t, 0.0, period_);
    double u, v, du, dv;
    uv(t, u, v, du, dv);
    TrajectoryPoint p;
    const Eigen::Vector3d a(u, v, -l_m_);
    const double n = a.norm();
    p.p_mm = l_m_ * a / n;
    const Eigen::Vector3d da(du, dv, 0.0);
    p.v_mm_per_s = l_m_ * (da / n - a * (a.dot(da)) / (n * n * n));
    const EulerAngles e = euler_from_tip(p.p_mm);
    p.phi_rad = e.phi_rad;
    p.theta_rad = e.theta_rad;
    return p;
  }
  // The central projection onto the sphere never moves the tip faster than the planar point
  // (|d(l a/|a|)| <= l |da| / |a| <= |da|, since |a| >= l), so the planar peak speed bounds it.
  std::optional<double> speed_bound_mm_per_s() const override { return planar_peak_speed(); }

 protected:
  virtual void uv(double t, double& u, double& v, double& du, double& dv) const = 0;
  virtual double planar_peak_speed() const = 0;
  double l_m_, period_;
};

class Lemniscate final : public PlanarShape {
 public:
  Lemniscate(double l_m, const LemniscateSpec& s) : PlanarShape(l_m, s.period_s), s_(s) {}
  std::string name() const override { return "lemniscate"; }

 private:
  // Lemniscate of Gerono: u = a sin(wt), v = b sin(2wt). Starts at the rest pose.
  void uv(double t, double& u, double& v, double& du, double& dv) const override {
    const double w = kTwoPi / s_.period_s;
    u = s_.half_width_mm * std::sin(w * t);
    v = s_.half_height_mm * std::sin(2.0 * w * t);
    du = s_.half_width_mm * w * std::cos(w * t);
    dv = s_.half_height_mm * 2.0 * w * std::cos(2.0 * w * t);
  }
  double planar_peak_speed() const override {
    return kTwoPi / s_.period_s * std::hypot(s_.half_width_mm, 2.0 * s_.half_height_mm);
  }
  LemniscateSpec s_;
};

class Star final : public PlanarShape {
 public:
  Star(double l_m, const StarSpec& s) : PlanarShape(l_m, s.period_s), s_(s) {
    const int n = 2 * s.points;
    for (int k = 0; k <= n; ++k) {
      const double ang = std::numbers::pi / 2.0 + kTwoPi * k / n;
      const double r = (k % 2 == 0) ? s.outer_radius_mm : s.inner_radius_mm;
      vu_.push_back(r * std::cos(ang));
      vv_.push_back(r * std::sin(ang));
    }
    cum_.push_back(0.0);
    for (int k = 0; k < n; ++k) cum_.push_back(cum_.back() + std::hypot(vu_[k + 1] - vu_[k], vv_[k + 1] - vv_[k]));
  }
  std::string name() const override { return "star"; }

 private:
  // Constant speed along the outline, starting at the top tip.
  void uv(double t, double& u, double& v, double& du, double& dv) const override {
    const double total = cum_.back();
    const double speed = total / s_.period_s;
    const double s = std::clamp(t * speed, 0.0, total);
    std::size_t k = std::upper_bound(cum_.begin(), cum_.end(), s) - cum_.begin();
    k = std::clamp<std::size_t>(k, 1, cum_.size() - 1) - 1;
    const double seg = cum_[k + 1] - cum_[k];
    const double f = (s - cum_[k]) / seg;
    u = vu_[k] + f * (vu_[k + 1] - vu_[k]);
    v = vv_[k] + f * (vv_[k + 1] - vv_[k]);
    du = (vu_[k + 1] - vu_[k]) / seg * speed;
    dv = (vv_[k + 1] - vv_[k]) / seg * speed;
  }
  double planar_peak_speed() const override { return cum_.back() / s_.period_s; }
  StarSpec s_;
  std::vector<double> vu_, vv_, cum_;
};

class Circle final : public PlanarShape {
 public:
  Circle(double l_m, const CircleSpec& s) : PlanarShape(l_m, s.period_s), s_(s) {}
  std::string name() const override { return "circle"; }

 private:
  void uv(double t, double& u, double& v, double& du, double& dv) const override {
    const double w = kTwoPi / s_.period_s;
    u = s_.center_u_mm + s_.radius_mm * std::cos(w * t);
    v = s_.center_v_mm + s_.radius_mm * std::sin(w * t);
    du = -s_.radius_mm * w * std::sin(w * t);
    dv = s_.radius_mm * w * std::cos(w * t);
  }
  double planar_peak_speed() const override { return kTwoPi / s_.period_s * s_.radius_mm; }
  CircleSpec s_;
};

class Hold final : public Trajectory {
 public:
  Hold(double l_m, double phi, double theta, double d) : p_(from_angles(phi, theta, 0, 0, l_m)), d_(d) {}
  double duration_s() const override { return d_; }
  TrajectoryPoint sample(double) const override { return p_; }
  std::string name() const override { return "hold"; }
  std::optional<double> speed_bound_mm_per_s() const override { return 0.0; }

 private:
  TrajectoryPoint p_;
  double d_;
};

class MinJerk final : public Trajectory {
 public:
  MinJerk(double l_m, EulerAngles a, EulerAngles b, double d) : l_m_(l_m), a_(a), b_(b), d_(d) {}
  double duration_s() const override { return d_; }
  TrajectoryPoint sample(double t) const override {
    const double s = std::clamp(t / d_, 0.0, 1.0);
    const double h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
    const double dh = 30.0 * s * s * (1.0 - s) * (1.0 - s) / d_;
    return from_angles(a_.phi_rad + h * (b_.phi_rad - a_.phi_rad), a_.theta_rad + h * (b_.theta_rad - a_.theta_rad),
                       dh * (b_.phi_rad - a_.phi_rad), dh * (b_.theta_rad - a_.theta_rad), l_m_);
  }
  std::string name() const override { return "goto"; }
  // |v_tip| = l sqrt(theta'^2 c_phi^2 + phi'^2) <= l |(phi', theta')|, and the minimum-jerk
  // profile's peak rate is 1.875 / d of the distance.
  std::optional<double> speed_bound_mm_per_s() const override {
    return l_m_ * 1.875 * std::hypot(b_.phi_rad - a_.phi_rad, b_.theta_rad - a_.theta_rad) / d_;
  }

 private:
  double l_m_;
  EulerAngles a_, b_;
  double d_;
};

class Waypoints final : public Trajectory {
 public:
  Waypoints(double l_m, std::vector<Waypoint> w) : l_m_(l_m), w_(std::move(w)) {
    const std::size_t n = w_.size();
    mp_.assign(n, 0.0);
    mt_.assign(n, 0.0);
    for (std::size_t i = 1; i + 1 < n; ++i) {
      const double dt = w_[i + 1].t_s - w_[i - 1].t_s;
      mp_[i] = (w_[i + 1].phi_rad - w_[i - 1].phi_rad) / dt;
      mt_[i] = (w_[i + 1].theta_rad - w_[i - 1].theta_rad) / dt;
    }
  }
  double duration_s() const override { return w_.back().t_s - w_.front().t_s; }
  TrajectoryPoint sample(double t) const override {
    const double tt = std::clamp(t + w_.front().t_s, w_.front().t_s, w_.back().t_s);
    // The segment [k, k+1] with t_k <= tt <= t_(k+1): the first k+1 >= 1 whose time is >= tt.
    const auto it = std::lower_bound(w_.begin() + 1, w_.end(), tt,
                                     [](const Waypoint& a, double x) { return a.t_s < x; });
    const std::size_t k = std::min<std::size_t>(static_cast<std::size_t>(it - w_.begin()) - 1, w_.size() - 2);
    const double h = w_[k + 1].t_s - w_[k].t_s, s = (tt - w_[k].t_s) / h;
    const double h00 = 2 * s * s * s - 3 * s * s + 1, h10 = s * s * s - 2 * s * s + s, h01 = -2 * s * s * s + 3 * s * s,
                 h11 = s * s * s - s * s;
    const double d00 = (6 * s * s - 6 * s) / h, d10 = (3 * s * s - 4 * s + 1), d01 = (-6 * s * s + 6 * s) / h,
                 d11 = (3 * s * s - 2 * s);
    auto interp = [&](double y0, double y1, double m0, double m1, double& y, double& dy) {
      y = h00 * y0 + h10 * h * m0 + h01 * y1 + h11 * h * m1;
      dy = d00 * y0 + d10 * m0 + d01 * y1 + d11 * m1;
    };
    double phi, dphi, theta, dtheta;
    interp(w_[k].phi_rad, w_[k + 1].phi_rad, mp_[k], mp_[k + 1], phi, dphi);
    interp(w_[k].theta_rad, w_[k + 1].theta_rad, mt_[k], mt_[k + 1], theta, dtheta);
    return from_angles(phi, theta, dphi, dtheta, l_m_);
  }
  std::string name() const override { return "waypoints"; }

 private:
  double l_m_;
  std::vector<Waypoint> w_;
  std::vector<double> mp_, mt_;
};

void check_l_m(double l_m) { require(std::isfinite(l_m) && l_m > 0.0, "l_m_mm", l_m, "must be positive"); }
void check_period(const char* field, double p) {
  require(std::isfinite(p) && p > 0.0 && p < 3600.0, field, p, "must be in (0, 3600) s");
}
void check_cone(const char* field, double r_mm, double l_m) {
  require(std::isfinite(r_mm) && r_mm >= 0.0, field, r_mm, "must be finite and >= 0");
  require(std::atan(r_mm / l_m) <= kMaxConeRad + kConeTolerance_rad, field, r_mm, "leaves the 45 deg workspace cone");
}
void check_angle(const std::string& field, double a) {
  require(std::isfinite(a) && std::abs(a) <= kMaxConeRad + kConeTolerance_rad, field, a, "must be finite and within +-45 deg (rad)");
}
// Each angle within +-45 deg is not enough: (0.78, 0.78) puts the tip 59.6 deg from rest.
void check_pose(const std::string& field, double phi, double theta) {
  const double a = workspace_angle_rad(phi, theta);
  if (a > kWorkspaceConeRad + kConeTolerance_rad) {
    char v[96];
    std::snprintf(v, sizeof v, "(phi_rad %.4g, theta_rad %.4g): %.1f deg from rest", phi, theta, a * 180.0 / std::numbers::pi);
    throw InvalidArgument(field_message(field, v, "outside the 45 deg workspace cone"));
  }
}
}  // namespace

double workspace_angle_rad(double phi, double theta) {
  return std::acos(std::clamp(std::cos(phi) * std::cos(theta), -1.0, 1.0));
}
double workspace_angle_rad(const Eigen::Vector3d& p) { return std::acos(std::clamp(-p.z() / p.norm(), -1.0, 1.0)); }

Eigen::Vector3d project_to_sphere(double u, double v, double l_m) {
  const Eigen::Vector3d a(u, v, -l_m);
  return l_m * a / a.norm();
}

std::unique_ptr<Trajectory> make_lemniscate(double l_m, const LemniscateSpec& s) {
  check_l_m(l_m);
  check_period("lemniscate.period_s", s.period_s);
  check_cone("lemniscate.half_width_mm", s.half_width_mm, l_m);
  check_cone("lemniscate.half_height_mm", s.half_height_mm, l_m);
  return std::make_unique<Lemniscate>(l_m, s);
}
std::unique_ptr<Trajectory> make_star(double l_m, const StarSpec& s) {
  check_l_m(l_m);
  check_period("star.period_s", s.period_s);
  check_cone("star.outer_radius_mm", s.outer_radius_mm, l_m);
  require(s.inner_radius_mm > 0 && s.inner_radius_mm < s.outer_radius_mm, "star.inner_radius_mm", s.inner_radius_mm,
          "must be in (0, outer_radius_mm)");
  require(s.points >= 3 && s.points <= 12, "star.points", s.points, "must be 3..12");
  return std::make_unique<Star>(l_m, s);
}
std::unique_ptr<Trajectory> make_circle(double l_m, const CircleSpec& s) {
  check_l_m(l_m);
  check_period("circle.period_s", s.period_s);
  check_cone("circle.radius_mm", s.radius_mm + std::hypot(s.center_u_mm, s.center_v_mm), l_m);
  return std::make_unique<Circle>(l_m, s);
}
std::unique_ptr<Trajectory> make_hold(double l_m, double phi, double theta, double d) {
  check_l_m(l_m);
  check_angle("hold.phi_rad", phi);
  check_angle("hold.theta_rad", theta);
  check_pose("hold", phi, theta);
  check_period("hold.duration_s", d);
  return std::make_unique<Hold>(l_m, phi, theta, d);
}
std::unique_ptr<Trajectory> make_goto(double l_m, EulerAngles a, EulerAngles b, double d) {
  check_l_m(l_m);
  check_angle("goto.from.phi_rad", a.phi_rad);
  check_angle("goto.from.theta_rad", a.theta_rad);
  check_angle("goto.phi_rad", b.phi_rad);
  check_angle("goto.theta_rad", b.theta_rad);
  check_pose("goto.from", a.phi_rad, a.theta_rad);
  check_pose("goto", b.phi_rad, b.theta_rad);
  check_period("goto.duration_s", d);
  return std::make_unique<MinJerk>(l_m, a, b, d);
}
std::unique_ptr<Trajectory> make_waypoints(double l_m, const std::vector<Waypoint>& w) {
  check_l_m(l_m);
  require(w.size() >= 2, "waypoints.size", w.size(), "need at least 2 points");
  require(w.size() <= 100000, "waypoints.size", w.size(), "too many points (max 100000)");
  for (std::size_t i = 0; i < w.size(); ++i) {
    const std::string f = "waypoints[" + std::to_string(i) + "]";
    require(std::isfinite(w[i].t_s), f + ".t_s", w[i].t_s, "must be finite");
    check_angle(f + ".phi_rad", w[i].phi_rad);
    check_angle(f + ".theta_rad", w[i].theta_rad);
    check_pose(f, w[i].phi_rad, w[i].theta_rad);
    // Times are relative to the first point (the run starts there), so a negative one is a
    // mistake, not a meaning. Points closer than 1 ms are too: the loop samples every 5 ms, and a
    // denormal gap makes the spline's tangents overflow.
    if (i == 0) require(w[0].t_s >= 0.0, f + ".t_s", w[0].t_s, "must be >= 0 s (the run starts at the first point)");
    if (i > 0) require(w[i].t_s > w[i - 1].t_s, f + ".t_s", w[i].t_s, "time must be strictly increasing");
    if (i > 0)
      require(w[i].t_s - w[i - 1].t_s >= kMinWaypointGap_s, f + ".t_s", w[i].t_s,
              "must come at least 1 ms after the previous point (the loop samples every 5 ms)");
  }
  return std::make_unique<Waypoints>(l_m, w);
}

void check_motion_limits(const Trajectory& t, const MotionLimits& lim, double tick_s, const std::string& field,
                         const std::atomic<bool>* cancelled, MotionSummary* summary) {
  MotionSummary seen;
  require(std::isfinite(lim.max_speed_mm_per_s) && lim.max_speed_mm_per_s > 0, "motion_limits.max_speed_mm_per_s",
          lim.max_speed_mm_per_s, "must be positive");
  require(std::isfinite(lim.max_accel_mm_per_s2) && lim.max_accel_mm_per_s2 > 0, "motion_limits.max_accel_mm_per_s2",
          lim.max_accel_mm_per_s2, "must be positive");
  require(std::isfinite(tick_s) && tick_s >= 1e-4 && tick_s <= 0.1, "tick_s", tick_s, "must be in [0.1, 100] ms");
  require(lim.accel_window_s >= tick_s && lim.accel_window_s <= 1.0, "motion_limits.accel_window_s", lim.accel_window_s,
          "must be in [one tick, 1] s");
  const double T = t.duration_s();
  require(std::isfinite(T) && T > 0.0 && T <= lim.max_duration_s, field + ".duration_s", T,
          "must be in (0, " + std::to_string(lim.max_duration_s) + "] s");
  const double v_max = lim.max_speed_mm_per_s * (1.0 + 1e-9), a_max = lim.max_accel_mm_per_s2 * (1.0 + 1e-9);
  const auto at = [](double t_s) { return " at t_s = " + std::to_string(t_s); };
  // The loop samples t = k tick for k = 0, 1, ... until t >= T (then the trajectory holds its end).
  const std::size_t n = static_cast<std::size_t>(std::ceil(T / tick_s - 1e-9));
  const std::size_t w = std::max<std::size_t>(1, static_cast<std::size_t>(std::llround(lim.accel_window_s / tick_s)));
  const double win = static_cast<double>(w) * tick_s;
  std::vector<Eigen::Vector3d> ring(2 * w + 1);  // the last 2w + 1 executed samples
  for (std::size_t k = 0; k <= n; ++k) {
    if (cancelled != nullptr && (k & 4095) == 0 && cancelled->load(std::memory_order_relaxed))
      throw InvalidArgument(field + ": validation cancelled (shutting down)");
    const double tk = static_cast<double>(k) * tick_s;
    const auto s = t.sample(tk);
    if (!s.p_mm.allFinite() || !s.v_mm_per_s.allFinite())
      throw InvalidArgument(field_message(field, "t_s = " + std::to_string(tk), "the reference is not finite there"));
    if (const double a = workspace_angle_rad(s.p_mm); a > kWorkspaceConeRad + 1e-9) {
      throw InvalidArgument(field_message(field + ".angle_from_rest_deg", a * 180.0 / std::numbers::pi,
                                          "outside the 45 deg workspace cone" + at(tk)));
    } else if (a > seen.max_angle_rad) {
      seen = {a, tk};
    }
    if (const double v = s.v_mm_per_s.norm(); v > v_max)
      throw InvalidArgument(field_message(field + ".speed_mm_per_s", v,
                                          "over max_speed_mm_per_s = " + std::to_string(lim.max_speed_mm_per_s) + at(tk)));
    ring[k % ring.size()] = s.p_mm;
    if (k >= 1) {
      const double v = (s.p_mm - ring[(k - 1) % ring.size()]).norm() / tick_s;
      if (v > v_max)
        throw InvalidArgument(field_message(field + ".speed_mm_per_s", v,
                                            "over max_speed_mm_per_s = " + std::to_string(lim.max_speed_mm_per_s) +
                                                " between loop ticks" + at(tk)));
    }
    if (k >= 2 * w) {
      const Eigen::Vector3d& p2 = s.p_mm;
      const Eigen::Vector3d& p1 = ring[(k - w) % ring.size()];
      const Eigen::Vector3d& p0 = ring[(k - 2 * w) % ring.size()];
      const double a = ((p2 - p1) / win - (p1 - p0) / win).norm() / win;
      if (a > a_max)
        throw InvalidArgument(field_message(field + ".accel_mm_per_s2", a,
                                            "over max_accel_mm_per_s2 = " + std::to_string(lim.max_accel_mm_per_s2) +
                                                " (over " + std::to_string(lim.accel_window_s) + " s)" +
                                                at(static_cast<double>(k - w) * tick_s)));
    }
  }
  // Where the shape gives its peak speed in closed form, that too: between the loop's instants a
  // shape may be faster than any sample shows.
  if (const auto b = t.speed_bound_mm_per_s(); b && !(*b <= v_max))
    throw InvalidArgument(field_message(field + ".speed_mm_per_s", *b,
                                        "the shape's peak speed is over max_speed_mm_per_s = " +
                                            std::to_string(lim.max_speed_mm_per_s)));
  if (summary != nullptr) *summary = seen;
}

Sequenced::Sequenced(double l_m, EulerAngles from, std::unique_ptr<Trajectory> main, double lead_in_s, double settle_s,
                     int repeats)
    : main_(std::move(main)), lead_in_s_(lead_in_s), settle_s_(settle_s), repeats_(repeats) {
  require(repeats >= 1 && repeats <= 100, "repeats", repeats, "must be 1..100");
  const auto start = main_->sample(0.0);
  try {
    lead_in_ = make_goto(l_m, from, {start.phi_rad, start.theta_rad}, std::max(lead_in_s, 1e-3));
  } catch (const InvalidArgument& e) {
    // make_goto names its own fields ("goto.from", "goto"); here they are the arm's pose and the
    // trajectory's first point, which is what the caller must be told.
    std::string m = e.what();
    if (m.rfind("goto.from", 0) == 0) m.replace(0, 9, "lead_in.from (where the arm is)");
    else if (m.rfind("goto", 0) == 0) m.replace(0, 4, "lead_in.to (the trajectory's first point)");
    throw InvalidArgument(m);
  }
}
std::optional<double> Sequenced::speed_bound_mm_per_s() const {
  const auto a = lead_in_->speed_bound_mm_per_s(), b = main_->speed_bound_mm_per_s();
  if (!a || !b) return std::nullopt;
  return std::max(*a, *b);
}
double Sequenced::duration_s() const { return main_start_s() + repeats_ * main_->duration_s(); }
TrajectoryPoint Sequenced::sample(double t) const {
  if (t < lead_in_s_) return lead_in_->sample(t);
  if (t < main_start_s()) {
    auto p = main_->sample(0.0);
    p.v_mm_per_s.setZero();
    return p;
  }
  const double period = main_->duration_s();
  const double tm = t - main_start_s();
  const int k = std::min(repeats_ - 1, static_cast<int>(tm / period));
  return main_->sample(tm - k * period);
}

}  // namespace hasel::control
