// The HV-enable line and the interlock line (issue 12): the supervisor alone drives HV enable, on
// only in Armed, Running and Stopping; a latched fault, an e-stop or the watchdog drop it; an
// interlock opening is read by the loop after each block and drops HV enable in that same tick.
#include <gtest/gtest.h>

#include <chrono>
#include <thread>

#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/estimation/front_end.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_loop.h"
#include "hasel/safety/supervisor.h"
#include "hasel/safety/watchdog.h"
#include "support/supervisor_rig.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using safety::SupervisorState;

/// Records every drive of the line; set() can be made to fail.
class FakeHvEnable final : public drivers::HvEnableOutput {
 public:
  bool set(bool on) noexcept override {
    ++sets;
    if (fail) return false;
    on_ = on;
    return true;
  }
  void drop() noexcept override {
    ++drops;
    on_ = false;
  }
  bool on() const noexcept override { return on_; }
  int sets = 0, drops = 0;
  bool fail = false;

 private:
  bool on_ = true;  // starts wrong on purpose: the supervisor must drive it off at once
};

struct Rig : test_support::SupervisorRig {
  Rig() : SupervisorRig(test_support::supervisor_config(5.0)) { sup.set_hv_enable(&hv); }
  using SupervisorRig::tick;
  void tick(const safety::TickInputs& in) { SupervisorRig::tick({2, 2, 2, 2}, in); }
  void tick() { tick(healthy()); }
  FakeHvEnable hv;
};

TEST(HvEnable, OnOnlyInArmedRunningAndStoppingAndDroppedByAFaultInItsTick) {
  Rig r;
  EXPECT_FALSE(r.hv.on()) << "the line is driven off when the supervisor takes it";
  r.tick();
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kArming);
  EXPECT_FALSE(r.hv.on()) << "Arming is a self test at 0 V";
  while (r.sup.state() == SupervisorState::kArming) r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kArmed);
  EXPECT_TRUE(r.hv.on());
  ASSERT_TRUE(r.sup.start_running().ok);
  r.tick();
  EXPECT_TRUE(r.hv.on());
  r.sup.stop();
  r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kStopping);
  EXPECT_TRUE(r.hv.on()) << "the ramp-down goes through the amplifiers";
  while (r.sup.state() == SupervisorState::kStopping) r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kDisarmed);
  EXPECT_FALSE(r.hv.on());
  // A fault drops it in the tick that latches it, a ramped one too.
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  while (r.sup.state() == SupervisorState::kArming) r.tick();
  ASSERT_TRUE(r.hv.on());
  auto in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kInterlockOpen);
  EXPECT_FALSE(r.hv.on()) << "the interlock latched and HV enable stayed on";
  const int sets = r.hv.sets;
  for (int k = 0; k < 5; ++k) r.tick();
  EXPECT_EQ(r.hv.sets, sets) << "the line is driven on a change only";
}

// Regression (issue 12, an outside test on the fake): an interlock opening during Stopping (a
// disarm's ramp-down, HV enable on) latched nothing; HV enable stayed on until the ramp ended.
TEST(HvEnable, TheInterlockOpeningDuringTheRampDownLatchesAndDropsItInTheTick) {
  Rig r;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  while (r.sup.state() == SupervisorState::kArming) r.tick();
  ASSERT_TRUE(r.sup.start_running().ok);
  for (int k = 0; k < 20; ++k) r.tick();
  ASSERT_GT(r.sup.commanded_kV()[0], 0.5);
  r.sup.stop();
  r.tick();
  ASSERT_EQ(r.sup.state(), SupervisorState::kStopping);
  ASSERT_TRUE(r.hv.on());
  auto in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kInterlockOpen) << "state " << to_string(r.sup.state());
  EXPECT_FALSE(r.hv.on()) << "the interlock opened during the ramp-down and HV enable stayed on";
  EXPECT_EQ(r.sup.commanded_kV(), PerChannel{}) << "an open interlock is an immediate drop";
}

// Regression (issue 12, an outside test on the fake): a drop the line refused (its myDAQ
// unplugged) counted as done; plugged back, HV enable stayed high in Fault until a reset.
TEST(HvEnable, ADropTheLineRefusedIsRetriedUntilItTakes) {
  Rig r;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  while (r.sup.state() == SupervisorState::kArming) r.tick();
  ASSERT_TRUE(r.hv.on());
  r.hv.fail = true;  // the device is gone
  auto in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  ASSERT_EQ(r.sup.latched().code, FaultCode::kInterlockOpen);
  ASSERT_TRUE(r.hv.on()) << "the fake took a drop it was told to refuse";
  for (int k = 0; k < 3; ++k) r.tick();
  const int sets = r.hv.sets;
  r.hv.fail = false;  // plugged back
  r.tick();
  EXPECT_FALSE(r.hv.on()) << "latched in Fault, HV enable stayed high after its device came back";
  EXPECT_GT(r.hv.sets, sets);
  const int after = r.hv.sets;
  for (int k = 0; k < 5; ++k) r.tick();
  EXPECT_EQ(r.hv.sets, after) << "once it took, the line is driven on a change only again";
}

