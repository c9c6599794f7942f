// The NI-DAQmx backend against the fake library (label `hardware`): the lifecycle's safe state,
// blocks and their scaling, every error switch's status and text, the interlock, the emergency
// path from another thread, and a missing library.
#include <gtest/gtest.h>

#include <cmath>
#include <thread>

#include "fake_daqmx_fixture.h"
#include "hasel/common/error.h"
#include "hasel/estimation/front_end.h"

namespace {
using namespace hasel;
using drivers::DaqStatus;
using drivers::daqmx::DaqmxBackend;
using DaqmxBackendTest = test_support::FakeDaqmx;

TEST_F(DaqmxBackendTest, EveryLifecycleStepLeavesZeroVoltsAndHvOff) {
  DaqmxBackend b(cfg);
  b.configure();
  EXPECT_TRUE(safe_state());
  EXPECT_EQ(running_ai_tasks(), 0);
  ASSERT_TRUE(b.activate()) << b.last_error();
  EXPECT_TRUE(safe_state());
  EXPECT_EQ(running_ai_tasks(), 2);  // one AI task per myDAQ
  EXPECT_FALSE(b.hv_enable().on());

  test_support::Pipeline p(b.amplifiers());
  ASSERT_TRUE(b.hv_enable().set(true));
  ASSERT_FALSE(p.write_kV(2.0).driver_error);
  EXPECT_DOUBLE_EQ(ao_V("myDAQ1/ao0"), 1.0);  // phi1: Trek 20/20C at 2000 V/V
  EXPECT_DOUBLE_EQ(ao_V("myDAQ1/ao1"), 2.0);  // the others at 1000 V/V
  EXPECT_DOUBLE_EQ(ao_V("myDAQ2/ao1"), 2.0);
  EXPECT_EQ(do_line("myDAQ1/port0/line1"), 1);

  b.deactivate();
  EXPECT_TRUE(safe_state());
  EXPECT_EQ(running_ai_tasks(), 0);
  EXPECT_FALSE(b.hv_enable().on());

  ASSERT_TRUE(b.hv_enable().set(true));
  ASSERT_FALSE(p.write_kV(1.0).driver_error);
  ASSERT_TRUE(b.recover()) << b.last_error();
  EXPECT_TRUE(safe_state());
  EXPECT_EQ(running_ai_tasks(), 2);
}

TEST_F(DaqmxBackendTest, AStartWithoutAnErrorReportsNone) {
  // The first configure() has no tasks to put in the safe state yet. It wrote through the null
  // handles, and last_error() then reported an "invalid task" on the HV-enable line that never
  // happened (the text "cannot start" and the interlock suite's failure messages show).
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate()) << b.last_error();
  EXPECT_EQ(b.error_count(), 0u) << b.last_error();
  EXPECT_EQ(b.last_error(), "");
  EXPECT_TRUE(safe_state());
}

TEST_F(DaqmxBackendTest, AStartThatFailsStillDrivesOffTheHvEnableAPreviousProcessLeftOn) {
  // Another process (one that crashed) left HV enable on and 2 V at an amplifier's input; this
  // one's configure fails on a missing myDAQ2 before its own HV-enable task exists. The lines are
  // driven off through temporary tasks all the same.
  DaqmxBackend previous(cfg);
  previous.configure();
  ASSERT_TRUE(previous.activate()) << previous.last_error();
  test_support::Pipeline p(previous.amplifiers());
  ASSERT_TRUE(previous.hv_enable().set(true));
  ASSERT_FALSE(p.write_kV(2.0).driver_error);
  ASSERT_EQ(do_line("myDAQ1/port0/line1"), 1);
  ASSERT_DOUBLE_EQ(ao_V("myDAQ1/ao1"), 2.0);
  switches("free_run\nremove myDAQ2\n");
  DaqmxBackend b(cfg);
  EXPECT_THROW(b.configure(), IoError);
  EXPECT_TRUE(safe_state());
}

