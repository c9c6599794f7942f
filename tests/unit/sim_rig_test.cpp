#include <gtest/gtest.h>

#include <cmath>

#include "hasel/common/error.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/drivers/sim/single_hasel_rig.h"
#include "hasel/experiments/protocol.h"
#include "hasel/safety/output_stage.h"

namespace {
using namespace hasel;
using namespace hasel::drivers::sim;

TEST(TableI, FitReproducesAllEightDisplacementsWithin3Percent) {
  const auto rows = experiments::run_table1(experiments::default_protocol_config(1));
  ASSERT_EQ(rows.size(), 8u);
  for (const auto& r : rows) EXPECT_LT(std::abs(r.error_pct), 3.0) << r.actuator << " " << r.load_g;
}

TEST(TableI, FitGivesTheStraightLineOfRigFacts) {
  HaselParams p;
  fit_to_table_i(p, kTableI[0]);
  EXPECT_NEAR(p.q_free_5kV_mm, 9.0, 0.1);   // rig-facts: q_free ~ 9.0 mm
  EXPECT_GT(p.F_block_5kV_N, 2.0);           // rig-facts: F_block ~ 2.0-2.3 N
  EXPECT_LT(p.F_block_5kV_N, 2.3);
  EXPECT_THROW(run_hanging_load_step(p, {}, 5.0, -1.0), InvalidArgument);
}

TEST(OpenLoopRange, ExceedsEightyDegreesOnEachAxis) {
  const auto r = experiments::run_open_loop(experiments::default_protocol_config(1));
  EXPECT_GT(r.phi_peak_to_peak_deg, 80.0);
  EXPECT_GT(r.theta_peak_to_peak_deg, 80.0);
}

struct Rig {
  explicit Rig(std::uint64_t stream = 0) : rig([&] { auto p = SimRigParams::paper_defaults(7); p.run_stream = stream; return p; }()),
        out(rig.amplifiers(), [] { safety::OutputConfig c; for (auto& ch : c.channel) ch = {5.5, 1000.0}; return c; }()) {
    rig.daq().allocate(block);
  }
  SimRig rig;
  safety::OutputStage out;
  drivers::SensingBlock block;
};

TEST(SimRig, SameSeedGivesIdenticalSamples) {
  Rig a, b;
  for (int k = 0; k < 20; ++k) {
    a.out.apply({3, 0, 1, 0}, true);
    b.out.apply({3, 0, 1, 0}, true);
    a.rig.daq().read_block(a.block);
    b.rig.daq().read_block(b.block);
    ASSERT_EQ(a.block.codes, b.block.codes);
  }
  Rig c(1);  // same rig, another run: other noise
  c.out.apply({3, 0, 1, 0}, true);
  c.rig.daq().read_block(c.block);
  a.rig.set_pose(0, 0);
  EXPECT_NE(c.block.codes, a.block.codes);
}

TEST(SimRig, BlocksCarryCounterTimestampAndTheExcitationPhase) {
  Rig r;
  r.rig.daq().read_block(r.block);
  r.rig.daq().read_block(r.block);
  EXPECT_EQ(r.block.first_sample, 1000u);
  EXPECT_EQ(r.block.timestamp, std::chrono::milliseconds(5));
  EXPECT_EQ(r.block.num_samples, 1000u);
  EXPECT_DOUBLE_EQ(r.block.excitation.frequency_Hz, 2000.0);
  EXPECT_DOUBLE_EQ(r.block.excitation.amplitude_V, 10.0);  // 10 Vpp amplified 2x
}

TEST(SimRig, SensingVoltageRisesWithDisplacement) {
  // [P] Fig. 2A: zipping separates the electrodes, C_H falls and V_H rises.
  Rig r;
  const double rest = r.rig.truth().sensing_amplitude_V[0];
  for (int k = 0; k < 400; ++k) { r.out.apply({4.0, 0, 0, 0}, true); r.rig.daq().read_block(r.block); }
  EXPECT_GT(r.rig.truth().hasel_q_mm[0], 5.0);
  EXPECT_GT(r.rig.truth().sensing_amplitude_V[0], rest + 2.0);
  EXPECT_LT(r.rig.truth().sensing_amplitude_V[0], 10.0);  // never beyond the excitation
  EXPECT_GT(r.rig.truth().phi_rad, 0.2);                  // H_phi1 rolls phi positive
}

TEST(SimRig, MocapArrivesAt150HzWithLatencyAndDropsSome) {
  Rig r;
  drivers::MocapFrame f;
  std::uint32_t last = 0, frames = 0, gaps = 0;
  for (int k = 0; k < 2000; ++k) {  // 10 s
    r.rig.daq().read_block(r.block);
    if (r.rig.mocap().latest(f) && f.frame_number != last) {
      if (last != 0 && f.frame_number != last + 1 && f.frame_number != last + 2) ++gaps;
      last = f.frame_number;
      ++frames;
      EXPECT_LE(f.timestamp, r.rig.now() - std::chrono::milliseconds(4));
    }
  }
  EXPECT_NEAR(static_cast<double>(last), 1500.0, 2.0);  // 150 Hz for 10 s
  EXPECT_GT(frames, 700u);  // at 200 Hz ticks some frames are superseded before a tick reads them
}

TEST(SimRig, TheCamerasOwnOutputHasEveryCapturedFrameAndUntrackedOnesDuringALoss) {
  // What a simulated QTM serves (SimRig::captures_after): each captured frame once, at capture
  // time (no modelled latency: the transport supplies it), lost frames absent, and an injected
  // mocap loss as untracked frames rather than silence.
  Rig r;
  std::array<drivers::MocapFrame, SimRig::kCaptureRing> f;
  std::uint32_t last = 0, frames = 0, untracked = 0;
  for (int k = 0; k < 2000; ++k) {  // 10 s
    if (k == 1000) r.rig.set_fault_script(drivers::sim::FaultScript::parse("t 0 - mocap_loss for 1"));
    r.rig.daq().read_block(r.block);
    const auto n = r.rig.captures_after(last, f);
    for (std::size_t i = 0; i < n; ++i) {
      EXPECT_GT(f[i].frame_number, last);
      EXPECT_LE(f[i].timestamp, r.rig.now());
      last = f[i].frame_number;
      ++frames;
      untracked += f[i].valid ? 0 : 1;
    }
  }
  EXPECT_NEAR(static_cast<double>(last), 1500.0, 2.0);  // 150 Hz for 10 s
  EXPECT_GT(frames, 1480u);                              // all but the ~0.3 % lost ([A] drop_probability)
  EXPECT_NEAR(static_cast<double>(untracked), 150.0, 3.0);  // 1 s of loss at 150 Hz
  EXPECT_EQ(r.rig.captures_after(last, f), 0u);          // nothing new without a block
}

TEST(SimRig, RejectsASampleRateThatIsNotAWholeMultiple) {
  auto p = SimRigParams::paper_defaults(1);
  p.sensing.sample_rate_Hz = 199999.0;
  EXPECT_THROW(SimRig{p}, InvalidArgument);
}

// Issue 11 item 9: the rig converts times to int64 nanoseconds; 't 9.3e9' overflowed (fired at
// once) and 'for 1e10' ended at once. The parser bounds them, naming the line and the field.
TEST(FaultScript, TimesThatWouldOverflowTheRigsClockAreRefused) {
  auto error_of = [](const std::string& script) -> std::string {
    try {
      FaultScript::parse(script);
    } catch (const InvalidArgument& e) {
      return e.what();
    }
    return "no throw";
  };
  EXPECT_NE(error_of("t 9.3e9 - daq_timeout").find("fault script line 1: t = 9.3e9: must be <= 1e6 s"), std::string::npos)
      << error_of("t 9.3e9 - daq_timeout");
  EXPECT_NE(error_of("t 1 - daq_timeout for 1e10").find("fault script line 1: for = 1e10"), std::string::npos);
  EXPECT_NE(error_of("t 1 - loop_stall ms 1e12").find("fault script line 1: ms = 1e12"), std::string::npos);
  EXPECT_NE(error_of("tick 1e19 - daq_timeout").find("fault script line 1: tick = 1e19"), std::string::npos);
  EXPECT_NE(error_of("tick 2.5 - daq_timeout").find("whole number"), std::string::npos);
  const auto ok = FaultScript::parse("t 1e6 - daq_timeout for 1e6\ntick 1000000000000 - mocap_loss");
  ASSERT_EQ(ok.events.size(), 2u);
  EXPECT_DOUBLE_EQ(ok.events[0].duration_s, 1e6);
}

}  // namespace

