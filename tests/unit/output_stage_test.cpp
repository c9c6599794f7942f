#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "hasel/common/error.h"
#include "hasel/safety/output_stage.h"
#include "hasel/safety/supervisor.h"
#include "support/fake_amplifiers.h"

namespace {
using namespace hasel;
using safety::OutputConfig;
using safety::OutputStage;


OutputConfig config(double limit_kV = 5.0, double slew = 100.0) {
  OutputConfig c;
  for (auto& ch : c.channel) ch = {limit_kV, slew};
  c.tick_s = 0.005;
  return c;
}

TEST(OutputStage, WritesZeroOnConstruction) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config());
  ASSERT_EQ(amps.writes.size(), 1u);
  for (double v : amps.writes[0]) EXPECT_EQ(v, 0.0);
}

TEST(OutputStage, NonFiniteRequestsBecomeZeroAndAreReported) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config());
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const auto rep = out.apply({nan, inf, -inf, 0.2}, true);
  EXPECT_TRUE(rep.non_finite[0] && rep.non_finite[1] && rep.non_finite[2]);
  EXPECT_FALSE(rep.non_finite[3]);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(out.commanded_kV()[i], 0.0);
  EXPECT_TRUE(rep.any_fault());
}

TEST(OutputStage, ClampsToTheLimitAndNeverBelowZero) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config(4.0, 1e6));
  const auto rep = out.apply({9.0, -3.0, 4.0, 1e300}, true);
  EXPECT_DOUBLE_EQ(out.commanded_kV()[0], 4.0);
  EXPECT_DOUBLE_EQ(out.commanded_kV()[1], 0.0);
  EXPECT_DOUBLE_EQ(out.commanded_kV()[3], 4.0);
  EXPECT_TRUE(rep.clamped[0] && rep.clamped[1] && !rep.clamped[2]);
  // Unit conversion through each channel's gain: 4 kV at 2000 V/V is 2 V in.
  EXPECT_DOUBLE_EQ(amps.writes.back()[0], 2.0);
  EXPECT_DOUBLE_EQ(amps.writes.back()[1], 0.0);
  EXPECT_DOUBLE_EQ(amps.writes.back()[2], 4.0);
}

TEST(OutputStage, SlewLimitsEveryStep) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config(5.0, 20.0));  // 0.1 kV per 5 ms tick
  for (int k = 0; k < 100; ++k) {
    const double before = out.commanded_kV()[2];
    out.apply({0, 0, 5.0, 0}, true);
    EXPECT_LE(out.commanded_kV()[2] - before, 0.1 + 1e-12);
  }
  EXPECT_DOUBLE_EQ(out.commanded_kV()[2], 5.0);
}

TEST(OutputStage, HvNotAllowedMeansZeroAtOnce) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config(5.0, 1e6));
  out.apply({3, 3, 3, 3}, true);
  out.apply({3, 3, 3, 3}, false);
  for (double v : amps.writes.back()) EXPECT_EQ(v, 0.0);
}

TEST(OutputStage, RampDownFollowsTheDischargeRate) {
  test_support::FakeAmplifiers amps;
  OutputStage out(amps, config(5.0, 1e6));
  out.apply({5, 5, 5, 5}, true);
  out.ramp_down(20.0);
  EXPECT_NEAR(out.commanded_kV()[0], 4.9, 1e-12);
}

TEST(OutputStage, RefusesALimitAboveTheCompiledCeiling) {
  test_support::FakeAmplifiers amps;
  try {
    OutputStage out(amps, config(6.0));
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("channels.phi1.limit_kV = 6"), std::string::npos) << e.what();
  }
  auto bad = config();
  bad.channel[3].slew_kV_per_s = 0.0;
  EXPECT_THROW(OutputStage(amps, bad), InvalidArgument);
}

