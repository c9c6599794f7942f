// Live setpoints (control/setpoint_follower.h): whatever a client sends, the reference the loop
// follows stays within speed, acceleration and jerk, stops on a setpoint, and never leaves its cone.
#include "hasel/control/setpoint_follower.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <numbers>
#include <random>

#include "hasel/common/error.h"
#include "hasel/common/rotation.h"

namespace hasel::control {
namespace {

constexpr double kLm = 100.0, kDt = 0.005;

Eigen::Vector3d tip(double phi, double theta) { return tip_position_mm(rotation_from_euler(phi, theta), kLm); }

/// The largest speed, acceleration and jerk of the filter's output, by finite differences of the
/// positions it gave (what the loop follows), and its largest angle from rest.
struct Envelope {
  double speed = 0, accel = 0, jerk = 0, angle = 0;
};

template <typename TargetAt>
Envelope run(SetpointFilter& f, int ticks, TargetAt target_at) {
  Envelope e;
  Eigen::Vector3d p0 = f.position_mm(), v0 = Eigen::Vector3d::Zero(), a0 = Eigen::Vector3d::Zero();
  for (int k = 0; k < ticks; ++k) {
    const Eigen::Vector3d p = f.step(target_at(k));
    const Eigen::Vector3d v = (p - p0) / kDt, a = (v - v0) / kDt, j = (a - a0) / kDt;
    e.speed = std::max(e.speed, v.norm());
    e.accel = std::max(e.accel, a.norm());
    if (k > 0) e.jerk = std::max(e.jerk, j.norm());
    e.angle = std::max(e.angle, workspace_angle_rad(p));
    EXPECT_NEAR(p.norm(), kLm, 1e-9) << "tick " << k;
    p0 = p;
    v0 = v;
    a0 = a;
  }
  return e;
}

TEST(SetpointFilter, AJumpyJoystickNeverExceedsSpeedAccelerationOrJerkAndNeverLeavesTheCone) {
  // Slow and fast limits, and setpoints anywhere (beyond the cone on purpose), each held for 1 to
  // 40 ticks: the envelope is the limits' whatever the seed.
  for (const SetpointLimits lim : {SetpointLimits{100.0, 1000.0, 50000.0, 40.0 * std::numbers::pi / 180.0},
                                   SetpointLimits{20.0, 200.0, 2000.0, 0.3}, SetpointLimits{400.0, 5000.0, 1e6, 0.785}})
    for (unsigned seed = 1; seed <= 4; ++seed) {
      SetpointFilter f(kLm, kDt, lim);
      f.reset(tip(0, 0));
      std::mt19937 rng(seed);
      std::uniform_real_distribution<double> angle(-0.9, 0.9);
      std::uniform_int_distribution<int> hold(1, 40);
      Eigen::Vector3d target = tip(0, 0);
      int left = 0;
      const auto e = run(f, 20000, [&](int) {
        if (left-- <= 0) {
          target = tip(angle(rng), angle(rng));
          left = hold(rng);
        }
        return target;
      });
      const std::string what = "limits " + std::to_string(lim.max_speed_mm_per_s) + " mm/s, seed " + std::to_string(seed);
      EXPECT_LE(e.speed, lim.max_speed_mm_per_s * (1 + 1e-9)) << what;
      EXPECT_LE(e.accel, lim.max_accel_mm_per_s2) << what;
      EXPECT_LE(e.jerk, lim.max_jerk_mm_per_s3) << what;
      EXPECT_LE(e.angle, lim.cone_half_angle_rad + 1e-9) << what;
      EXPECT_GT(e.speed, 0.5 * lim.max_speed_mm_per_s) << what << ": it should use the limits, not crawl";
    }
}

TEST(SetpointFilter, StopsOnASetpointWithoutOvershootAndStaysThere) {
  SetpointFilter f(kLm, kDt, {});
  f.reset(tip(0, 0));
  const Eigen::Vector3d goal = tip(0.0, 0.5);  // 50 mm along the sphere
  const Eigen::Vector3d start = f.position_mm();
  const Eigen::Vector3d dir = (goal - start).normalized();
  double furthest = 0.0;
  int arrived = -1, within = -1;
  for (int k = 0; k < 600; ++k) {
    const Eigen::Vector3d p = f.step(goal);
    furthest = std::max(furthest, (p - start).dot(dir));
    if (within < 0 && (p - goal).norm() < 0.05) within = k;
    if (arrived < 0 && (p - goal).norm() < 1e-9) arrived = k;
  }
  EXPECT_LE(furthest, (goal - start).dot(dir) + 0.05) << "overshot the setpoint";
  ASSERT_GE(arrived, 0) << "never arrived: " << (f.position_mm() - goal).norm() << " mm off";
  EXPECT_LT(within * kDt, 1.2) << "50 mm at 100 mm/s is 0.5 s, plus braking and the ramps";
  EXPECT_EQ(f.velocity_mm_per_s().norm(), 0.0);
}

TEST(SetpointFilter, ATargetOutsideItsConeIsFollowedToTheConesEdgeOnly) {
  SetpointLimits lim;
  lim.cone_half_angle_rad = 0.3;
  SetpointFilter f(kLm, kDt, lim);
  f.reset(tip(0, 0));
  for (int k = 0; k < 1000; ++k) f.step(tip(0.0, 0.7));
  EXPECT_NEAR(workspace_angle_rad(f.position_mm()), 0.3, 1e-6);
}

TEST(SetpointFilter, ANonFiniteTargetBrakesToAStop) {
  SetpointFilter f(kLm, kDt, {});
  f.reset(tip(0, 0));
  for (int k = 0; k < 60; ++k) f.step(tip(0.0, 0.6));
  ASSERT_GT(f.velocity_mm_per_s().norm(), 10.0);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (int k = 0; k < 400; ++k) EXPECT_TRUE(f.step({nan, 0.0, 0.0}).allFinite());
  EXPECT_LT(f.velocity_mm_per_s().norm(), 1e-6);
}

TEST(SetpointFilter, RefusesLimitsThatAreNotPositiveNamingTheField) {
  SetpointLimits lim;
  lim.max_jerk_mm_per_s3 = 0.0;
  try {
    SetpointFilter f(kLm, kDt, lim);
    FAIL() << "accepted a zero jerk limit";
  } catch (const hasel::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("max_jerk_mm_per_s3"), std::string::npos) << e.what();
  }
}

TEST(LiveTrajectory, FollowsTheMailboxAndHoldsWhereItCanStopWhenTheSetpointsStall) {
  auto box = std::make_shared<SetpointMailbox>();
  LiveTrajectory t(kLm, kDt, {}, {0.0, 0.0}, 3600.0, 0.2, box);
  t.begin_at(tip(0, 0));
  double s = 0.0;
  auto tick = [&] {
    t.advance(s);
    const auto p = t.sample(s);
    s += kDt;
    return p;
  };
  for (int k = 0; k < 20; ++k) EXPECT_NEAR((tick().p_mm - tip(0, 0)).norm(), 0.0, 1e-12) << "moved without a setpoint";
  // A stream of setpoints sweeping theta out at 0.5 rad/s, then silence.
  for (int k = 0; k < 100; ++k) {
    box->put(0.0, 0.0025 * k, std::chrono::steady_clock::now());
    tick();
  }
  EXPECT_EQ(box->used.load(), 100u);
  EXPECT_GE(box->last_latency_ns.load(), 0);
  EXPECT_FALSE(box->holding.load());
  const double moving = t.sample(s).v_mm_per_s.norm();
  ASSERT_GT(moving, 20.0);
  // 0.2 s later it holds, and it stops short of the last setpoint's direction no further than
  // its stopping distance: it never goes on to chase an out-of-date setpoint.
  for (int k = 0; k < 38; ++k) tick();
  EXPECT_FALSE(box->holding.load()) << "held before the 0.2 s";
  for (int k = 0; k < 200; ++k) tick();
  EXPECT_TRUE(box->holding.load());
  const auto held = t.sample(s);
  EXPECT_LT(held.v_mm_per_s.norm(), 1e-3);
  for (int k = 0; k < 100; ++k) EXPECT_NEAR((tick().p_mm - held.p_mm).norm(), 0.0, 1e-4) << "a hold moved";
  // A new setpoint ends the hold.
  box->put(0.0, 0.0, std::chrono::steady_clock::now());
  tick();
  EXPECT_FALSE(box->holding.load());
}

TEST(LiveTrajectory, NeverFollowsAMailboxValueThatIsNotAJointPose) {
  // The stream refuses these; the loop does not trust it. 1e39 rad is inf as a float, and a
  // non-finite pose once became the rest pose (admissible()'s fallback): the arm would have moved.
  auto box = std::make_shared<SetpointMailbox>();
  LiveTrajectory t(kLm, kDt, {}, {0.0, 0.0}, 3600.0, 10.0, box);
  t.begin_at(tip(0, 0));
  double s = 0.0;
  box->put(0.0, 0.3, std::chrono::steady_clock::now());
  for (int k = 0; k < 400; ++k, s += kDt) t.advance(s);
  const Eigen::Vector3d there = t.sample(s).p_mm;
  ASSERT_NEAR((there - tip(0.0, 0.3)).norm(), 0.0, 1e-3);
  for (const double bad : {1e39, std::numeric_limits<double>::quiet_NaN(), 2.0}) {
    box->put(bad, 0.0, std::chrono::steady_clock::now());
    for (int k = 0; k < 200; ++k, s += kDt) t.advance(s);
    EXPECT_NEAR((t.sample(s).p_mm - there).norm(), 0.0, 1e-3) << "followed phi = " << bad;
  }
}

TEST(SetpointMailbox, KeepsTheNewestSetpointToFloatPrecision) {
  SetpointMailbox box;
  double phi = 1, theta = 1;
  std::uint64_t n = 7;
  std::int64_t ns = 0;
  EXPECT_FALSE(box.get(phi, theta, n, ns));
  box.put(0.1234567, -0.7654321, std::chrono::steady_clock::now());
  box.put(-0.3, 0.25, std::chrono::steady_clock::now());
  ASSERT_TRUE(box.get(phi, theta, n, ns));
  EXPECT_EQ(n, 2u);
  EXPECT_NEAR(phi, -0.3, 1e-7);  // 1e-7 rad is 10 nm at l_m = 100 mm
  EXPECT_NEAR(theta, 0.25, 1e-7);
}

TEST(LiveTrajectory, AStallWhileItStillChasesTheLastSetpointNeverHoldsPastIt) {
  // A joystick swept to 30 deg in 0.3 s, then silence: the filter is still on its way, at speed;
  // its stopping point along that speed lies 0.84 deg past the setpoint (measured before the
  // fix), and the hold is the setpoint.
  auto box = std::make_shared<SetpointMailbox>();
  LiveTrajectory t(kLm, kDt, {}, {0.0, 0.0}, 3600.0, 0.2, box);
  t.begin_at(tip(0, 0));
  double s = 0.0, furthest = 0.0;
  for (int k = 0; k < 400; ++k) {
    if (k < 60) box->put(0.0, 0.5236 * (k + 1) / 60.0, std::chrono::steady_clock::now());
    t.advance(s);
    furthest = std::max(furthest, workspace_angle_rad(t.sample(s).p_mm));
    s += kDt;
  }
  EXPECT_TRUE(box->holding.load());
  EXPECT_LE(furthest, 0.5236 + 1e-6) << "the hold went past the last setpoint";
}

}  // namespace
}  // namespace hasel::control
