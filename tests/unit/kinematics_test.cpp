#include <gtest/gtest.h>

#include <numbers>

#include "hasel/common/rotation.h"
#include "hasel/control/kinematics.h"
#include "hasel/rig/rig_loop.h"

namespace {
using hasel::PerChannel;
using hasel::control::tendon_map;
constexpr double kDeg = std::numbers::pi / 180.0;

Eigen::Vector3d tip(double phi, double theta) {
  return hasel::tip_position_mm(hasel::rotation_from_euler(phi, theta), 100.0);
}

TEST(TendonMap, GivesQtOnEveryTendonAtRest) {
  const PerChannel q = tendon_map(Eigen::Vector3d(0, 0, -100));
  for (double v : q) EXPECT_NEAR(v, 3.75, 1e-12);
}

TEST(TendonMap, MirrorsEachPairUnderItsOwnAxis) {
  for (double a : {5.0, 15.0, 30.0}) {
    const PerChannel p = tendon_map(tip(a * kDeg, 0.0)), m = tendon_map(tip(-a * kDeg, 0.0));
    EXPECT_NEAR(p[0], m[1], 1e-12);  // phi1(+phi) == phi2(-phi)
    EXPECT_NEAR(p[1], m[0], 1e-12);
    EXPECT_NEAR(p[2], p[3], 1e-12);  // the theta pair is symmetric when only phi moves
    const PerChannel tp = tendon_map(tip(0.0, a * kDeg)), tm = tendon_map(tip(0.0, -a * kDeg));
    EXPECT_NEAR(tp[2], tm[3], 1e-12);
    EXPECT_NEAR(tp[0], tp[1], 1e-12);
  }
}

TEST(TendonMap, ContractingAMuscleMovesTowardItsOwnPositiveAngle) {
  // Negative feedback needs q_phi1 to grow with phi and q_theta1 with theta.
  EXPECT_GT(tendon_map(tip(10 * kDeg, 0))[0], 3.75);
  EXPECT_LT(tendon_map(tip(10 * kDeg, 0))[1], 3.75);
  EXPECT_GT(tendon_map(tip(0, 10 * kDeg))[2], 3.75);
  EXPECT_LT(tendon_map(tip(0, 10 * kDeg))[3], 3.75);
}

TEST(Rotation, EulerRoundTripsOverTheWorkspace) {
  for (double phi = -80; phi <= 80; phi += 10)
    for (double theta = -80; theta <= 80; theta += 10) {
      const auto e = hasel::euler_from_rotation(hasel::rotation_from_euler(phi * kDeg, theta * kDeg));
      EXPECT_NEAR(e.phi_rad, phi * kDeg, 1e-12);
      EXPECT_NEAR(e.theta_rad, theta * kDeg, 1e-12);
      const auto f = hasel::euler_from_tip(tip(phi * kDeg, theta * kDeg));
      EXPECT_NEAR(f.phi_rad, phi * kDeg, 1e-12);
      EXPECT_NEAR(f.theta_rad, theta * kDeg, 1e-12);
    }
}

TEST(Rotation, MatchesThePaperEulerFormulas) {
  const Eigen::Matrix3d R = hasel::rotation_from_euler(0.3, -0.2);
  EXPECT_NEAR(std::atan2(R(2, 1), R(2, 2)), 0.3, 1e-12);
  EXPECT_NEAR(std::atan2(-R(2, 0), std::hypot(R(2, 1), R(2, 2))), -0.2, 1e-12);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
  EXPECT_TRUE((R * R.transpose()).isIdentity(1e-12));
}

}  // namespace
