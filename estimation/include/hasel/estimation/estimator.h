#pragma once
// Self-sensing estimate: voltages -> joint angles -> rotation -> tip position ([P] eq. 3 and the
// text after it: R from (phi_e, theta_e, psi = 0), then x_e = R (0, 0, -l_m)).
#include <Eigen/Core>

#include "hasel/common/rotation.h"
#include "hasel/estimation/polynomial_model.h"

namespace hasel::estimation {

struct Estimate {
  double phi_rad = 0.0;
  double theta_rad = 0.0;
  Eigen::Vector3d p_tip_mm = Eigen::Vector3d::Zero();
  bool in_range = false;
  bool valid = false;  ///< false for non-finite inputs
};

/// Allocation-free; safe in the tick.
inline Estimate estimate_pose(const PolynomialModel& model, const PerChannel& voltage_V, double l_m_mm) {
  const Prediction p = model.predict(voltage_V);
  Estimate e;
  e.valid = std::isfinite(p.phi_rad) && std::isfinite(p.theta_rad);
  if (!e.valid) return e;
  e.phi_rad = p.phi_rad;
  e.theta_rad = p.theta_rad;
  e.in_range = p.in_range;
  e.p_tip_mm = tip_position_mm(rotation_from_euler(p.phi_rad, p.theta_rad), l_m_mm);
  return e;
}

}  // namespace hasel::estimation
