#include "hasel/drivers/sim/sim_backend.h"

namespace hasel::drivers::sim {

SimBackend::SimBackend(const SimRigParams& params) : rig_(params) {
  rig_.set_hv_enabled(false);  // a backend starts with HV enable off; the supervisor drives it
}

bool SimBackend::activate() {
  rig_.set_hv_enabled(false);
  return true;
}

void SimBackend::deactivate() noexcept {
  rig_.set_hv_enabled(false);
  rig_.amplifiers().emergency_zero();
}

bool SimBackend::recover() {
  rig_.set_hv_enabled(false);
  rig_.amplifiers().release_emergency();
  return true;
}

BackendInfo SimBackend::info() const {
  BackendInfo b;
  b.name = "sim";
  b.pacing = LoopPacing::kHostClock;
  b.devices.push_back({"simulated rig", "sensing DAQ (4 AI), 4 amplifier inputs, interlock in, HV enable out",
                       "the paper's rig as a physical model, seed " + std::to_string(rig_.params().seed)});
  for (std::size_t i = 0; i < kNumChannels; ++i) b.amplifiers[i] = rig_.amplifiers().info(static_cast<Channel>(i));
  b.excitation_nominal_Hz = rig_.params().sensing.excitation_frequency_Hz;
  return b;
}

}  // namespace hasel::drivers::sim
