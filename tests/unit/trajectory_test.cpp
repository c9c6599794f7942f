#include <gtest/gtest.h>

#include <numbers>

#include "hasel/common/error.h"
#include "hasel/control/trajectory.h"

namespace {
using namespace hasel::control;
constexpr double kLm = 100.0;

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
    check_motion_limits(t, l, "trajectory");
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
