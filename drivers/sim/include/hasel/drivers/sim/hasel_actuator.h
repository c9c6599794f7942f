#pragma once
// One simulated Peano-HASEL: the quasi-static force law plus its hydraulic lag and charge retention.
#include <algorithm>
#include <cmath>

#include "hasel/drivers/sim/sim_params.h"

namespace hasel::drivers::sim {

class HaselActuator {
 public:
  explicit HaselActuator(const HaselParams& p) : p_(p) {}

  /// Free (unloaded) contraction at drive voltage V, mm. Saturates as the pouches zip fully.
  double q_free_mm(double V_kV) const {
    const double s = V_kV * V_kV / (V_kV * V_kV + p_.V_half_kV * p_.V_half_kV);
    const double s5 = 25.0 / (25.0 + p_.V_half_kV * p_.V_half_kV);
    return p_.q_free_5kV_mm * s / s5;
  }
  /// Blocking force at drive voltage V, N (electrostatic force ~ V^2).
  double F_block_N(double V_kV) const { return p_.F_block_5kV_N * (V_kV * V_kV) / 25.0; }

  /// Tension the HASEL holds at contraction q (mm) for the present zipping state. q < 0 means
  /// stretched past flat, where the film takes the load. Zero when it could contract further.
  double tension_N(double q_mm) const {
    const double Vd = drive_kV();
    const double Fb = F_block_N(Vd);
    if (q_mm < 0.0) return Fb + p_.k_stretch_N_per_mm * (-q_mm);
    const double qf = q_free_mm(Vd);
    if (q_mm >= qf || qf <= 0.0) return 0.0;
    return Fb * (1.0 - q_mm / qf);
  }

  /// Advances the zipping state toward the applied voltage (exact first-order discretization).
  void step(double applied_kV, double dt_s) {
    // An injected extra hydraulic lag (HaselParams::extra_lag_s) filters the voltage first.
    if (p_.extra_lag_s > 0.0) {
      V_slow_kV_ = applied_kV + (V_slow_kV_ - applied_kV) * std::exp(-dt_s / p_.extra_lag_s);
      applied_kV = V_slow_kV_;
    }
    const double a = std::exp(-dt_s / p_.tau_s);
    V_eff_kV_ = applied_kV + (V_eff_kV_ - applied_kV) * a;
    const double target = p_.retention_fraction * std::min(1.0, std::max(0.0, V_eff_kV_) / 5.0);
    retention_ += (target - retention_) * (dt_s / p_.retention_tau_s);
  }

  /// The effective drive voltage of the force law (zipping state less charge retention), kV.
  double drive_kV() const { return std::max(0.0, V_eff_kV_) * (1.0 - retention_); }
  /// Fraction of the pouch length that is zipped, 0..1 (free contraction over its 5 kV value
  /// at saturation); the sensing pouch's bulge depends on it.
  double zip_fraction() const { return q_free_mm(drive_kV()) / (p_.q_free_5kV_mm * 1.25); }

  const HaselParams& params() const { return p_; }
  void reset() { V_eff_kV_ = 0.0; V_slow_kV_ = 0.0; retention_ = 0.0; }

 private:
  HaselParams p_;
  double V_eff_kV_ = 0.0;
  double V_slow_kV_ = 0.0;  ///< the extra lag's state (unused when extra_lag_s is 0)
  double retention_ = 0.0;
};

}  // namespace hasel::drivers::sim
