#pragma once
// The paper's tendon map T ([P] "Mapping task space to tendon space"): the controller's rough
// approximation of the tendon space. The simulated plant has its own 3-D geometry instead.
#include <Eigen/Core>

#include "hasel/common/channels.h"
#include "hasel/common/rotation.h"

namespace hasel::control {

struct TendonMapParams {
  double q_t_mm = 3.75;  ///< [P] half the maximum HASEL displacement
  double r_t_mm = 5.0;   ///< [P] attachment radius
};

/// q = T(x). x_t = R (0, 0, -r_t) is projected onto the plane through O as (x', y').
///
/// Convention: the paper names the projected axes x' and y' with q_phi depending on x', yet rolls phi
/// about x, which moves the tip along y. We take x' along the phi pair's line of action and y' along
/// the theta pair's: x' = -x_t.y, y' = x_t.x (the paper's figure rotated 90 deg about z). Then
/// contracting H_phi1 rolls phi positive and raises q_phi1, and contracting H_theta1 pitches theta
/// positive and raises q_theta1, so every per-muscle loop has negative feedback. At rest every
/// q is q_t.
inline PerChannel tendon_map(const Eigen::Vector3d& p_tip_mm, const TendonMapParams& p = {}) {
  const EulerAngles e = euler_from_tip(p_tip_mm);
  const Eigen::Vector3d x_t = rotation_from_euler(e.phi_rad, e.theta_rad) * Eigen::Vector3d(0, 0, -p.r_t_mm);
  const double xp = -x_t.y(), yp = x_t.x(), q = p.q_t_mm;
  return {std::hypot(q - xp, yp), std::hypot(q + xp, yp), std::hypot(xp, q - yp), std::hypot(xp, q + yp)};
}

}  // namespace hasel::control
