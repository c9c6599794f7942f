#include "hasel/control/tracking_metrics.h"

#include <algorithm>
#include <numbers>

#include "hasel/control/trajectory.h"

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

void ConeBandErrors::add(double t_s, const Eigen::Vector3d& reference, const Eigen::Vector3d* estimate,
                         const Eigen::Vector3d* mocap, const Eigen::Vector3d* truth) noexcept {
  if (!(t_s >= run_from_s_)) return;
  const double deg = workspace_angle_rad(reference) * 180.0 / std::numbers::pi;
  if (!std::isfinite(deg)) return;
  const auto b = std::min(kBands - 1, static_cast<std::size_t>(std::max(0.0, deg) / kBandDeg));
  if (truth != nullptr) {
    sums_[b][0].add(reference, *truth);
    if (estimate != nullptr) sums_[b][1].add(*estimate, *truth);
  }
  if (mocap != nullptr) sums_[b][2].add(reference, *mocap);
}

std::array<ConeBand, ConeBandErrors::kBands> ConeBandErrors::report(std::size_t& count) const noexcept {
  std::array<ConeBand, kBands> out{};
  count = 0;
  for (std::size_t b = 0; b < kBands; ++b) {
    if (sums_[b][0].n + sums_[b][1].n + sums_[b][2].n == 0) continue;
    auto& o = out[count++];
    o.from_deg = static_cast<double>(b) * kBandDeg;
    o.to_deg = o.from_deg + kBandDeg;
    o.reference_vs_truth = sums_[b][0].rmse();
    o.estimate_vs_truth = sums_[b][1].rmse();
    o.reference_vs_mocap = sums_[b][2].rmse();
  }
  return out;
}

}  // namespace hasel::control
