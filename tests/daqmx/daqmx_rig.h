#pragma once
// The supervisor and the rig loop on the NI-DAQmx backend's devices (against the fake library),
// wired by rig::RigAssembly as shoulderd's runtime wires them: the supervisor drives the backend's
// HV-enable line, the loop reads the backend's interlock after each block. A property observer sits between the
// supervisor and the backend's amplifier outputs. Shared by daqmx_loop_test and
// daqmx_interlock_test.
#include <gtest/gtest.h>

#include <memory>

#include "hasel/control/trajectory.h"
#include "hasel/drivers/daqmx/daqmx_backend.h"
#include "hasel/estimation/front_end.h"
#include "hasel/rig/rig_assembly.h"
#include "hasel/rig/rig_loop.h"
#include "hasel/safety/supervisor.h"
#include "support/interlock_properties.h"

namespace hasel::test_support {

/// A body tracked at rest, stamped with the loop's current block (the loop reads mocap after the
/// DAQ), so the mocap checks see fresh frames. The fake has no cameras.
class RestMocap final : public drivers::MotionCapture {
 public:
  double rate_Hz() const override { return 200.0; }
  bool latest(drivers::MocapFrame& out) override {
    if (block == nullptr) return false;
    out = {};
    out.p_RB_mm = Eigen::Vector3d(0, 0, -100.0);
    out.frame_number = ++frames_;
    out.timestamp = block->timestamp;
    out.valid = true;
    return true;
  }
  const drivers::SensingBlock* block = nullptr;

 private:
  std::uint32_t frames_ = 0;
};

/// Asks for the same HV on every muscle: the pair balances and the arm stays at rest.
class ConstantController final : public control::Controller {
 public:
  void reset() override {}
  void update(const control::ControlInput&, PerChannel& request_kV) override { request_kV = {1.0, 1.0, 1.0, 1.0}; }
  std::string_view name() const override { return "constant"; }
};

struct DaqmxRig {
  explicit DaqmxRig(const drivers::daqmx::DaqmxConfig& cfg)
      : backend(cfg, &mocap),
        observer(backend.amplifiers(), safety::SupervisorConfig{}.output),
        // shoulderd's wiring (rig::RigAssembly), with the observer in front of the amplifiers. In
        // virtual time: no watchdog.
        assembly({backend.daq(), backend.mocap(), observer, &backend.interlock(), &backend.hv_enable()},
                 {safety::SupervisorConfig{}, rig::RigLoopConfig{}, std::chrono::nanoseconds(0)}),
        supervisor(assembly.supervisor()),
        loop(assembly.loop()),
        fe({}, cfg.sample_rate_Hz, 0.005, cfg.block_size()),
        hold(control::make_hold(100.0, 0.0, 0.0, 1000.0)) {
    mocap.block = &loop.last_block();
    loop.set_front_end(&fe);
    loop.set_feedback(rig::Feedback::kMocap);
  }
  /// Opens and starts the devices (outputs at 0 V, HV enable off), as shoulderd does before its
  /// first tick.
  ::testing::AssertionResult start() {
    backend.configure();
    if (!backend.activate()) return ::testing::AssertionFailure() << "activate: " << backend.last_error();
    return ::testing::AssertionSuccess();
  }
  /// Arms on mocap feedback (ticking Arming through at 0 V), starts running the constant 1 kV.
  ::testing::AssertionResult arm_and_run() {
    if (const auto r = supervisor.arm(false, true); !r.ok) return ::testing::AssertionFailure() << "arm: " << r.message();
    for (int k = 0; k < 20 && supervisor.state() == safety::SupervisorState::kArming; ++k) tick();
    if (supervisor.state() != safety::SupervisorState::kArmed)
      return ::testing::AssertionFailure() << "not armed: state " << safety::to_string(supervisor.state()) << ", "
                                           << safety::to_string(supervisor.latched().code) << "; " << backend.last_error();
    if (const auto r = supervisor.start_running(); !r.ok) return ::testing::AssertionFailure() << "run: " << r.message();
    loop.set_controller(&ctl);
    loop.set_trajectory(hold.get());
    return ::testing::AssertionSuccess();
  }
  void tick() { loop.tick(rec); }
  int run_until_fault(int max_ticks) {
    for (int k = 0; k < max_ticks; ++k) {
      tick();
      if (supervisor.state() == safety::SupervisorState::kFault) return k;
    }
    return max_ticks;
  }
  double max_commanded_kV() const {
    double m = 0;
    for (double v : supervisor.commanded_kV()) m = std::max(m, v);
    return m;
  }
  RestMocap mocap;
  drivers::daqmx::DaqmxBackend backend;
  PropertyObserver observer;
  rig::RigAssembly assembly;
  safety::Supervisor& supervisor;
  rig::RigLoop& loop;
  estimation::LockInFrontEnd fe;
  ConstantController ctl;
  std::unique_ptr<control::Trajectory> hold;
  rig::TickRecord rec;
};

}  // namespace hasel::test_support