TEST_F(DaqmxBackendTest, ReadsOneLoopPeriodPerBlockInTheDevicesOwnScaling) {
  // Two inputs held at known voltages: volts() must give them back through the device's
  // polynomial (the fake's has an offset and a square term per channel).
  switches("free_run\ndc myDAQ1/ai0 1.25\ndc myDAQ2/ai1 -3.5\n");
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate()) << b.last_error();
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk) << b.last_error();
  EXPECT_EQ(blk.num_samples, 1000u);  // 200 kS/s / 200 Hz
  EXPECT_EQ(b.daq().block_size(), 1000u);
  EXPECT_EQ(blk.first_sample, 0u);
  EXPECT_TRUE(blk.polynomial_scaling);
  const double lsb_V = 20.0 / 65536.0;
  for (std::size_t s = 0; s < blk.num_samples; s += 97) {
    EXPECT_NEAR(blk.volts(s, 0), 1.25, lsb_V) << "sample " << s;
    EXPECT_NEAR(blk.volts(s, 3), -3.5, lsb_V) << "sample " << s;
  }
  // The check can fail: a linear volts-per-code reading of the same codes is off by far more.
  EXPECT_GT(std::abs(blk.codes[0] * blk.volts_per_code - 1.25), 3 * lsb_V);
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk);
  EXPECT_EQ(blk.first_sample, 1000u);
  EXPECT_EQ(blk.timestamp, std::chrono::milliseconds(5));
}

TEST_F(DaqmxBackendTest, TheSimulatedPlantFollowsTheAmplifierInputsAndTheHvEnableLine) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  test_support::Pipeline p(b.amplifiers());
  ASSERT_FALSE(p.write_kV(3.0).driver_error);
  for (int k = 0; k < 40; ++k) ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk);
  EXPECT_EQ(plant_hv_kV(0), 0.0) << "HV enable is off: the amplifiers must not output";
  ASSERT_TRUE(b.hv_enable().set(true));
  for (int k = 0; k < 40; ++k) ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk);
  EXPECT_NEAR(plant_hv_kV(0), 3.0, 0.05);
  EXPECT_NEAR(plant_hv_kV(3), 3.0, 0.05);
}

struct ErrorCase {
  const char* name;
  const char* switch_line;
  DaqStatus status;
  drivers::daqmx::ErrorKind kind;
  const char* text;  ///< in last_error()
};

class DaqmxErrorTest : public test_support::FakeDaqmx, public ::testing::WithParamInterface<ErrorCase> {};

TEST_P(DaqmxErrorTest, EachSwitchGivesItsStatusAndTextThenRecovers) {
  const auto& e = GetParam();
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk) << b.last_error();
  EXPECT_FALSE(b.needs_recovery()) << "freshly started tasks";
  const auto errors_before = b.error_count();
  switches(std::string("free_run\n") + e.switch_line + "\n");
  EXPECT_EQ(b.daq().read_block(blk), e.status);
  EXPECT_GT(b.error_count(), errors_before);
  EXPECT_TRUE(b.needs_recovery()) << "an error: the reset must restart the tasks";
  EXPECT_EQ(b.last_error_kind(), e.kind) << b.last_error();
  EXPECT_NE(b.last_error().find(e.text), std::string::npos) << b.last_error();
  // The cause persists: recovery cannot bring it back (or its next block fails the same way).
  if (e.kind != drivers::daqmx::ErrorKind::kInvalidTask && e.kind != drivers::daqmx::ErrorKind::kOther) {
    EXPECT_TRUE(!b.recover() || b.daq().read_block(blk) != DaqStatus::kOk);
  }
  // The cause gone, recovery restarts the tasks at 0 V with HV off and blocks flow again.
  switches("free_run\n");
  ASSERT_TRUE(b.recover()) << b.last_error();
  EXPECT_FALSE(b.needs_recovery()) << "restarted";
  EXPECT_TRUE(safe_state());
  const auto before = blk.first_sample;
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk) << b.last_error();
  EXPECT_GT(blk.first_sample, before) << "the sample counter must keep advancing across a recovery";
}