namespace {

// Issue 13, "a rig per seed": seed 1 is the Table I rig; another seed is another plausible copy,
// the same one every time, within the documented 2-sigma spans (docs/SIMULATED_RIG.md).
TEST(RigPerSeed, SeedOneIsTableIAndOtherSeedsDrawPlausibleMechanics) {
  using hasel::drivers::sim::SimRigParams;
  SimRigParams table_i;
  for (std::size_t i = 0; i < hasel::kNumChannels; ++i)
    hasel::drivers::sim::fit_to_table_i(table_i.hasel[i], hasel::drivers::sim::kTableI[i]);
  const auto one = SimRigParams::paper_defaults(1);
  for (std::size_t i = 0; i < hasel::kNumChannels; ++i) {
    EXPECT_EQ(one.hasel[i].q_free_5kV_mm, table_i.hasel[i].q_free_5kV_mm);
    EXPECT_EQ(one.hasel[i].F_block_5kV_N, table_i.hasel[i].F_block_5kV_N);
    EXPECT_EQ(one.joint.slack_mm[i], table_i.joint.slack_mm[i]);
  }
  int differ = 0;
  for (std::uint64_t seed = 2; seed <= 40; ++seed) {
    const auto p = SimRigParams::paper_defaults(seed);
    const auto again = SimRigParams::paper_defaults(seed);
    for (std::size_t i = 0; i < hasel::kNumChannels; ++i) {
      const auto &h = p.hasel[i], &b = one.hasel[i];
      EXPECT_EQ(h.q_free_5kV_mm, again.hasel[i].q_free_5kV_mm) << "seed " << seed << ": not reproducible";
      EXPECT_LE(std::abs(h.q_free_5kV_mm / b.q_free_5kV_mm - 1.0), 0.06 + 1e-12) << "seed " << seed;
      EXPECT_LE(std::abs(h.F_block_5kV_N / b.F_block_5kV_N - 1.0), 0.14 + 1e-12) << "seed " << seed;
      EXPECT_LE(std::abs(h.tau_s / b.tau_s - 1.0), 0.4 + 1e-12) << "seed " << seed;
      EXPECT_LE(std::abs(p.joint.slack_mm[i] - one.joint.slack_mm[i]), 0.4 + 1e-12) << "seed " << seed;
      differ += h.q_free_5kV_mm != b.q_free_5kV_mm;
    }
    const double d = p.joint.damping_N_m_s_per_rad / one.joint.damping_N_m_s_per_rad;
    EXPECT_TRUE(d >= std::exp(-0.6) - 1e-12 && d <= std::exp(0.6) + 1e-12) << "seed " << seed << ": friction x" << d;
  }
  EXPECT_EQ(differ, 39 * 4) << "a seed left a HASEL as Table I's";
}

}  // namespace
