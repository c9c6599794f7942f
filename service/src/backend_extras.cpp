#include "hasel/service/backend_extras.h"

#include <cstdio>

#include <spdlog/spdlog.h>

#include "hasel/common/error.h"
#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/drivers/sim/sim_qtm_cameras.h"

namespace hasel::service {
namespace {

StartupModel calibrated_in_virtual_time(const experiments::ProtocolConfig& p, bool this_rig, const char* what) {
  // experiments::run_calibration: the paper's open-loop and mocap-feedback calibration sequences on
  // a simulated rig with p's parameters, in virtual time (about 2 s of CPU).
  auto cal = std::make_shared<experiments::CalibrationResult>(experiments::run_calibration(p));
  // Said at start-up: the estimator covers less than the path asked (GetInfo's covered cone says
  // how much), and a self-sensing run beyond it is refused.
  for (const auto& f : cal->phase_faults) spdlog::warn("start-up calibration: phase {}", f);
  StartupModel m;
  m.fit = std::make_unique<experiments::LiveCalibrationFit>(
      experiments::LiveCalibrationFit{cal->lockin_model, cal->inverse, cal->expectation, std::nullopt});
  m.fitted_on_this_rig = this_rig;
  // As shoulder-sim fits it for its self-sensing runs (one implementation): A + B and the logs of
  // the paper controller's own mocap runs, on this calibration's rig.
  if (this_rig) m.paper_model = [cal, p] { return experiments::paper_model_with_its_run_logs(p, *cal); };
  char buf[200];
  std::snprintf(buf, sizeof buf, "%s, calibrated in virtual time (%.0f s simulated)", what, cal->simulated_s);
  m.provenance = buf;
  return m;
}

/// The simulated rig: the default backend, and the only one with a simulator's extras.
class SimExtras final : public BackendExtras {
 public:
  SimExtras(drivers::sim::SimBackend& sim, const BackendExtrasConfig& cfg) : sim_(sim), cfg_(cfg) {}

  StartupModel startup_model(const experiments::ProtocolConfig& p) override {
    // The plant the loop drives has the parameters calibrated on: the model is this rig's.
    return calibrated_in_virtual_time(p, true, "the simulated rig");
  }

  drivers::qtm::QtmClientConfig prepare_qtm(const rig::MocapConfig& m) override {
    auto q = m.qtm;
    if (!m.simulated_qtm) return q;  // a real QTM that watches a simulated rig: as configured
    // The simulated rig's cameras as a QTM on loopback: they report in the simulated lab's frame,
    // at their own rate and latency, untracked during an injected mocap loss.
    drivers::sim::SimQtmCamerasConfig k;
    k.server.base_port = q.base_port;
    k.server.body_name = q.body;
    k.server.rate_Hz = cfg_.params.mocap.rate_Hz;
    k.R_MR = m.sim_R_MR;
    k.p_MR_mm = m.sim_p_MR_mm;
    cameras_ = std::make_unique<drivers::sim::SimQtmCameras>(k);
    cameras_->start();  // throws IoError when the ports are taken
    q.base_port = static_cast<std::uint16_t>(q.big_endian ? cameras_->server().big_endian_port() - 2
                                                          : cameras_->server().little_endian_port() - 1);
    // Every camera frame is streamed (AllFrames, or a rate at or above the cameras'): only then is
    // the newest offered frame one the client must receive, which lock-step waits for.
    lockstep_ = cfg_.time_scale > 1.0 && (q.all_frames || q.rate_Hz >= cfg_.params.mocap.rate_Hz);
    return q;
  }

  bool hold_tick(drivers::qtm::QtmClient* qtm) noexcept override {
    // Co-simulation under --time-scale: the simulated QTM's frames cross real sockets and threads
    // in wall time, and at x20 a 5 ms host stall of those threads would be 100 ms of rig time, a
    // mocap loss that models nothing. So the simulated rig waits for the frames it has handed out:
    // this tick's slot passes without a tick (plant, loop and supervisor all pause together, as in
    // a loop stall under --time-scale) until the client has the newest one. Never a wait: at most
    // kMaxSkips slots in a row, then the loop goes on and a real loss ages as it should. A client
    // that stays behind that long (a frozen stream) is left behind: no more waiting until it has
    // caught up, so the rig never crawls at one tick per kMaxSkips.
    if (lockstep_ && qtm != nullptr && cameras_->last_offered() != 0 && qtm->connected()) {
      drivers::MocapFrame f;
      const bool caught_up = qtm->latest(f) && f.frame_number >= cameras_->last_offered();
      if (caught_up) given_up_ = false;
      if (!caught_up && !given_up_) {
        if (++skips_ < kMaxSkips) {
          waits_.fetch_add(1, std::memory_order_relaxed);
          return true;
        }
        given_up_ = true;
      }
    }
    skips_ = 0;
    return false;
  }

