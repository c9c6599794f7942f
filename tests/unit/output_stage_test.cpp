#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "hasel/common/error.h"
#include "hasel/safety/output_stage.h"
#include "hasel/safety/supervisor.h"

namespace {
using namespace hasel;
using safety::OutputConfig;
using safety::OutputStage;

// A fake amplifier bank that records every write: the property observer of the output path.
class RecordingAmps final : public drivers::AmplifierOutputs {
 public:
  RecordingAmps() {
    for (auto& i : info_) i = {"fake", 1000.0, 10.0, 100.0, 10.0};
    info_[0].gain_V_per_V = 2000.0;
  }
  const drivers::AmplifierInfo& info(Channel ch) const override { return info_[static_cast<std::size_t>(ch)]; }
  bool write(const drivers::AmplifierCommand& c) override {
    writes.push_back(c.input_V());
    return !fail;
  }
  drivers::AmplifierStatus status(Channel) const override { return {}; }
  void emergency_zero() noexcept override {}
  std::vector<PerChannel> writes;
  bool fail = false;

 private:
  std::array<drivers::AmplifierInfo, kNumChannels> info_{};
};

OutputConfig config(double limit_kV = 5.0, double slew = 100.0) {
  OutputConfig c;
  for (auto& ch : c.channel) ch = {limit_kV, slew};
  c.tick_s = 0.005;
  return c;
}

TEST(OutputStage, WritesZeroOnConstruction) {
  RecordingAmps amps;
  OutputStage out(amps, config());
  ASSERT_EQ(amps.writes.size(), 1u);
  for (double v : amps.writes[0]) EXPECT_EQ(v, 0.0);
}

TEST(OutputStage, NonFiniteRequestsBecomeZeroAndAreReported) {
  RecordingAmps amps;
  OutputStage out(amps, config());
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const auto rep = out.apply({nan, inf, -inf, 0.2}, true);
  EXPECT_TRUE(rep.non_finite[0] && rep.non_finite[1] && rep.non_finite[2]);
  EXPECT_FALSE(rep.non_finite[3]);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(out.commanded_kV()[i], 0.0);
  EXPECT_TRUE(rep.any_fault());
}

TEST(OutputStage, ClampsToTheLimitAndNeverBelowZero) {
  RecordingAmps amps;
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
  RecordingAmps amps;
  OutputStage out(amps, config(5.0, 20.0));  // 0.1 kV per 5 ms tick
  for (int k = 0; k < 100; ++k) {
    const double before = out.commanded_kV()[2];
    out.apply({0, 0, 5.0, 0}, true);
    EXPECT_LE(out.commanded_kV()[2] - before, 0.1 + 1e-12);
  }
  EXPECT_DOUBLE_EQ(out.commanded_kV()[2], 5.0);
}

TEST(OutputStage, HvNotAllowedMeansZeroAtOnce) {
  RecordingAmps amps;
  OutputStage out(amps, config(5.0, 1e6));
  out.apply({3, 3, 3, 3}, true);
  out.apply({3, 3, 3, 3}, false);
  for (double v : amps.writes.back()) EXPECT_EQ(v, 0.0);
}

TEST(OutputStage, RampDownFollowsTheDischargeRate) {
  RecordingAmps amps;
  OutputStage out(amps, config(5.0, 1e6));
  out.apply({5, 5, 5, 5}, true);
  out.ramp_down(20.0);
  EXPECT_NEAR(out.commanded_kV()[0], 4.9, 1e-12);
}

TEST(OutputStage, RefusesALimitAboveTheCompiledCeiling) {
  RecordingAmps amps;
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

TEST(Supervisor, StartsDisarmedAndOnlyPassesRequestsWhenArmed) {
  RecordingAmps amps;
  safety::SupervisorConfig cfg;
  cfg.output = config(5.0, 1e6);
  safety::Supervisor sup(amps, cfg);
  EXPECT_EQ(sup.state(), safety::SupervisorState::kDisarmed);
  sup.tick({3, 3, 3, 3});
  for (double v : sup.commanded_kV()) EXPECT_EQ(v, 0.0);
  ASSERT_TRUE(sup.arm());
  sup.tick({3, 3, 3, 3});
  EXPECT_DOUBLE_EQ(sup.commanded_kV()[1], 3.0);
}

TEST(Supervisor, ANonFiniteRequestLatchesAFaultUntilReset) {
  RecordingAmps amps;
  safety::SupervisorConfig cfg;
  cfg.output = config(5.0, 1e6);
  safety::Supervisor sup(amps, cfg);
  sup.arm();
  sup.tick({1, 1, 1, 1});
  sup.tick({1, std::nan(""), 1, 1});
  EXPECT_EQ(sup.state(), safety::SupervisorState::kFault);
  EXPECT_FALSE(sup.arm());
  for (int k = 0; k < 100; ++k) sup.tick({1, 1, 1, 1});
  for (double v : sup.commanded_kV()) EXPECT_EQ(v, 0.0);  // ramped down at the discharge rate
  EXPECT_EQ(sup.state(), safety::SupervisorState::kFault);
  EXPECT_TRUE(sup.reset_fault());
  EXPECT_TRUE(sup.arm());
}

TEST(Supervisor, StopRampsToZeroThenDisarms) {
  RecordingAmps amps;
  safety::SupervisorConfig cfg;
  cfg.output = config(5.0, 1e6);
  cfg.discharge_rate_kV_per_s = 20.0;
  safety::Supervisor sup(amps, cfg);
  sup.arm();
  sup.tick({2, 2, 2, 2});
  sup.stop();
  int ticks = 0;
  while (sup.state() == safety::SupervisorState::kStopping && ticks < 1000) { sup.tick({2, 2, 2, 2}); ++ticks; }
  EXPECT_EQ(sup.state(), safety::SupervisorState::kDisarmed);
  EXPECT_EQ(ticks, 20);  // 2 kV at 0.1 kV per tick
}

}  // namespace
