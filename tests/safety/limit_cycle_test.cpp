// Limit cycles (issue 11, item 4). With a 25 ms hydraulic lag added to every HASEL, our controller
// on mocap falls into a large limit cycle. The tracking check (40 mm for 2 s in a row) resets on
// every swing; the oscillation check (the error's standard deviation over a window) and the
// saturation check (antagonists trading places at the limit) must latch it within 1 s. All in
// virtual time.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <numbers>
#include <vector>

#include "hasel/common/error.h"
#include "hasel/experiments/protocol.h"
#include "hasel/safety/supervisor.h"
#include "support/supervisor_rig.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using safety::SupervisorState;

struct Rig : test_support::SupervisorRig {
  safety::TickInputs healthy() const override {
    auto in = SupervisorRig::healthy();
    in.tracking_active = true;
    return in;
  }
  void run() { ASSERT_TRUE(arm_and_run()); }
};

TEST(LimitCycle, SwingingTrackingErrorLatchesOscillationWithinOneSecond) {
  // A 3 Hz swing of 0..100 mm: above 40 mm for a quarter second at a time, so the 2 s tracking check
  // never trips; its standard deviation over 1 s is ~31 mm.
  Rig r;
  r.run();
  int ticks = 0;
  for (; ticks < 2000 && r.sup.state() == SupervisorState::kRunning; ++ticks) {
    auto in = r.healthy();
    in.tracking_error_mm = 100.0 * std::abs(std::sin(std::numbers::pi * 3.0 * 0.005 * ticks));
    r.tick({2, 2, 2, 2}, in);
  }
  EXPECT_EQ(r.sup.latched().code, FaultCode::kOscillation) << "state " << to_string(r.sup.state()) << " after "
                                                            << ticks << " ticks";
  EXPECT_LE(ticks, 200) << "latched after " << ticks * 0.005 << " s";
  EXPECT_GT(r.sup.latched().value, r.sup.config().thresholds.oscillation_swing_mm);
  // The cause is gone once the run is (state Fault: nothing tracks), so a reset is accepted.
  r.tick({}, r.healthy());
  EXPECT_TRUE(r.sup.reset("test").ok);
}

TEST(LimitCycle, SteadyErrorAndAShortTransientDoNotLatch) {
  Rig r;
  r.run();
  for (int k = 0; k < 2000; ++k) {
    auto in = r.healthy();
    // 30 mm steady (the tracking check's business, below its bound), plus one 0.1 s excursion to
    // 70 mm: the standard deviation over 1 s peaks at 12 mm.
    in.tracking_error_mm = (k > 1000 && k < 1020) ? 70.0 : 30.0;
    r.tick({2, 2, 2, 2}, in);
  }
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning) << to_string(r.sup.latched().code);
}

TEST(LimitCycle, AntagonistsAlternatingAtTheLimitLatchSaturationWithinOneSecond) {
  Rig r;
  r.run();
  int ticks = 0;
  for (; ticks < 2000 && r.sup.state() == SupervisorState::kRunning; ++ticks) {
    const bool first = std::sin(2.0 * std::numbers::pi * 3.0 * 0.005 * ticks) > 0.0;  // 3 Hz bang-bang
    auto in = r.healthy();
    r.tick(first ? PerChannel{5.5, 0, 2, 2} : PerChannel{0, 5.5, 2, 2}, in);
  }
  EXPECT_EQ(r.sup.latched().code, FaultCode::kSaturation) << "state " << to_string(r.sup.state());
  EXPECT_EQ(r.sup.latched().channel, 0);  // the phi pair
  EXPECT_LE(ticks, 200) << "latched after " << ticks * 0.005 << " s";
}

TEST(LimitCycle, OneSideHeldAtTheLimitIsNotAnAlternation) {
  Rig r;
  r.run();
  for (int k = 0; k < 1000; ++k) r.tick({5.5, 0, 2, 2}, r.healthy());
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning) << to_string(r.sup.latched().code);
}

