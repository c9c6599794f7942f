#include <gtest/gtest.h>

#include <numbers>
#include <random>

#include "hasel/common/error.h"
#include "hasel/control/reference_limiter.h"
#include "hasel/control/trajectory.h"

namespace {
using namespace hasel::control;
using hasel::rotation_from_euler;
using hasel::tip_position_mm;
constexpr double kLm = 100.0;
constexpr double kTick = 0.005;  // the loop's 200 Hz

TEST(Trajectory, LemniscateHasThePaperPeriodAndStaysOnTheSphere) {
  const auto l = make_lemniscate(kLm);
  EXPECT_DOUBLE_EQ(l->duration_s(), 25.0);
  for (double t = 0; t <= 25.0; t += 0.37) EXPECT_NEAR(l->sample(t).p_mm.norm(), kLm, 1e-9);
  EXPECT_TRUE(l->sample(0).p_mm.isApprox(Eigen::Vector3d(0, 0, -kLm), 1e-12));
  EXPECT_TRUE(l->sample(25.0).p_mm.isApprox(l->sample(0).p_mm, 1e-9));  // closed: repeats seamlessly
  // Figure eight: the tip passes the rest pose again at T/2, and the lobes reach +-35 mm in x.
  EXPECT_NEAR(l->sample(12.5).p_mm.x(), 0.0, 1e-9);
  double xmax = 0;
  for (double t = 0; t < 25.0; t += 0.01) xmax = std::max(xmax, std::abs(l->sample(t).p_mm.x()));
  EXPECT_NEAR(xmax, 35.0 * kLm / std::hypot(35.0, kLm), 0.01);
}

TEST(Trajectory, StarVisitsItsTipsAtConstantSpeed) {
  const auto s = make_star(kLm);
  EXPECT_DOUBLE_EQ(s->duration_s(), 40.0);
  const Eigen::Vector3d top = project_to_sphere(0.0, 30.0, kLm);
  EXPECT_TRUE(s->sample(0).p_mm.isApprox(top, 1e-9));
  EXPECT_TRUE(s->sample(40.0).p_mm.isApprox(top, 1e-9));
  // Ten straight edges of equal length: the next inner corner arrives at T/10.
  const double ang = std::numbers::pi / 2 + std::numbers::pi / 5;
  EXPECT_TRUE(s->sample(4.0).p_mm.isApprox(project_to_sphere(12 * std::cos(ang), 12 * std::sin(ang), kLm), 1e-6));
}

TEST(Trajectory, VelocityMatchesTheFiniteDifference) {
  const auto l = make_lemniscate(kLm);
  for (double t : {1.0, 7.3, 19.9}) {
    const Eigen::Vector3d fd = (l->sample(t + 1e-5).p_mm - l->sample(t - 1e-5).p_mm) / 2e-5;
    EXPECT_TRUE(l->sample(t).v_mm_per_s.isApprox(fd, 1e-5));
  }
}

TEST(Trajectory, WaypointsPassThroughEveryPointWithZeroEndVelocity) {
  const std::vector<Waypoint> w = {{0, 0, 0}, {1, 0.1, -0.1}, {2.5, -0.2, 0.3}, {4, 0, 0}};
  const auto tr = make_waypoints(kLm, w);
  for (const auto& p : w) {
    const auto s = tr->sample(p.t_s);
    EXPECT_NEAR(s.phi_rad, p.phi_rad, 1e-12);
    EXPECT_NEAR(s.theta_rad, p.theta_rad, 1e-12);
  }
  EXPECT_LT(tr->sample(0).v_mm_per_s.norm(), 1e-12);
  EXPECT_LT(tr->sample(4).v_mm_per_s.norm(), 1e-12);
}

TEST(Trajectory, GotoIsMinimumJerk) {
  const auto g = make_goto(kLm, {0, 0}, {0.2, -0.1}, 2.0);
  EXPECT_NEAR(g->sample(1.0).phi_rad, 0.1, 1e-12);  // symmetric profile: half way at half time
  EXPECT_NEAR(g->sample(2.0).theta_rad, -0.1, 1e-12);
  EXPECT_LT(g->sample(0.0).v_mm_per_s.norm(), 1e-12);
}

TEST(Trajectory, SequencedMeasuresTheLastRepetition) {
  Sequenced s(kLm, {0, 0}, make_lemniscate(kLm), 3.0, 2.0, 4);
  EXPECT_DOUBLE_EQ(s.duration_s(), 3.0 + 2.0 + 4 * 25.0);
  EXPECT_DOUBLE_EQ(s.measured_start_s(), 5.0 + 3 * 25.0);
  EXPECT_TRUE(s.sample(5.0 + 10.0).p_mm.isApprox(s.sample(5.0 + 35.0).p_mm, 1e-9));
}

TEST(Trajectory, RejectsBadInputNamingTheField) {
  auto msg = [](auto f) {
    try { f(); } catch (const hasel::InvalidArgument& e) { return std::string(e.what()); }
    return std::string("no throw");
  };
  EXPECT_NE(msg([] { make_waypoints(kLm, {{0, 0, 0}, {0, 0.1, 0}}); }).find("waypoints[1].t_s"), std::string::npos);
  EXPECT_NE(msg([] { make_waypoints(kLm, {{0, 0, 0}, {1, std::nan(""), 0}}); }).find("waypoints[1].phi_rad"), std::string::npos);
  EXPECT_NE(msg([] { make_waypoints(kLm, {{0, 0, 0}}); }).find("at least 2"), std::string::npos);
  EXPECT_NE(msg([] { make_lemniscate(kLm, {25.0, 500.0, 10.0}); }).find("workspace cone"), std::string::npos);
  EXPECT_NE(msg([] { make_lemniscate(kLm, {-1.0, 30.0, 10.0}); }).find("lemniscate.period_s"), std::string::npos);
  EXPECT_NE(msg([] { make_hold(kLm, 2.0, 0.0, 1.0); }).find("hold.phi_rad"), std::string::npos);
}

}  // namespace

