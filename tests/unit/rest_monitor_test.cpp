// rig::RestMonitor: when an Arm may go ahead (the arm hangs still).
#include <gtest/gtest.h>

#include <cmath>

#include "hasel/rig/rest_monitor.h"

namespace {
using hasel::rig::RestMonitor;
constexpr double kTick = 0.0005;
const Eigen::Vector3d kRest(0.0, 0.0, -100.0);

// Drives `m` for `seconds` from `t` with the tip at `tip(t)`; returns the time reached.
template <class Tip>
double drive(RestMonitor& m, double t, double seconds, Tip tip, bool mocap = true, bool zero = true) {
  for (const double end = t + seconds; t < end; t += kTick) m.update(t, zero, mocap, tip(t));
  return t;
}
}  // namespace

TEST(RestMonitor, AnArmSwingingBackToRestIsNotStillUntilItStaysInsideTheBandForStillS) {
  // A swing of 10 mm decaying with a 0.3 s time constant at the hanging arm's ~0.6 s period, as
  // after a ramp-down from the cone's edge, plus the mocap's 0.05 mm of noise.
  RestMonitor m;
  auto swing = [](double t) {
    const double a = 10.0 * std::exp(-t / 0.3) * std::cos(2.0 * M_PI * t / 0.6);
    return Eigen::Vector3d(kRest + Eigen::Vector3d(a, 0.05 * std::sin(977.0 * t), 0.0));
  };
  double t = 0.0, first_still = -1.0;
  for (; t < 3.0; t += kTick) {
    m.update(t, true, true, swing(t));
    if (first_still < 0 && m.at_rest(t)) first_still = t;
  }
  // The swing's amplitude falls below the 1 mm band's half-width at ~0.9 s; still 0.3 s later.
  ASSERT_GT(first_still, 0.0) << "the arm never counted as still";
  EXPECT_GT(first_still, 0.8) << "a 10 mm swing counted as still after " << first_still << " s";
  EXPECT_LT(first_still, 1.6) << "a settled arm waited until " << first_still << " s";
  EXPECT_TRUE(m.seen(t));
}

TEST(RestMonitor, AnArmHeldStillOffRestIsStillAndAStepRestartsTheCount) {
  RestMonitor m;
  const Eigen::Vector3d off = kRest + Eigen::Vector3d(4.0, -3.0, 0.0);  // friction holds it 5 mm off
  double t = drive(m, 0.0, 0.29, [&](double) { return off; });
  EXPECT_FALSE(m.at_rest(t)) << "0.29 s of 0.3 s";
  t = drive(m, t, 0.02, [&](double) { return off; });
  EXPECT_TRUE(m.at_rest(t));
  t = drive(m, t, kTick, [&](double) { return Eigen::Vector3d(off + Eigen::Vector3d(1.5, 0.0, 0.0)); });
  EXPECT_FALSE(m.at_rest(t)) << "a 1.5 mm step left the still band";
  EXPECT_NEAR(m.last_move_mm(), 1.5, 1e-9);
  EXPECT_LT(m.still_for_s(t), 0.01);
}

TEST(RestMonitor, WithoutMocapTheOutputsMustHaveHeldZeroVoltsForWithoutMocapS) {
  RestMonitor m;
  auto tip = [](double) { return kRest; };
  double t = drive(m, 0.0, 1.0, tip, /*mocap=*/false, /*zero=*/false);  // a ramp-down, unseen
  EXPECT_FALSE(m.at_rest(t));
  EXPECT_FALSE(m.seen(t));
  t = drive(m, t, 1.9, tip, false, true);
  EXPECT_FALSE(m.at_rest(t)) << "1.9 s at 0 V of the 2 s needed";
  EXPECT_NEAR(m.needed_s(t), 2.0, 1e-12);
  t = drive(m, t, 0.2, tip, false, true);
  EXPECT_TRUE(m.at_rest(t));
  // Mocap back after a gap: the anchor starts afresh, and the arm must be seen still again.
  t = drive(m, t, kTick, tip, true, true);
  EXPECT_TRUE(m.seen(t));
  EXPECT_FALSE(m.at_rest(t)) << "one frame does not show an arm still";
  t = drive(m, t, 0.31, tip, true, true);
  EXPECT_TRUE(m.at_rest(t));
}
