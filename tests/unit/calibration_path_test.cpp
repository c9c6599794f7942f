// The calibration paths cover the workspace cone and stay valid (issue 13): what shoulderd's
// Calibrate validates (check_motion_limits on the samples the loop executes) must pass for every
// duration and seed a client may ask for, or a Calibrate is refused for the path's own overshoot.
#include <gtest/gtest.h>

#include <numbers>

#include "hasel/control/trajectory.h"
#include "hasel/experiments/protocol.h"

namespace hasel::experiments {
namespace {

constexpr double kTick_s = 0.005;
constexpr double kDeg = 180.0 / std::numbers::pi;

double max_angle_deg(const std::vector<control::Waypoint>& w, double duration_s) {
  auto all = w;
  all.push_back({duration_s + kLiveCalibrationRest_s, 0.0, 0.0});  // as Runtime::start_calibration
  const auto t = control::make_waypoints(100.0, all);
  control::MotionSummary seen;
  control::check_motion_limits(*t, control::MotionLimits{}, kTick_s, "calibration", nullptr, &seen);
  return seen.max_angle_rad * kDeg;
}

// Regression: a 40 s Calibrate was refused at 45.0012 deg, t = 27.9 s: the hops' spline
// overshoots between waypoints, and hops 1 deg inside the edge left too little room.
TEST(LiveCalibrationPath, IsValidAndReachesTheConesEdgeForEveryDurationAndSeed) {
  for (const double duration_s : {20.0, 25.0, 30.0, 40.0, 60.0, 90.0, 120.0, 300.0, 1200.0}) {
    for (std::uint64_t seed = 0; seed < 20; ++seed) {  // 1 s here; more under ASan in CI
      double a = 0.0;
      try {
        a = max_angle_deg(live_calibration_waypoints(100.0, duration_s, seed), duration_s);
      } catch (const std::exception& e) {
        ADD_FAILURE() << "duration " << duration_s << " s, seed " << seed << ": " << e.what();
        continue;
      }
      EXPECT_GT(a, 44.5) << "duration " << duration_s << " s, seed " << seed << ": the path reaches only " << a << " deg";
    }
  }
}

TEST(LiveCalibrationPath, FollowsANarrowerCoverage) {
  const auto c = CalibrationCoverage::of(25.0);
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    const double a = max_angle_deg(live_calibration_waypoints(100.0, 60.0, seed, c), 60.0);
    EXPECT_GT(a, 24.5) << seed;
    EXPECT_LT(a, 25.5) << seed;
  }
}

}  // namespace
}  // namespace hasel::experiments
