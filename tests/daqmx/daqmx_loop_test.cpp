// The supervisor and the rig loop on the NI-DAQmx backend's devices, against the fake library
// (label `hardware`), wired as shoulderd wires them (daqmx_rig.h). Each switch's fault and its
// five properties are the interlock suite's (daqmx_interlock_test.cpp); here: a minute of clock
// drift without a fault, and the interlock opening seen in the tick whose block read it.
#include <gtest/gtest.h>

#include "daqmx_rig.h"
#include "fake_daqmx_fixture.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using safety::SupervisorState;
using Rig = test_support::DaqmxRig;

class DaqmxLoopTest : public test_support::FakeDaqmx {};

TEST_F(DaqmxLoopTest, AMinuteOfClockDriftBetweenTheMyDaqsRunsWithoutAFault) {
  // The two myDAQs' independent clocks 100 ppm apart: without slips the counter check faulted
  // daq_error after ~10 s (200 samples at 20 a second); with them the loop runs on.
  switches("free_run\ndrift myDAQ2 100\n");
  Rig r(cfg);
  ASSERT_TRUE(r.start());
  ASSERT_TRUE(r.arm_and_run());
  const int ticks = 60 * 200;
  const int ran = r.run_until_fault(ticks);
  EXPECT_EQ(ran, ticks) << "fault " << safety::to_string(r.supervisor.latched().code) << " after " << ran / 200.0
                        << " s: " << r.backend.last_error();
  EXPECT_EQ(r.supervisor.state(), SupervisorState::kRunning);
  const auto al = r.backend.clock_alignment();
  // The drift's count: 100 ppm of the samples read, less the skew still held.
  const double expected = 100e-6 * static_cast<double>(r.loop.last_block().first_sample);
  EXPECT_NEAR(static_cast<double>(al.slips), expected, static_cast<double>(cfg.slip_skew_samples + 2));
  EXPECT_LE(al.peak_skew_samples, cfg.slip_skew_samples + 1);
}

TEST_F(DaqmxLoopTest, InterlockOpeningCutsTheAmplifierInputsInTheTickItIsSeen) {
  Rig r(cfg);
  ASSERT_TRUE(r.start());
  ASSERT_TRUE(r.arm_and_run());
  for (int k = 0; k < 50; ++k) r.tick();
  ASSERT_GT(ao_V("myDAQ2/ao0"), 0.0);
  switches("free_run\ninterlock open\n");
  // The loop reads the interlock after each block (the backend reads the line with it), so the
  // very next tick latches, drops HV enable and writes 0 V.
  int seen_at = -1;
  for (int k = 0; k < 3 && seen_at < 0; ++k) {
    r.tick();
    if (r.supervisor.state() == SupervisorState::kFault) seen_at = k;
  }
  ASSERT_GE(seen_at, 0) << "the interlock never latched";
  EXPECT_EQ(seen_at, 0) << "latched a tick after the block that read the line open";
  EXPECT_EQ(r.supervisor.latched().code, FaultCode::kInterlockOpen);
  EXPECT_EQ(r.max_commanded_kV(), 0.0) << "interlock_open is an immediate drop";
  EXPECT_TRUE(safe_state());
  EXPECT_EQ(r.observer.violations, 0);
}

}  // namespace
