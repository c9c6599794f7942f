// The interlock suite on the NI-DAQmx backend, against the fake library (label `hardware`): every
// fake switch that latches a fault is checked for the five properties of
// tests/support/interlock_properties.h, the same definition the simulated rig's suite uses
// (tests/safety/interlock_test.cpp). The property observer wraps the backend's amplifier outputs;
// the HV-enable line is the fake's DO line, which must drop in the tick the fault latches. A reset
// follows shoulderd's path: after a DAQmx error the devices restart (recover()) before the
// supervisor judges the reset on fresh blocks.
#include <gtest/gtest.h>

#include <ostream>
#include <string>

#include "daqmx_rig.h"
#include "fake_daqmx_fixture.h"
#include "support/interlock_properties.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using test_support::InterlockScenario;

struct SwitchCase {
  const char* name;
  const char* switch_line;  ///< the fake's switch (docs/HARDWARE.md, "Switches")
  test_support::InterlockExpectation expect;
};
void PrintTo(const SwitchCase& c, std::ostream* os) { *os << "'" << c.switch_line << "'"; }

class DaqmxInterlockTest : public test_support::FakeDaqmx, public ::testing::WithParamInterface<SwitchCase> {
 protected:
  /// The backend's rig as the suite's scenario: the fault is the fake's switch.
  class Scenario final : public InterlockScenario {
   public:
    Scenario(DaqmxInterlockTest& fake, test_support::DaqmxRig& r, std::string line)
        : fake_(fake), r_(r), line_(std::move(line)) {}
    void tick() override { r_.tick(); }
    safety::Supervisor& supervisor() override { return r_.supervisor; }
    const test_support::PropertyObserver& observer() const override { return r_.observer; }
    bool needs_estimator() const override { return false; }  // mocap feedback (RestMocap)
    void inject_fault() override {
      // The healthy rig as the fake's lines hold it: 1 kV is 1 V at a 1000 V/V amplifier's input.
      EXPECT_DOUBLE_EQ(fake_.ao_V("myDAQ1/ao1"), 1.0);
      EXPECT_EQ(fake_.do_line("myDAQ1/port0/line1"), 1);
      fake_.switches("free_run\n" + line_ + "\n");
    }
    void clear_cause() override { fake_.switches("free_run\n"); }
    Recovery recover_devices() override {
      if (!r_.backend.needs_recovery()) return Recovery::kNotNeeded;
      return r_.backend.recover() ? Recovery::kRestarted : Recovery::kFailed;
    }
    std::optional<bool> hv_enable_line() const override {
      const bool line = fake_.do_line("myDAQ1/port0/line1") == 1;
      EXPECT_EQ(r_.backend.hv_enable().on(), line) << "the backend's HV enable disagrees with the line it drove";
      return line;
    }
    ::testing::AssertionResult hardware_safe() const override { return fake_.safe_state(); }
    std::string what_happened() const override {
      const auto e = r_.backend.last_error();
      return e.empty() ? "no DAQmx error" : "last DAQmx error: " + e;
    }

   private:
    DaqmxInterlockTest& fake_;
    test_support::DaqmxRig& r_;
    std::string line_;
  };
};

TEST_P(DaqmxInterlockTest, TheFivePropertiesHoldForTheSwitch) {
  const auto& c = GetParam();
  SCOPED_TRACE(c.switch_line);
  test_support::DaqmxRig r(cfg);
  ASSERT_TRUE(r.start());
  ASSERT_TRUE(r.arm_and_run());
  Scenario s(*this, r, c.switch_line);
  test_support::check_interlock(s, c.expect);
}

// Channels: myDAQ1 ai0/ai1 are phi1/phi2 (0, 1), myDAQ2 ai0/ai1 theta1/theta2 (2, 3).
INSTANTIATE_TEST_SUITE_P(
    Switches, DaqmxInterlockTest,
    ::testing::Values(
        SwitchCase{"interlock_open", "interlock open", {FaultCode::kInterlockOpen, -1, true, true}},
        SwitchCase{"timeout", "timeout", {FaultCode::kDaqTimeout, -1, true, true}},
        SwitchCase{"overflow", "overflow", {FaultCode::kDaqError, -1, true, true}},
        // The AO write fails in the same tick as the read: driver_write latches first, an
        // immediate drop. Still unplugged, the restart fails (DAQmxCreateTask on myDAQ2).
        SwitchCase{"remove_myDAQ2", "remove myDAQ2", {FaultCode::kDriverWrite, -1, true, true}},
        // The tasks that existed when the line appeared are dead; a restart's new tasks are valid,
        // so only the restart (not the switch going off) removes the cause.
        SwitchCase{"invalidate", "invalidate", {FaultCode::kDriverWrite, -1, true, false}},
        // The counter jumps 500 ahead: daq_error. A restart measures the same offset as a start
        // offset and reads it away (docs/HARDWARE.md, "Start offset"), so it survives no restart.
        SwitchCase{"skew_myDAQ2", "skew myDAQ2 500", {FaultCode::kDaqError, -1, true, false}},
        SwitchCase{"stuck_theta1", "stuck myDAQ2/ai0", {FaultCode::kSensingStuck, 2, true, true}},
        SwitchCase{"dc_phi1", "dc myDAQ1/ai0 1.25", {FaultCode::kSensingStuck, 0, true, true}}),
    [](const auto& p) { return std::string(p.param.name); });

}  // namespace