INSTANTIATE_TEST_SUITE_P(
    Switches, DaqmxErrorTest,
    ::testing::Values(
        ErrorCase{"timeout", "timeout", DaqStatus::kTimeout, drivers::daqmx::ErrorKind::kTimeout, "-200284"},
        ErrorCase{"overflow", "overflow", DaqStatus::kError, drivers::daqmx::ErrorKind::kOverflow, "-200279"},
        ErrorCase{"removed", "remove myDAQ2", DaqStatus::kError, drivers::daqmx::ErrorKind::kDeviceRemoved,
                  "DAQmxReadBinaryI16 on myDAQ2: DAQmx error -201003"},
        ErrorCase{"invalid_task", "invalidate", DaqStatus::kError, drivers::daqmx::ErrorKind::kInvalidTask, "-200088"},
        ErrorCase{"counter_skew", "skew myDAQ2 500", DaqStatus::kError, drivers::daqmx::ErrorKind::kOther,
                  "sample counters disagree: myDAQ2 has 500 samples waiting"}),
    [](const auto& p) { return std::string(p.param.name); });

TEST_F(DaqmxBackendTest, ExtendedErrorTextComesFromTheLibrary) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  switches("free_run\noverflow\n");
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kError);
  // The fake's own wording, so the text is the library's, not ours.
  EXPECT_NE(b.last_error().find("fake NI-DAQmx: DAQmxReadBinaryI16: attempted to read samples that are no longer available"),
            std::string::npos)
      << b.last_error();
}

TEST_F(DaqmxBackendTest, StuckInputRepeatsItsBlockBitForBit) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  drivers::SensingBlock a, c;
  b.daq().allocate(a);
  b.daq().allocate(c);
  switches("free_run\nstuck myDAQ1/ai1\n");
  ASSERT_EQ(b.daq().read_block(a), DaqStatus::kOk);
  ASSERT_EQ(b.daq().read_block(c), DaqStatus::kOk);
  int same_phi2 = 0, same_phi1 = 0;
  for (std::size_t s = 0; s < a.num_samples; ++s) {
    same_phi2 += a.codes[s * 4 + 1] == c.codes[s * 4 + 1] ? 1 : 0;
    same_phi1 += a.codes[s * 4 + 0] == c.codes[s * 4 + 0] ? 1 : 0;
  }
  EXPECT_EQ(same_phi2, 1000);
  EXPECT_LT(same_phi1, 1000) << "a live channel never repeats a block";
}

TEST_F(DaqmxBackendTest, InterlockSwitchReadsOpenThenClosed) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  EXPECT_TRUE(b.interlock().closed());
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  switches("free_run\ninterlock open\n");
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk);
  EXPECT_FALSE(b.interlock().closed());
  switches("free_run\n");
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk);
  EXPECT_TRUE(b.interlock().closed());
}

TEST_F(DaqmxBackendTest, InterlockWiredActiveLowReadsTheOtherWay) {
  cfg.interlock.active_high = false;
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  EXPECT_FALSE(b.interlock().closed()) << "the fake's closed loop reads high: active-low means open";
}

TEST_F(DaqmxBackendTest, EmergencyZeroFromAnotherThreadDropsHvAndHoldsZero) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  test_support::Pipeline p(b.amplifiers());
  ASSERT_TRUE(b.hv_enable().set(true));
  ASSERT_FALSE(p.write_kV(4.0).driver_error);
  ASSERT_EQ(ao_V("myDAQ2/ao0"), 4.0);
  std::thread watchdog([&] { b.amplifiers().emergency_zero(); });
  watchdog.join();
  EXPECT_TRUE(safe_state());
  EXPECT_FALSE(b.hv_enable().on());
  EXPECT_TRUE(b.amplifiers().emergency_active());
  // Held: writes give 0 V and HV enable stays off until the supervisor releases it.
  p.write_kV(4.0);
  EXPECT_TRUE(safe_state());
  EXPECT_FALSE(b.hv_enable().set(true));
  EXPECT_TRUE(safe_state());
  b.amplifiers().release_emergency();
  EXPECT_TRUE(b.hv_enable().set(true));
  p.write_kV(1.0);
  EXPECT_DOUBLE_EQ(ao_V("myDAQ2/ao0"), 1.0);
}