namespace {
std::string limit_error(const Trajectory& t, const MotionLimits& l) {
  try {
    check_motion_limits(t, l, kTick, "trajectory");
  } catch (const hasel::InvalidArgument& e) {
    return e.what();
  }
  return "accepted";
}
}  // namespace

TEST(MotionLimits, TheEvaluationTrajectoriesPassTheDefaults) {
  const MotionLimits lim;
  EXPECT_EQ(limit_error(*make_lemniscate(kLm), lim), "accepted");
  EXPECT_EQ(limit_error(*make_star(kLm), lim), "accepted");  // polyline corners: a windowed step
  EXPECT_EQ(limit_error(*make_goto(kLm, {}, {0.5, -0.5}, 2.0), lim), "accepted");
}

TEST(MotionLimits, TooFastTooSharpOrTooLongIsRejectedNamingWhatAndWhen) {
  MotionLimits lim;
  // A 35 mm lemniscate in 1 s: ~220 mm/s peak.
  const auto fast = make_lemniscate(kLm, {1.0, 35.0, 15.0});
  const auto e = limit_error(*fast, lim);
  EXPECT_NE(e.find("trajectory.speed_mm_per_s"), std::string::npos) << e;
  EXPECT_NE(e.find("max_speed_mm_per_s"), std::string::npos) << e;
  EXPECT_NE(e.find("at t_s"), std::string::npos) << e;
  lim.max_speed_mm_per_s = 1000.0;
  const auto a = limit_error(*fast, lim);  // speed now fine; the lobes' curvature is not
  EXPECT_NE(a.find("trajectory.accel_mm_per_s2"), std::string::npos) << a;
  lim.max_duration_s = 10.0;
  EXPECT_NE(limit_error(*make_hold(kLm, 0, 0, 20.0), lim).find("trajectory.duration_s = 20"), std::string::npos);
}

