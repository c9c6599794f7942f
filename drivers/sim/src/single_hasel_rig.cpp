#include "hasel/drivers/sim/single_hasel_rig.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "hasel/common/error.h"
#include "hasel/drivers/sim/hasel_actuator.h"

namespace hasel::drivers::sim {

StepResult run_hanging_load_step(const HaselParams& hp, const AmplifierParams& amp, double step_kV,
                                 double load_kg, double duration_s) {
  require(load_kg > 0.0, "load_kg", load_kg, "must be positive");
  require(step_kV >= 0.0 && step_kV <= amp.ceiling_kV, "step_kV", step_kV, "must be within the amplifier's range");
  HaselActuator h(hp);
  const double dt = 1e-4;
  const double W = load_kg * kGravity_m_per_s2;  // N
  // Unactuated: the film carries the load, stretched by W / k.
  double q = -W / hp.k_stretch_N_per_mm, v = 0.0;  // mm, mm/s
  const double q0 = q;
  double hv = 0.0;
  const int steps = static_cast<int>(duration_s / dt);
  const int avg_from = static_cast<int>(0.9 * steps);
  double sum = 0.0;
  int count = 0;
  double t10 = -1, t90 = -1;
  // Expected final displacement for the rise time (the static law).
  const double expected = h.q_free_mm(step_kV) * (1.0 - W / h.F_block_N(step_kV)) - q0;
  for (int k = 0; k < steps; ++k) {
    const double dv = (step_kV - hv) * (1.0 - std::exp(-2.0 * std::numbers::pi * amp.bandwidth_Hz * dt));
    hv += std::clamp(dv, -amp.slew_kV_per_s * dt, amp.slew_kV_per_s * dt);
    h.step(hv, dt);
    double F = h.tension_N(q);
    if (F > 0.0) F = std::max(0.0, F - hp.damping_N_s_per_mm * v);
    // m a = F - W, in mm/s^2 (F in N, mass in kg -> m/s^2 * 1e3).
    const double acc = (F - W) / load_kg * 1e3;
    v += acc * dt;
    q += v * dt;
    const double d = q - q0;
    const double t = k * dt;
    if (t10 < 0 && d >= 0.1 * expected) t10 = t;
    if (t90 < 0 && d >= 0.9 * expected) t90 = t;
    if (k >= avg_from) { sum += d; ++count; }
  }
  StepResult r;
  r.displacement_mm = sum / count;
  r.strain = r.displacement_mm / hp.active_length_mm;
  r.rise_time_10_90_s = (t10 >= 0 && t90 >= 0) ? t90 - t10 : -1.0;
  return r;
}

}  // namespace hasel::drivers::sim