TEST_F(DaqmxBackendTest, HvEnableDropFromAnotherThread) {
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate());
  ASSERT_TRUE(b.hv_enable().set(true));
  std::thread t([&] { b.hv_enable().drop(); });
  t.join();
  EXPECT_FALSE(b.hv_enable().on());
  EXPECT_EQ(do_line("myDAQ1/port0/line1"), 0);
}

TEST_F(DaqmxBackendTest, MissingLibraryIsAStartUpErrorNamingTheKey) {
  cfg.library = "/nonexistent/libnidaqmx.so.1";
  DaqmxBackend b(cfg);
  try {
    b.configure();
    FAIL() << "configure() accepted a missing library";
  } catch (const IoError& e) {
    EXPECT_EQ(std::string(e.what()).rfind("daqmx.library = /nonexistent/libnidaqmx.so.1: cannot be loaded: ", 0), 0u) << e.what();
  }
}

TEST_F(DaqmxBackendTest, AMissingPhysicalChannelNamesItsKeyAndTheDriversText) {
  cfg.channel[2].ai = "myDAQ2/ai7";
  DaqmxBackend b(cfg);
  try {
    b.configure();
    FAIL() << "configure() accepted myDAQ2/ai7";
  } catch (const IoError& e) {
    const std::string m = e.what();
    EXPECT_EQ(m.rfind("daqmx.channels.theta1.ai = myDAQ2/ai7: DAQmxCreateAIVoltageChan failed (-200170", 0), 0u) << m;
    EXPECT_NE(m.find("does not exist"), std::string::npos) << m;
  }
  EXPECT_EQ(running_ai_tasks(), 0);
}

TEST_F(DaqmxBackendTest, ADigitalLineTheDeviceDoesNotHaveNamesItsKey) {
  // Regression (an outside test): the fake took port0/line9 and port1/line0 (a myDAQ has
  // port0/line0-7), read the interlock from them, and shoulderd came up; DAQmx refuses them.
  for (const char* line : {"myDAQ1/port0/line9", "myDAQ1/port1/line0"}) {
    for (const bool interlock : {true, false}) {
      auto c = cfg;
      (interlock ? c.interlock.line : c.hv_enable.line) = line;
      DaqmxBackend b(c);
      const std::string key = interlock ? "daqmx.interlock.line = " : "daqmx.hv_enable.line = ";
      try {
        b.configure();
        ADD_FAILURE() << "configure() accepted " << key << line;
      } catch (const IoError& e) {
        const std::string m = e.what();
        EXPECT_EQ(m.rfind(key + line + ": DAQmxCreateD", 0), 0u) << m;
        EXPECT_NE(m.find("does not exist"), std::string::npos) << m;
      }
      EXPECT_EQ(running_ai_tasks(), 0);
    }
  }
}

TEST_F(DaqmxBackendTest, AnEmergencyDropDuringARestartNeverUsesAClearedHandle) {
  // Regression (an outside test's review): an e-stop drops HV enable and zeroes the outputs from
  // the caller's thread, which may be while a reset's restart clears the tasks. It loaded a
  // handle, the restart cleared that task, and the write went to the cleared handle: in the real
  // driver, a use after free. The fake counts every call on a cleared handle.
  DaqmxBackend b(cfg);
  b.configure();
  ASSERT_TRUE(b.activate()) << b.last_error();
  const auto before = cleared_handle_calls();
  std::atomic<bool> stop{false};
  std::atomic<long> drops{0};
  std::thread estop([&] {
    while (!stop.load()) {
      b.amplifiers().emergency_zero();
      b.hv_enable().drop();
      drops.fetch_add(1);
    }
  });
  for (int k = 0; k < 200; ++k) ASSERT_TRUE(b.recover()) << "restart " << k << ": " << b.last_error();
  stop.store(true);
  estop.join();
  EXPECT_EQ(cleared_handle_calls() - before, 0)
      << "calls on cleared task handles during 200 restarts and " << drops.load() << " emergency drops";
  EXPECT_GT(drops.load(), 0);
  EXPECT_TRUE(safe_state());
}