TEST(MotionLimits, AStepInTheWaypointsIsRejected) {
  // 30 deg in 50 ms: far over both limits.
  const auto t = make_waypoints(kLm, {{0.0, 0.0, 0.0}, {0.05, 0.0, 0.5}, {1.0, 0.0, 0.5}});
  EXPECT_NE(limit_error(*t, {}).find("trajectory.speed_mm_per_s"), std::string::npos);
}

using namespace hasel::control;
using hasel::rotation_from_euler;
using hasel::tip_position_mm;

// ---- issue 11: what the loop executes ---------------------------------------------------------

TEST(MotionLimits, AShapeThatAliasesWithTheOldSamplingIsRejectedWhateverTheLeadIn) {
  // Issue 11 item 2: a 20 mm circle in 10 ms is 12 566 mm/s; sampled every 10 ms from a 2.000 s
  // lead-in it looked still and was accepted.
  for (double lead_in_s : {2.0, 2.003, 2.0025, 2.5}) {
    Sequenced seq(kLm, {0, 0}, make_circle(kLm, {0.01, 20.0, 0.0, 0.0}), lead_in_s, 0.0, 1);
    const auto e = limit_error(seq, {});
    EXPECT_NE(e.find("speed_mm_per_s"), std::string::npos) << "lead-in " << lead_in_s << ": " << e;
  }
  // A period of exactly one tick: every executed sample is the same point, but the shape is not still.
  Sequenced tick_period(kLm, {0, 0}, make_circle(kLm, {kTick, 20.0, 0.0, 0.0}), 2.0, 0.0, 1);
  EXPECT_NE(limit_error(tick_period, {}).find("speed_mm_per_s"), std::string::npos);
}

TEST(MotionLimits, WaypointsThatZigzagBetweenLoopTicksAreRejected) {
  // Issue 11 item 2: 5 ms apart, alternating 0 and +-0.78 rad; every 10 ms sample fell on a 0.
  std::vector<Waypoint> w;
  for (int k = 0; k <= 200; ++k) w.push_back({k * 0.005, k % 2 ? (k % 4 == 1 ? 0.78 : -0.78) : 0.0, 0.0});
  const auto t = make_waypoints(kLm, w);
  const auto e = limit_error(*t, {});
  EXPECT_NE(e.find("speed_mm_per_s"), std::string::npos) << e;
}

TEST(Workspace, EveryWayOfNamingAPoseIsCheckedAgainstTheCone) {
  // Issue 11 item 3: each angle within +-45 deg, but the tip 59.6 deg from rest.
  auto msg = [](auto f) {
    try { f(); } catch (const hasel::InvalidArgument& e) { return std::string(e.what()); }
    return std::string("accepted");
  };
  EXPECT_NEAR(workspace_angle_rad(0.78, 0.78) * 180 / std::numbers::pi, 59.6, 0.1);
  const auto h = msg([] { make_hold(kLm, 0.78, 0.78, 1.0); });
  EXPECT_NE(h.find("hold"), std::string::npos) << h;
  EXPECT_NE(h.find("workspace cone"), std::string::npos) << h;
  EXPECT_NE(msg([] { make_goto(kLm, {}, {0.78, -0.78}, 5.0); }).find("workspace cone"), std::string::npos);
  EXPECT_NE(msg([] { make_waypoints(kLm, {{0, 0, 0}, {5, -0.7, 0.7}}); }).find("waypoints[1]"), std::string::npos);
  // Inside the cone, at its edge along an axis, is accepted.
  EXPECT_EQ(msg([] { make_hold(kLm, 0.78, 0.0, 1.0); }), "accepted");
  // And what the loop executes is checked too: a trajectory (here a test's own) that leaves the
  // cone between valid end points is refused with the time.
  struct Outside final : Trajectory {
    double duration_s() const override { return 20.0; }
    TrajectoryPoint sample(double t) const override {
      TrajectoryPoint p;
      const double a = 1.0 * std::sin(std::numbers::pi * std::clamp(t, 0.0, 20.0) / 20.0);  // up to 57 deg, slowly
      p.p_mm = tip_position_mm(rotation_from_euler(0.0, a), kLm);
      p.v_mm_per_s = Eigen::Vector3d::Zero();
      return p;
    }
    std::string name() const override { return "outside"; }
  } outside;
  const auto e = limit_error(outside, {});
  EXPECT_NE(e.find("angle_from_rest_deg"), std::string::npos) << e;
  EXPECT_NE(e.find("at t_s"), std::string::npos) << e;
}