// Healthy inputs: what a working rig reports every tick.
safety::TickInputs healthy(std::uint64_t tick) {
  safety::TickInputs in;
  in.tick = tick;
  in.t_s = 0.005 * static_cast<double>(tick);
  in.first_sample = 1000 * tick;
  in.num_samples = in.expected_samples = 1000;
  in.sensing_V = {3.0, 3.0, 3.0, 3.0};
  return in;
}

struct Sup {
  Sup() : sup(amps, [] { safety::SupervisorConfig c; c.output = config(5.0, 1e6); c.discharge_rate_kV_per_s = 20.0; return c; }()) {}
  safety::OutputReport tick(const PerChannel& r) { return sup.tick(r, healthy(t++)); }
  void arm() {
    ASSERT_TRUE(sup.arm(false, false).ok);
    while (sup.state() == safety::SupervisorState::kArming) tick({0, 0, 0, 0});
    ASSERT_EQ(sup.state(), safety::SupervisorState::kArmed);
  }
  test_support::FakeAmplifiers amps;
  safety::Supervisor sup;
  std::uint64_t t = 0;
};

TEST(Supervisor, StartsDisarmedAndOnlyPassesRequestsWhenArmed) {
  Sup s;
  EXPECT_EQ(s.sup.state(), safety::SupervisorState::kDisarmed);
  s.tick({3, 3, 3, 3});
  for (double v : s.sup.commanded_kV()) EXPECT_EQ(v, 0.0);
  s.arm();
  s.tick({3, 3, 3, 3});
  EXPECT_DOUBLE_EQ(s.sup.commanded_kV()[1], 3.0);
}

TEST(Supervisor, ArmingHoldsZeroUntilTheSelfTestPasses) {
  Sup s;
  ASSERT_TRUE(s.sup.arm(false, false).ok);
  for (int k = 0; k < 9; ++k) {
    s.tick({3, 3, 3, 3});
    EXPECT_EQ(s.sup.state(), safety::SupervisorState::kArming);
    for (double v : s.sup.commanded_kV()) EXPECT_EQ(v, 0.0);
  }
  s.tick({3, 3, 3, 3});
  EXPECT_EQ(s.sup.state(), safety::SupervisorState::kArmed);
  EXPECT_FALSE(Sup().sup.arm(true, false).ok);  // self-sensing without an estimator
}

TEST(Supervisor, ANonFiniteRequestLatchesAFaultUntilReset) {
  Sup s;
  s.arm();
  s.tick({1, 1, 1, 1});
  s.tick({1, std::nan(""), 1, 1});
  EXPECT_EQ(s.sup.state(), safety::SupervisorState::kFault);
  EXPECT_EQ(s.sup.latched().code, safety::FaultCode::kNonFiniteRequest);
  EXPECT_EQ(s.sup.latched().channel, 1);
  for (double v : s.sup.commanded_kV()) EXPECT_EQ(v, 0.0);  // immediate response: 0 in the same tick
  EXPECT_FALSE(s.sup.arm(false, false).ok);
  EXPECT_FALSE(s.sup.reset("").ok);          // a reset needs a reason
  EXPECT_FALSE(s.sup.reset("test").ok);      // the cause is still there: the last request was NaN
  s.tick({1, 1, 1, 1});
  EXPECT_EQ(s.sup.state(), safety::SupervisorState::kFault);  // finite again, but still latched
  EXPECT_TRUE(s.sup.reset("test").ok);
  EXPECT_TRUE(s.sup.arm(false, false).ok);
}

TEST(Supervisor, StopRampsToZeroThenDisarms) {
  Sup s;
  s.arm();
  s.tick({2, 2, 2, 2});
  s.sup.stop();
  int ticks = 0;
  while (s.sup.state() == safety::SupervisorState::kStopping && ticks < 1000) { s.tick({2, 2, 2, 2}); ++ticks; }
  EXPECT_EQ(s.sup.state(), safety::SupervisorState::kDisarmed);
  EXPECT_EQ(ticks, 20);  // 2 kV at 0.1 kV per tick
}

}  // namespace
