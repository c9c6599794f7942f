#include "hasel/safety/supervisor.h"

#include "hasel/common/error.h"

namespace hasel::safety {

std::string_view to_string(SupervisorState s) {
  switch (s) {
    case SupervisorState::kDisarmed: return "disarmed";
    case SupervisorState::kArmed: return "armed";
    case SupervisorState::kRunning: return "running";
    case SupervisorState::kStopping: return "stopping";
    case SupervisorState::kFault: return "fault";
  }
  return "unknown";
}

Supervisor::Supervisor(drivers::AmplifierOutputs& amps, const SupervisorConfig& cfg) : cfg_(cfg), out_(amps, cfg.output) {
  require(cfg.discharge_rate_kV_per_s > 0.0, "discharge_rate_kV_per_s", cfg.discharge_rate_kV_per_s, "must be positive");
}

bool Supervisor::arm() {
  if (state_ != SupervisorState::kDisarmed) return false;
  state_ = SupervisorState::kArmed;
  return true;
}
bool Supervisor::start_running() {
  if (state_ != SupervisorState::kArmed) return false;
  state_ = SupervisorState::kRunning;
  return true;
}
void Supervisor::stop() {
  if (state_ == SupervisorState::kArmed || state_ == SupervisorState::kRunning) state_ = SupervisorState::kStopping;
}
void Supervisor::disarm() {
  if (state_ == SupervisorState::kFault) return;
  state_ = SupervisorState::kDisarmed;
  out_.apply(PerChannel{}, false);
}
bool Supervisor::reset_fault() {
  if (state_ != SupervisorState::kFault) return false;
  state_ = SupervisorState::kDisarmed;
  return true;
}

OutputReport Supervisor::tick(const PerChannel& request_kV) {
  OutputReport rep;
  switch (state_) {
    case SupervisorState::kArmed:
    case SupervisorState::kRunning:
      rep = out_.apply(request_kV, true);
      if (rep.any_fault()) {
        state_ = SupervisorState::kFault;
        rep = out_.ramp_down(cfg_.discharge_rate_kV_per_s);
      }
      break;
    case SupervisorState::kStopping: {
      rep = out_.ramp_down(cfg_.discharge_rate_kV_per_s);
      bool zero = true;
      for (double v : out_.commanded_kV()) zero = zero && v == 0.0;
      if (zero) state_ = SupervisorState::kDisarmed;
      break;
    }
    case SupervisorState::kFault:
      rep = out_.ramp_down(cfg_.discharge_rate_kV_per_s);
      break;
    case SupervisorState::kDisarmed:
      rep = out_.apply(PerChannel{}, false);
      break;
  }
  return rep;
}

}  // namespace hasel::safety