TEST(Workspace, AStarOutToTheConesEdgeIsAcceptedAndALeadInErrorNamesTheLeadIn) {
  // Regression (issue 11): a star of outer radius l_m (exactly the 45 deg edge) passed its own
  // check, then its lead-in refused it as "goto.phi_rad = 0.785398: must be within +-45 deg", a
  // field the request never had: the Euler round trip lands a few ulps past pi/4.
  StarSpec s;
  s.outer_radius_mm = 100.0;
  s.inner_radius_mm = 50.0;
  EXPECT_NO_THROW(Sequenced(100.0, {0.0, 0.0}, make_star(100.0, s), 2.0, 0.0, 1));
  // A lead-in that cannot be built names the lead-in, never "goto".
  try {
    Sequenced(100.0, {0.9, 0.0}, make_star(100.0, s), 2.0, 0.0, 1);
    ADD_FAILURE() << "a lead-in from 52 deg was accepted";
  } catch (const hasel::InvalidArgument& e) {
    EXPECT_EQ(std::string(e.what()).rfind("lead_in.from (where the arm is)", 0), 0u) << e.what();
  }
}

TEST(Waypoints, NegativeTimesAndGapsUnderAMillisecondAreRefusedNamingThePoint) {
  // Regression (issue 11): a first point at t_s -5 and a denormal gap (1e-310 s) were accepted.
  const auto message = [](const std::vector<Waypoint>& w) {
    try {
      make_waypoints(100.0, w);
    } catch (const hasel::InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(message({{-5.0, 0, 0}, {1.0, 0.1, 0}}).find("waypoints[0].t_s = -5"), std::string::npos)
      << message({{-5.0, 0, 0}, {1.0, 0.1, 0}});
  const std::string tiny = message({{0.0, 0, 0}, {1e-310, 0.1, 0}, {2.0, 0, 0}});
  EXPECT_NE(tiny.find("waypoints[1].t_s"), std::string::npos) << tiny;
  EXPECT_NE(tiny.find("at least 1 ms"), std::string::npos) << tiny;
  EXPECT_EQ(message({{0.0, 0, 0}, {0.001, 0.0001, 0}, {2.0, 0, 0}}), "accepted");  // exactly 1 ms is fine
}

TEST(Waypoints, BinarySearchGivesTheSameReferenceAsAScan) {
  // Issue 11 item 8: sample() no longer scans from the first point. Same answers on random times.
  std::mt19937 g(7);
  std::uniform_real_distribution<double> u(-0.3, 0.3), dt(0.001, 0.2);
  std::vector<Waypoint> w;
  double t = 1.5;
  for (int i = 0; i < 500; ++i) w.push_back({t += dt(g), u(g), u(g)});
  const auto tr = make_waypoints(kLm, w);
  for (std::size_t i = 0; i < w.size(); ++i) {  // through every point, and between them
    const auto s = tr->sample(w[i].t_s - w.front().t_s);
    ASSERT_NEAR(s.phi_rad, w[i].phi_rad, 1e-9) << i;
    ASSERT_NEAR(s.theta_rad, w[i].theta_rad, 1e-9) << i;
  }
  // Between points the value lies between the Hermite's neighbours' range (no wrong segment).
  for (std::size_t i = 0; i + 1 < w.size(); ++i) {
    const auto s = tr->sample(0.5 * (w[i].t_s + w[i + 1].t_s) - w.front().t_s);
    const double lo = std::min(w[i].phi_rad, w[i + 1].phi_rad) - 0.3, hi = std::max(w[i].phi_rad, w[i + 1].phi_rad) + 0.3;
    ASSERT_GE(s.phi_rad, lo) << i;
    ASSERT_LE(s.phi_rad, hi) << i;
  }
}

namespace {
/// Runs the limiter over `target(t)` at the loop's rate; returns the worst speed and acceleration
/// of its output, and the largest distance from the target at the end.
struct LimiterRun {
  double max_speed = 0, max_accel = 0, final_error = 0, max_off_sphere = 0;
  int limited_ticks = 0;
};
template <typename F>
LimiterRun run_limiter(ReferenceLimiter& lim, F target, double duration_s) {
  LimiterRun r;
  Eigen::Vector3d prev = Eigen::Vector3d::Zero(), prev_v = Eigen::Vector3d::Zero();
  const int n = static_cast<int>(duration_s / kTick);
  for (int k = 0; k <= n; ++k) {
    const Eigen::Vector3d tgt = target(k * kTick);
    const Eigen::Vector3d p = lim.step(tgt);
    r.max_off_sphere = std::max(r.max_off_sphere, std::abs(p.norm() - kLm));
    if (lim.limiting()) ++r.limited_ticks;
    if (k >= 1) {
      const Eigen::Vector3d v = (p - prev) / kTick;
      r.max_speed = std::max(r.max_speed, v.norm());
      if (k >= 2) r.max_accel = std::max(r.max_accel, (v - prev_v).norm() / kTick);
      prev_v = v;
    }
    prev = p;
    r.final_error = (p - tgt).norm();
  }
  return r;
}
}  // namespace

TEST(ReferenceLimiter, AJumpIsFollowedWithinTheLimitsAndReachedWithoutOvershoot) {
  ReferenceLimiter lim(kLm, kTick, {100.0, 1000.0});
  const Eigen::Vector3d rest(0, 0, -kLm), far = tip_position_mm(rotation_from_euler(0.0, 0.7), kLm);
  lim.reset(rest);
  double overshoot = 0;
  const auto r = run_limiter(lim, [&](double) { return far; }, 3.0);
  EXPECT_LE(r.max_speed, 100.0 * 1.001);
  EXPECT_LE(r.max_accel, 1000.0 * 1.01);
  EXPECT_LT(r.final_error, 1e-6) << "the target is reached";
  EXPECT_LT(r.max_off_sphere, 1e-9);
  // No overshoot: approaching from rest, the distance to the target only ever shrinks.
  lim.reset(rest);
  double last = (far - rest).norm();
  for (int k = 0; k < 600; ++k) {
    const double d = (lim.step(far) - far).norm();
    overshoot = std::max(overshoot, d - last);
    last = d;
  }
  EXPECT_LE(overshoot, 1e-9);
}

TEST(ReferenceLimiter, AValidatedTrajectoryPassesUnchanged) {
  // The lemniscate is well inside the limits: the limiter must not touch it.
  const auto l = make_lemniscate(kLm);
  ReferenceLimiter lim(kLm, kTick, {100.0, 1000.0});
  double worst_l = 0;
  int limited = 0;
  for (int k = 0; k <= 5000; ++k) {
    worst_l = std::max(worst_l, (lim.step(l->sample(k * kTick).p_mm) - l->sample(k * kTick).p_mm).norm());
    limited += lim.limiting() ? 1 : 0;
  }
  // It starts moving at 11.6 mm/s from t = 0, a velocity step: a few ticks of smoothing there,
  // then exactly the lemniscate.
  EXPECT_LT(worst_l, 0.1) << "mm from the lemniscate's reference";
  EXPECT_LT(limited, 20) << "of 5000 ticks";
  // The star's corners are velocity steps: a tick or two of smoothing each, never far off.
  const auto s = make_star(kLm);
  ReferenceLimiter lim2(kLm, kTick, {100.0, 1000.0});
  double worst = 0;
  for (int k = 0; k <= 8000; ++k) worst = std::max(worst, (lim2.step(s->sample(k * kTick).p_mm) - s->sample(k * kTick).p_mm).norm());
  EXPECT_LT(worst, 0.05) << "mm from the star's reference";
}

TEST(ReferenceLimiter, AnUnvalidatedShapeCannotDriveTheReferenceFasterThanTheLimits) {
  // The fast circle and the zigzag of item 2, fed straight to the limiter.
  const auto c = make_circle(kLm, {0.01, 20.0, 0.0, 0.0});
  ReferenceLimiter lim(kLm, kTick, {100.0, 1000.0});
  lim.reset(Eigen::Vector3d(0, 0, -kLm));
  auto r = run_limiter(lim, [&](double t) { return c->sample(std::fmod(t, 0.01)).p_mm; }, 2.0);
  EXPECT_LE(r.max_speed, 100.0 * 1.001);
  EXPECT_LE(r.max_accel, 1000.0 * 1.01);
  ReferenceLimiter lim2(kLm, kTick, {100.0, 1000.0});
  lim2.reset(Eigen::Vector3d(0, 0, -kLm));
  r = run_limiter(lim2, [&](double t) {
    const int k = static_cast<int>(std::lround(t / kTick));
    return tip_position_mm(rotation_from_euler(k % 2 ? (k % 4 == 1 ? 0.78 : -0.78) : 0.0, 0.0), kLm);
  }, 2.0);
  EXPECT_LE(r.max_speed, 100.0 * 1.001);
  EXPECT_LE(r.max_accel, 1000.0 * 1.01);
  EXPECT_THROW(ReferenceLimiter(kLm, kTick, {0.0, 1000.0}), hasel::InvalidArgument);
}

TEST(ReferenceLimiter, TheReferenceNeverLeavesTheWorkspaceCone) {
  // A target that sweeps out to 70 deg from rest (no validation in front): the reference stops at
  // the cone's edge on the same side, and comes back with the target.
  ReferenceLimiter lim(kLm, kTick, {100.0, 1000.0});
  lim.reset(Eigen::Vector3d(0, 0, -kLm));
  double worst_deg = 0, at_edge_deg = 0;
  for (int k = 0; k <= 4000; ++k) {
    const double a = 1.22 * std::sin(std::numbers::pi * k / 4000.0);
    const Eigen::Vector3d p = lim.step(tip_position_mm(rotation_from_euler(0.3 * a, a), kLm));
    worst_deg = std::max(worst_deg, workspace_angle_rad(p) * 180.0 / std::numbers::pi);
    if (k == 2000) at_edge_deg = workspace_angle_rad(p) * 180.0 / std::numbers::pi;
  }
  EXPECT_LE(worst_deg, 45.0 + 1e-6);
  EXPECT_GT(at_edge_deg, 44.9) << "held at the edge while the target was outside";
}

namespace {
// issue 13: what shoulderd judges a self-sensing run's reach by.
TEST(MotionLimits, TheSummaryGivesTheLargestAngleFromRestAndWhen) {
  const auto t = make_circle(kLm, {10.0, 70.0, 0.0, 0.0});  // atan(70 / 100) = 34.99 deg from rest
  MotionSummary seen;
  check_motion_limits(*t, MotionLimits{}, kTick, "trajectory", nullptr, &seen);
  EXPECT_NEAR(seen.max_angle_rad * 180.0 / M_PI, std::atan(0.7) * 180.0 / M_PI, 1e-6);
  EXPECT_GE(seen.max_angle_at_s, 0.0);
  EXPECT_LE(seen.max_angle_at_s, 10.0);
}
}  // namespace
