#pragma once
// The paper's single-HASEL test rig ([P] "Design of Actuator and Self-Sensing": strain at different
// loads, displacement by a laser sensor): one actuator, a hanging mass, a voltage step.
#include "hasel/drivers/sim/sim_params.h"

namespace hasel::drivers::sim {

struct StepResult {
  double displacement_mm = 0.0;  ///< laser reading: settled position minus the unactuated one
  double strain = 0.0;           ///< displacement / active length
  double rise_time_10_90_s = 0.0;
};

/// Applies a voltage step through the amplifier model and reads the settled displacement.
StepResult run_hanging_load_step(const HaselParams& hasel, const AmplifierParams& amp, double step_kV,
                                 double load_kg, double duration_s = 2.0);

}  // namespace hasel::drivers::sim
