#pragma once
// Rotations and the paper's Euler convention ([P] "Terminology" and "Mapping Self-Sensing Voltages
// to Displacement"). Frames follow Drake's monogram habit: R_RL rotates link (L) coordinates into
// rig (R) coordinates; p_RT is the tip T seen from the rig origin O (ball centre).
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

namespace hasel {

/// R = Ry(theta) Rx(phi) with psi = 0: the composition the paper's Euler formulas invert.
inline Eigen::Matrix3d rotation_from_euler(double phi_rad, double theta_rad) {
  return (Eigen::AngleAxisd(theta_rad, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(phi_rad, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

struct EulerAngles {
  double phi_rad = 0.0;
  double theta_rad = 0.0;
};

/// phi = atan2(r32, r33), theta = atan2(-r31, sqrt(r32^2 + r33^2)) ([P] Section II-E).
inline EulerAngles euler_from_rotation(const Eigen::Matrix3d& R) {
  return {std::atan2(R(2, 1), R(2, 2)), std::atan2(-R(2, 0), std::hypot(R(2, 1), R(2, 2)))};
}

/// x = R x0 with x0 = (0, 0, -l_m) ([P] "Terminology").
inline Eigen::Vector3d tip_position_mm(const Eigen::Matrix3d& R_RL, double l_m_mm) {
  return R_RL * Eigen::Vector3d(0.0, 0.0, -l_m_mm);
}

/// The joint angles that put the tip at p (on or off the sphere; only its direction counts).
inline EulerAngles euler_from_tip(const Eigen::Vector3d& p_RT_mm) {
  const double r = p_RT_mm.norm();
  // x = -l s_theta c_phi, y = l s_phi, z = -l c_theta c_phi.
  return {std::asin(std::clamp(p_RT_mm.y() / r, -1.0, 1.0)), std::atan2(-p_RT_mm.x(), -p_RT_mm.z())};
}

}  // namespace hasel