TEST(LimitCycle, ThresholdsAreValidatedAtConfiguration) {
  test_support::FakeAmplifiers amps;
  auto bad = [&](auto edit) {
    safety::SupervisorConfig c;
    edit(c.thresholds);
    EXPECT_THROW(safety::Supervisor(amps, c), InvalidArgument);
  };
  bad([](safety::SafetyThresholds& t) { t.oscillation_window_s = 0.0; });
  bad([](safety::SafetyThresholds& t) { t.oscillation_window_s = 60.0; });
  bad([](safety::SafetyThresholds& t) { t.oscillation_swing_mm = -1.0; });
  bad([](safety::SafetyThresholds& t) { t.oscillation_swing_mm = std::nan(""); });
  bad([](safety::SafetyThresholds& t) { t.saturation_fraction = 1.5; });
  bad([](safety::SafetyThresholds& t) { t.saturation_window_s = 0.0; });
  bad([](safety::SafetyThresholds& t) { t.saturation_alternations = 1; });
  bad([](safety::SafetyThresholds& t) { t.saturation_alternations = 1000; });
}

// The loop in virtual time on the perturbed plant: calibrated on the paper's plant, then run on
// HASELs that got slower, with a 25 ms extra hydraulic lag (drivers/sim HaselParams::extra_lag_s),
// ff-pi on mocap, the lemniscate. The
// onset is the first tick whose true tip error exceeds the tracking check's 40 mm (from the CSV).
TEST(LimitCycle, LaggedPlantLimitCycleLatchesWithinOneSecondOfItsOnset) {
  auto cfg = experiments::default_protocol_config(1);
  const auto cal = experiments::run_calibration(cfg);
  for (auto& h : cfg.rig.hasel) h.extra_lag_s = 0.025;
  cfg.out_dir = ::testing::TempDir() + "limit_cycle_run_" + std::to_string(::getpid());
  const auto r = experiments::run_track(cfg, cal, "lemniscate", rig::Feedback::kMocap, experiments::ControllerKind::kFfPi, 300);
  ASSERT_TRUE(r.fault == "oscillation" || r.fault == "saturation")
      << "latched " << r.fault << " at " << r.fault_t_s << " s; RMSE " << r.rmse_mm << " mm, max error " << r.max_error_mm
      << " mm";
  std::ifstream csv(r.csv_path);
  ASSERT_TRUE(csv) << r.csv_path;
  // The columns by name (docs/DATA.md): the reference and the true tip.
  std::string line;
  std::getline(csv, line);
  std::vector<std::string> header;
  for (std::stringstream hs(line); std::getline(hs, line, ',');) header.push_back(line);
  const auto col = [&](const char* name) {
    const auto it = std::find(header.begin(), header.end(), name);
    EXPECT_NE(it, header.end()) << "no column " << name << " in " << r.csv_path;
    return static_cast<std::size_t>(it - header.begin());
  };
  const std::size_t t = col("t_s"), rx = col("reference_x_mm"), tx = col("truth_x_mm");
  double first_t = 0, onset_t = 0;
  bool first = true, onset = false;
  while (std::getline(csv, line) && !onset) {
    std::vector<std::string> f;
    for (std::stringstream ss(line); std::getline(ss, line, ',');) f.push_back(line);
    ASSERT_EQ(f.size(), header.size()) << "a row of " << r.csv_path;
    const auto v = [&](std::size_t i) { return std::stod(f[i]); };
    if (first) first_t = v(t), first = false;
    const double e = std::hypot(v(rx) - v(tx), v(rx + 1) - v(tx + 1), v(rx + 2) - v(tx + 2));
    if (e > cfg.supervisor.thresholds.tracking_error_mm) onset_t = v(t), onset = true;
  }
  ASSERT_TRUE(onset) << "the true error never exceeded the bound";
  const double latch_t = r.fault_t_s + first_t;  // the fault's rig time counts from the CSV's first row
  EXPECT_GE(latch_t, onset_t) << "latched before the arm left the bound: a false trip";
  EXPECT_LE(latch_t - onset_t, 1.0) << "onset at " << onset_t << " s, latched at " << latch_t << " s";
}

}  // namespace
