#pragma once
// The rig assembly: the one place the safety chain is wired to a rig's devices (issue 12). The
// supervisor owns the only path to the amplifiers; the watchdog guards the loop from its own
// thread and drops HV enable first when it trips; the supervisor alone drives HV enable (on only in
// Armed, Running and Stopping); the loop reads the interlock with every block and feeds the
// watchdog. shoulderd (service::Runtime), shoulder-sim's experiments and the interlock suites build
// it here, so none of them can leave a line unwired.
#include <chrono>
#include <memory>

#include "hasel/drivers/rig_backend.h"
#include "hasel/rig/rig_loop.h"
#include "hasel/safety/supervisor.h"
#include "hasel/safety/watchdog.h"

namespace hasel::rig {

/// What the loop and the supervisor are wired to. Usually all of a backend's (of()); a test may
/// wrap the amplifiers (a property observer) or read mocap from elsewhere (a QTM client).
struct RigDevices {
  drivers::SensingDaq& daq;
  drivers::MotionCapture& mocap;
  drivers::AmplifierOutputs& amplifiers;
  drivers::InterlockInput* interlock = nullptr;  ///< null: no interlock line (reads closed)
  drivers::HvEnableOutput* hv_enable = nullptr;  ///< null: no HV-enable line
  static RigDevices of(drivers::RigBackend& b) {
    return {b.daq(), b.mocap(), b.amplifiers(), &b.interlock(), &b.hv_enable()};
  }
};

struct RigAssemblyConfig {
  safety::SupervisorConfig supervisor;
  RigLoopConfig loop;
  /// The watchdog's bound on the loop's heartbeat (wall time); zero wires no watchdog (virtual
  /// time, where a stalled loop stalls the plant too). The owner starts it (start()).
  std::chrono::nanoseconds watchdog_stale{0};
};

class RigAssembly {
 public:
  RigAssembly(const RigDevices& devices, const RigAssemblyConfig& cfg);
  RigAssembly(const RigAssembly&) = delete;
  RigAssembly& operator=(const RigAssembly&) = delete;

  /// Null when cfg.watchdog_stale was zero.
  safety::Watchdog* watchdog() { return watchdog_.get(); }
  safety::Supervisor& supervisor() { return *supervisor_; }
  RigLoop& loop() { return *loop_; }

 private:
  std::unique_ptr<safety::Watchdog> watchdog_;
  std::unique_ptr<safety::Supervisor> supervisor_;
  std::unique_ptr<RigLoop> loop_;
};

}  // namespace hasel::rig
