#pragma once
// What a rig backend needs from shoulderd beyond its devices (issue 12, "everything
// simulator-specific moves into the simulated backend"). Runtime holds one BackendExtras and calls
// it without knowing which backend it drives: the simulated rig's (make_backend_extras builds it
// for a SimBackend) calibrates in virtual time, injects fault scripts, keeps its plant's clock and
// serves its cameras as a QTM in lock-step; a hardware backend's does none of that and refuses
// what only a simulator can do.
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/rig_backend.h"
#include "hasel/drivers/sim/fault_script.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_config.h"
#include "hasel/safety/supervisor.h"

namespace hasel::service {

/// The estimator, inverse model and sensing expectation the loop starts with, before any Calibrate.
struct StartupModel {
  std::unique_ptr<experiments::LiveCalibrationFit> fit;
  /// Fitted on the rig the loop drives: self-sensing and the sensing-model check need it.
  bool fitted_on_this_rig = false;
  std::string provenance;  ///< for the start-up log
  /// The paper's model (the paper front end's), which only the paper controller on self-sensing
  /// uses: fitted on first use, off the loop, because shoulder-sim's recipe for it runs the paper
  /// controller's mocap runs (about 0.7 s of CPU that most start-ups would spend for nothing).
  /// Empty where the start-up model was not fitted on this rig: on hardware no virtual-time
  /// recipe runs, and the paper's controller on self-sensing is refused (Calibrate fits ours only).
  std::function<estimation::PolynomialModel()> paper_model;
};

class BackendExtras {
 public:
  virtual ~BackendExtras() = default;
  /// Start-up (throws): the model the loop starts with.
  virtual StartupModel startup_model(const experiments::ProtocolConfig& p) = 0;
  /// Start-up (throws), for mocap.source qtm: the QTM client's config, once whatever serves it has
  /// started (the simulated rig's cameras, on ports of their own).
  virtual drivers::qtm::QtmClientConfig prepare_qtm(const rig::MocapConfig& m) = 0;
  /// The loop's, before each tick: true when this slot must pass without a tick (lock-step with
  /// the simulated QTM under --time-scale). `qtm` is the loop's QTM client, or null.
  virtual bool hold_tick(drivers::qtm::QtmClient* qtm) noexcept = 0;
  /// The loop's, after each tick.
  virtual void after_tick() noexcept = 0;
  /// The loop's: the rig's clock after `ticks` ticks of `tick_s` each.
  virtual std::chrono::nanoseconds rig_time(std::uint64_t ticks, double tick_s) const noexcept = 0;
  /// Fault scripts (InjectFault) reach the rig: the simulated rig only.
  virtual bool fault_injection() const noexcept = 0;
  /// The loop's: swaps `script` in (the old one comes back in it) and, when `clear`, clears the
  /// injected faults. Refused where fault_injection() is false.
  virtual safety::CommandResult inject(drivers::sim::FaultScript& script, std::vector<bool>& fired,
                                       bool clear) noexcept = 0;
  /// The loop's: the true tip, mm, where the rig is simulated (false on hardware).
  virtual bool truth_tip_mm(double (&p)[3]) const noexcept = 0;
  /// Slots the loop waited for the simulated QTM's frames (any thread).
  virtual std::uint64_t lockstep_waits() const noexcept = 0;
  /// After the loop and the QTM client have stopped.
  virtual void stop() noexcept = 0;
};

/// The start-up choices the extras need.
struct BackendExtrasConfig {
  drivers::sim::SimRigParams params;  ///< the simulated rig's, when shoulderd builds it
  double time_scale = 1.0;            ///< --time-scale
  rig::MocapConfig mocap;
};

/// Builds the simulated rig when `backend` is null, then the extras that fit the backend. Throws
/// InvalidArgument, naming the key, for what the backend cannot do (a time scale on hardware, the
/// simulated QTM without the simulated rig).
std::unique_ptr<BackendExtras> make_backend_extras(std::unique_ptr<drivers::RigBackend>& backend,
                                                   const BackendExtrasConfig& cfg);

}  // namespace hasel::service