  void after_tick() noexcept override {
    // The cameras' frames of this block go out over the RT protocol as captured (wait-free: a
    // queue and an eventfd write), and the loop reads them back through its QTM client on a later
    // tick. The hand-over (to the end of this tick, then the network, then the next tick's read)
    // is the camera-to-client latency here: 5-10 ms at 200 Hz, where the in-process path models
    // 4 ms plus the wait for the next tick (docs/MOCAP.md).
    if (cameras_) cameras_->offer_captures(sim_.rig());
  }

  std::chrono::nanoseconds rig_time(std::uint64_t, double) const noexcept override { return sim_.rig().now(); }
  bool truth_tip_mm(double (&p)[3]) const noexcept override {
    const auto& t = sim_.rig().truth().p_tip_mm;
    for (int i = 0; i < 3; ++i) p[i] = t(i);
    return true;
  }

  bool fault_injection() const noexcept override { return true; }
  safety::CommandResult inject(drivers::sim::FaultScript& script, std::vector<bool>& fired, bool clear) noexcept override {
    if (clear) sim_.rig().clear_faults();
    sim_.rig().swap_fault_script(script, fired);  // built off the loop; the old one leaves in `script`
    return safety::CommandResult::accepted();
  }

  std::uint64_t lockstep_waits() const noexcept override { return waits_.load(std::memory_order_relaxed); }
  void stop() noexcept override {
    if (cameras_) cameras_->stop();
  }

 private:
  static constexpr int kMaxSkips = 200;  // x20: 50 ms of wall time
  drivers::sim::SimBackend& sim_;
  BackendExtrasConfig cfg_;
  std::unique_ptr<drivers::sim::SimQtmCameras> cameras_;
  bool lockstep_ = false;   // simulated QTM under --time-scale: wait for frames in flight
  int skips_ = 0;           // the loop's: slots skipped in a row
  bool given_up_ = false;   // the loop's: the client fell behind for good; until it catches up
  std::atomic<std::uint64_t> waits_{0};
};

/// A hardware backend (the paper's rig on NI-DAQmx): real time only, its own clock, no simulator.
class HardwareExtras final : public BackendExtras {
 public:
  HardwareExtras(std::string backend_name, const BackendExtrasConfig& cfg) : name_(std::move(backend_name)) {
    char scale[32];  // every digit: 1.0000001 is not 1 (an outside test saw "--time-scale = 1" refused)
    std::snprintf(scale, sizeof scale, "%.17g", cfg.time_scale);
    require(cfg.time_scale == 1.0, "--time-scale", std::string(scale), "a hardware backend runs in real time only (1)");
    require(!(cfg.mocap.source == rig::MocapSource::kQtm && cfg.mocap.simulated_qtm), "mocap.simulated_qtm.enabled",
            "true", "the simulated QTM serves the simulated rig's cameras; with backend " + name_ + " use a real QTM");
  }

  StartupModel startup_model(const experiments::ProtocolConfig& p) override {
    // Nothing has been measured on this rig yet. The nominal model is the paper rig's (Table I),
    // fitted on the simulated rig: a placeholder whose inverse model is mocap feedback's
    // feedforward, while self-sensing and the sensing-model check wait for Calibrate
    // (fitted_on_this_rig false).
    return calibrated_in_virtual_time(p, false, "nominal: the paper's rig as simulated, not this rig");
  }

  drivers::qtm::QtmClientConfig prepare_qtm(const rig::MocapConfig& m) override { return m.qtm; }
  bool hold_tick(drivers::qtm::QtmClient*) noexcept override { return false; }
  void after_tick() noexcept override {}
  std::chrono::nanoseconds rig_time(std::uint64_t ticks, double tick_s) const noexcept override {
    // The loop's ticks, one DAQ block each: the DAQ's sample clock, which paces the loop.
    return std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(ticks + 1) * tick_s * 1e9));
  }
  bool truth_tip_mm(double (&)[3]) const noexcept override { return false; }  // the real arm's is unknown
  bool fault_injection() const noexcept override { return false; }
  safety::CommandResult inject(drivers::sim::FaultScript&, std::vector<bool>&, bool) noexcept override {
    // The service refuses InjectFault first (FAILED_PRECONDITION); this is the last line.
    return safety::CommandResult::refused("refused: fault injection exists only on the simulated rig (backend %s)",
                                          name_.c_str());
  }
  std::uint64_t lockstep_waits() const noexcept override { return 0; }
  void stop() noexcept override {}

 private:
  std::string name_;
};

}  // namespace

std::unique_ptr<BackendExtras> make_backend_extras(std::unique_ptr<drivers::RigBackend>& backend,
                                                   const BackendExtrasConfig& cfg) {
  if (!backend) backend = std::make_unique<drivers::sim::SimBackend>(cfg.params);
  if (auto* sim = dynamic_cast<drivers::sim::SimBackend*>(backend.get())) return std::make_unique<SimExtras>(*sim, cfg);
  return std::make_unique<HardwareExtras>(backend->info().name, cfg);
}

}  // namespace hasel::service
