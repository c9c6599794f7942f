// rig::RigAssembly, the one wiring of the safety chain to a rig's devices (issue 12): the HV-enable
// line follows the supervisor, and the interlock reaches it, on every rig that is built through it.
// shoulder-sim's fault runs once built their own chain without the interlock: a scripted
// interlock_open latched nothing there, while shoulderd latched it.
#include <gtest/gtest.h>

#include "hasel/drivers/sim/fault_script.h"
#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_assembly.h"

namespace {
using namespace hasel;
using safety::SupervisorState;

TEST(RigAssembly, HvEnableFollowsTheSupervisorAndTheInterlockLatchesWithItOff) {
  const auto cfg = experiments::default_protocol_config(1);
  drivers::sim::SimBackend backend(cfg.rig);
  rig::RigAssembly a(rig::RigDevices::of(backend), {cfg.supervisor, cfg.loop, std::chrono::nanoseconds(0)});
  EXPECT_EQ(a.watchdog(), nullptr) << "a zero bound wires no watchdog";
  EXPECT_FALSE(backend.hv_enable().on()) << "HV enable must start off";
  estimation::LockInFrontEnd fe(cfg.lockin, cfg.rig.sensing.sample_rate_Hz, cfg.loop.tick_s, backend.daq().block_size());
  a.loop().set_front_end(&fe);
  a.loop().set_feedback(rig::Feedback::kMocap);
  rig::TickRecord rec;
  for (int k = 0; k < 10; ++k) a.loop().tick(rec);
  EXPECT_FALSE(backend.hv_enable().on()) << "Disarmed with HV enable on";
  const auto armed = a.supervisor().arm(false, true);
  ASSERT_TRUE(armed.ok) << armed.message();
  for (int k = 0; k < 100 && a.supervisor().state() == SupervisorState::kArming; ++k) a.loop().tick(rec);
  ASSERT_EQ(a.supervisor().state(), SupervisorState::kArmed) << safety::to_string(a.supervisor().latched().code);
  EXPECT_TRUE(backend.hv_enable().on()) << "Armed with HV enable off";
  backend.rig().set_fault_script(drivers::sim::FaultScript::parse("t 0 - interlock_open"));
  for (int k = 0; k < 5 && a.supervisor().state() == SupervisorState::kArmed; ++k) a.loop().tick(rec);
  EXPECT_EQ(a.supervisor().state(), SupervisorState::kFault);
  EXPECT_EQ(a.supervisor().latched().code, safety::FaultCode::kInterlockOpen)
      << safety::to_string(a.supervisor().latched().code);
  EXPECT_FALSE(backend.hv_enable().on()) << "latched with HV enable on";
}

TEST(RigAssembly, ShoulderSimsFaultRunsSeeTheInterlock) {
  const auto cfg = experiments::default_protocol_config(1);
  const auto cal = experiments::run_calibration(cfg);
  const auto r = experiments::run_fault_script(cfg, cal, drivers::sim::FaultScript::parse("t 1 - interlock_open"),
                                               rig::Feedback::kMocap);
  EXPECT_EQ(r.fault, "interlock_open");
  EXPECT_EQ(r.response, "immediate");
  EXPECT_EQ(r.peak_commanded_kV, 0.0) << "the outputs must be 0 from the tick the interlock latched";
}

}  // namespace