TEST(HvEnable, AnEStopDropsItAtOnceFromTheCallersThread) {
  Rig r;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  while (r.sup.state() == SupervisorState::kArming) r.tick();
  ASSERT_TRUE(r.hv.on());
  std::thread([&] { r.sup.estop(); }).join();
  EXPECT_FALSE(r.hv.on()) << "estop() returned with HV enable on";
  EXPECT_EQ(r.hv.drops, 1);
  r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kEStopped);
  EXPECT_FALSE(r.hv.on());
}

TEST(HvEnable, ALineThatCannotBeRaisedLatchesADriverFaultAtZeroVolts) {
  Rig r;
  r.hv.fail = true;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  for (int k = 0; k < 20 && r.sup.state() != SupervisorState::kFault; ++k) r.tick();
  EXPECT_EQ(r.sup.latched().code, FaultCode::kDriverWrite);
  for (double v : r.sup.commanded_kV()) EXPECT_EQ(v, 0.0);
}

TEST(HvEnable, TheWatchdogDropsItFromItsOwnThreadWhileTheLoopIsFrozen) {
  test_support::FakeAmplifiers amps;
  FakeHvEnable hv;
  hv.set(true);
  safety::Watchdog wd(amps, std::chrono::milliseconds(20));
  wd.set_hv_enable(&hv);
  wd.start();  // no heartbeats follow: a frozen loop
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (!wd.tripped() && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  wd.stop();
  ASSERT_TRUE(wd.tripped()) << "the watchdog never tripped on a stale heartbeat";
  EXPECT_FALSE(hv.on());
  EXPECT_EQ(hv.drops, 1);
  EXPECT_TRUE(amps.emergency);
}

TEST(HvEnable, OnTheSimulatedBackendAnOpenInterlockLatchesAndDropsHvEnableInTheSameTick) {
  // The loop reads the backend's interlock after each block; the simulated rig's line opens on an
  // injected interlock_open, and its HV enable gates the simulated amplifiers.
  const auto cfg = experiments::default_protocol_config(1);
  drivers::sim::SimBackend backend(cfg.rig);
  ASSERT_TRUE(backend.activate());
  EXPECT_FALSE(backend.hv_enable().on()) << "a backend starts with HV enable off";
  safety::Supervisor sup(backend.amplifiers(), cfg.supervisor);
  sup.set_hv_enable(&backend.hv_enable());
  rig::RigLoop loop(backend.daq(), backend.mocap(), backend.amplifiers(), sup, cfg.loop);
  loop.set_interlock(&backend.interlock());
  estimation::LockInFrontEnd fe(estimation::LockInConfig{}, backend.daq().sample_rate_Hz(), cfg.loop.tick_s,
                                backend.daq().block_size());
  loop.set_front_end(&fe);
  loop.set_feedback(rig::Feedback::kMocap);
  rig::TickRecord rec;
  loop.tick(rec);
  ASSERT_TRUE(sup.arm(false, false).ok);
  for (int k = 0; k < 50 && sup.state() != SupervisorState::kArmed; ++k) loop.tick(rec);
  ASSERT_EQ(sup.state(), SupervisorState::kArmed) << to_string(sup.latched().code);
  ASSERT_TRUE(backend.hv_enable().on());
  const std::uint64_t at = backend.rig().tick() + 3;
  drivers::sim::FaultScript script = drivers::sim::FaultScript::parse("tick " + std::to_string(at) + " - interlock_open");
  backend.rig().set_fault_script(script);
  int ticks = 0;
  while (backend.rig().interlock_closed() && ticks < 20) {
    loop.tick(rec);
    ++ticks;
  }
  ASSERT_FALSE(backend.rig().interlock_closed()) << "the injected interlock_open never fired";
  // The tick whose block saw the line open latched and dropped HV enable.
  EXPECT_EQ(sup.latched().code, FaultCode::kInterlockOpen) << "state " << to_string(sup.state());
  EXPECT_FALSE(backend.hv_enable().on());
  EXPECT_FALSE(sup.reset("interlock still open").ok);
  backend.rig().clear_faults();
  loop.tick(rec);
  EXPECT_TRUE(sup.reset("interlock closed").ok);
}

}  // namespace