TEST_F(DaqmxBackendTest, InfoReportsTheBackendDevicesAndAmplifiers) {
  DaqmxBackend b(cfg);
  b.configure();
  const auto i = b.info();
  EXPECT_EQ(i.name, "daqmx");
  EXPECT_EQ(i.pacing, drivers::LoopPacing::kDaqClock);
  ASSERT_EQ(i.devices.size(), 2u);
  EXPECT_EQ(i.devices[0].name, "myDAQ1");
  EXPECT_EQ(i.devices[0].description, "NI myDAQ (fake)");
  EXPECT_NE(i.devices[0].role.find("myDAQ1/port0/line0 <- interlock"), std::string::npos) << i.devices[0].role;
  EXPECT_EQ(i.amplifiers[0].model, "Trek 20/20C");
  EXPECT_EQ(i.amplifiers[0].gain_V_per_V, 2000.0);
  EXPECT_EQ(i.amplifiers[1].model, "Trek 610E");
  EXPECT_EQ(i.amplifiers[3].model, "PolyK PK-HVA10005");
  EXPECT_EQ(i.amplifiers[3].gain_V_per_V, 1000.0);
}

// Regression (issue 12, section 3): nothing on the paper's rig samples the generator, but the
// backend sent the config's nominal frequency out as a sampled reference, with a phase made up
// from the sample counter, and the lock-in demodulated against it instead of tracking. The block
// now says the excitation is not sampled (as the simulated rig's does when it is withheld); the
// backend names the nominal frequency the tracker starts from; and a lock-in on these blocks
// tracks a carrier detuned from the config's nominal frequency.
TEST_F(DaqmxBackendTest, TheExcitationIsNotSampledAndTheLockInTracksItFromTheNominalFrequency) {
  DaqmxBackend b(cfg);
  b.configure();
  EXPECT_EQ(b.info().excitation_nominal_Hz, cfg.excitation_frequency_Hz);
  ASSERT_TRUE(b.activate()) << b.last_error();
  drivers::SensingBlock blk;
  b.daq().allocate(blk);
  ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk) << b.last_error();
  EXPECT_FALSE(blk.excitation.sampled);
  EXPECT_EQ(blk.excitation.frequency_Hz, 0.0);
  EXPECT_TRUE(std::isnan(blk.excitation.phase_at_first_rad));
  EXPECT_EQ(blk.excitation.amplitude_V, cfg.excitation_amplitude_V);  // as set: the sensing checks scale with it

  estimation::LockInConfig lc;
  lc.tracker.nominal_frequency_Hz = b.info().excitation_nominal_Hz;
  estimation::LockInFrontEnd fe(lc, cfg.sample_rate_Hz, 0.005, b.daq().block_size());
  PerChannel v{};
  for (int k = 0; k < 400; ++k) {  // 2 s of blocks
    ASSERT_EQ(b.daq().read_block(blk), DaqStatus::kOk) << "block " << k << ": " << b.last_error();
    fe.process(blk, v);
  }
  EXPECT_TRUE(fe.tracking());
  // The fake's generator is the simulated rig's, at its nominal 2 kHz: the tracker finds it.
  EXPECT_NEAR(fe.tracker().estimate().generator_frequency_Hz, 2000.0, 0.5);
  for (std::size_t c = 0; c < kNumChannels; ++c) EXPECT_GT(v[c], 0.1) << "channel " << c << ": no carrier found";
}

}  // namespace
