#include "hasel/control/tracking_metrics.h"

namespace hasel::control {

void TrackingMetrics::add(double t_s, const Eigen::Vector3d& reference, const Eigen::Vector3d* estimate,
                          const Eigen::Vector3d* mocap, const Eigen::Vector3d* truth) noexcept {
  if (!(t_s >= w_.run_from_s)) return;  // the lead-in (and a NaN time) counts nowhere
  const bool last = t_s >= w_.last_period_from_s;
  for (int window = 0; window < (last ? 2 : 1); ++window) {
    if (mocap != nullptr) {
      sums_[0][window].add(reference, *mocap);
      if (estimate != nullptr) sums_[2][window].add(*estimate, *mocap);
    }
    if (truth != nullptr) {
      sums_[1][window].add(reference, *truth);
      if (estimate != nullptr) sums_[3][window].add(*estimate, *truth);
    }
  }
}

TrackingReport TrackingMetrics::report() const noexcept {
  TrackingReport r;
  r.reference_run_vs_mocap = sums_[0][0].rmse();
  r.reference_last_period_vs_mocap = sums_[0][1].rmse();
  r.reference_run_vs_truth = sums_[1][0].rmse();
  r.reference_last_period_vs_truth = sums_[1][1].rmse();
  r.estimate_run_vs_mocap = sums_[2][0].rmse();
  r.estimate_last_period_vs_mocap = sums_[2][1].rmse();
  r.estimate_run_vs_truth = sums_[3][0].rmse();
  r.estimate_last_period_vs_truth = sums_[3][1].rmse();
  return r;
}

}  // namespace hasel::control
