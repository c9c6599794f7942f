#pragma once
// One definition of a run's tracking error (issue 13), shared by shoulderd's recorder and
// shoulder-sim's protocol. Before, the service measured every repeat after the lead-in against
// mocap and shoulder-sim the last period against the true tip: for the paper's controller a 2-3x
// difference on the same trajectory, under one name.
//
// Two windows of trajectory time: the whole run after the lead-in (and the settle, where there is
// one), and its last period. Two references for the arm's pose: the motion capture (the rig's
// measurement, where it has a fresh frame) and the true tip (only a simulated rig knows it). The
// reference's error and the self-sensing estimate's, each in all four.
#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <string_view>

#include <Eigen/Core>

namespace hasel::control {

/// Trajectory times, s.
struct TrackingWindows {
  double run_from_s = 0.0;          ///< after the lead-in (and settle): Sequenced::main_start_s()
  double last_period_from_s = 0.0;  ///< the last period: Sequenced::measured_start_s()
};

/// A root-mean-square of a 3-D error, with how many ticks it is over (0: NaN).
struct Rmse {
  double mm = std::numeric_limits<double>::quiet_NaN();
  std::size_t samples = 0;
  bool known() const { return samples > 0; }
};

/// A root-mean-square being accumulated; non-finite errors are left out. Allocation-free.
struct RmseSum {
  double se = 0.0;
  std::size_t n = 0;
  void add(const Eigen::Vector3d& a, const Eigen::Vector3d& b) noexcept {
    const double e2 = (a - b).squaredNorm();
    if (!std::isfinite(e2)) return;
    se += e2;
    ++n;
  }
  Rmse rmse() const noexcept { return n == 0 ? Rmse{} : Rmse{std::sqrt(se / static_cast<double>(n)), n}; }
};

/// The named figures. `reference_*`: the reference against the arm; `estimate_*`: the
/// self-sensing estimate against the arm (whatever the feedback).
struct TrackingReport {
  Rmse reference_run_vs_mocap, reference_last_period_vs_mocap;
  Rmse reference_run_vs_truth, reference_last_period_vs_truth;
  Rmse estimate_run_vs_mocap, estimate_last_period_vs_mocap;
  Rmse estimate_run_vs_truth, estimate_last_period_vs_truth;
};

/// The figures' names, as every output writes them (docs/EXPERIMENTS.md, "One RMSE definition").
/// For each: f(name, rmse).
template <typename F>
void for_each_metric(const TrackingReport& r, F&& f) {
  f(std::string_view("reference_run_vs_mocap_mm"), r.reference_run_vs_mocap);
  f(std::string_view("reference_last_period_vs_mocap_mm"), r.reference_last_period_vs_mocap);
  f(std::string_view("reference_run_vs_truth_mm"), r.reference_run_vs_truth);
  f(std::string_view("reference_last_period_vs_truth_mm"), r.reference_last_period_vs_truth);
  f(std::string_view("estimate_run_vs_mocap_mm"), r.estimate_run_vs_mocap);
  f(std::string_view("estimate_last_period_vs_mocap_mm"), r.estimate_last_period_vs_mocap);
  f(std::string_view("estimate_run_vs_truth_mm"), r.estimate_run_vs_truth);
  f(std::string_view("estimate_last_period_vs_truth_mm"), r.estimate_last_period_vs_truth);
}

/// Accumulates one run, tick by tick. Allocation-free.
class TrackingMetrics {
 public:
  explicit TrackingMetrics(const TrackingWindows& w = {}) : w_(w) {}
  /// One tick at trajectory time t_s. A pose that is not known this tick is null (no fresh mocap
  /// frame; no true tip on a real rig; no valid estimate). Non-finite errors are left out.
  void add(double t_s, const Eigen::Vector3d& reference, const Eigen::Vector3d* estimate, const Eigen::Vector3d* mocap,
           const Eigen::Vector3d* truth) noexcept;
  TrackingReport report() const noexcept;
  const TrackingWindows& windows() const { return w_; }

 private:
  TrackingWindows w_;
  // [what][window]: what = reference/estimate x mocap/truth; window = run, last period.
  RmseSum sums_[4][2];
};

/// The error by how far the reference is from rest (issue 13: a spiral to the cone's edge), in
/// 5 deg bands of the reference's workspace angle, over the run after the lead-in. The reference
/// against the true tip and the estimate against the true tip (the controller's share and the
/// estimator's), and the reference against mocap for a rig without a true tip.
struct ConeBand {
  double from_deg = 0.0, to_deg = 0.0;
  Rmse reference_vs_truth, estimate_vs_truth, reference_vs_mocap;
};
class ConeBandErrors {
 public:
  static constexpr double kBandDeg = 5.0;
  static constexpr std::size_t kBands = 10;  ///< 0-50 deg: the 45 deg cone and the workspace fault's margin
  explicit ConeBandErrors(double run_from_s = 0.0) : run_from_s_(run_from_s) {}
  /// As TrackingMetrics::add. A reference beyond the last band counts in the last.
  void add(double t_s, const Eigen::Vector3d& reference, const Eigen::Vector3d* estimate, const Eigen::Vector3d* mocap,
           const Eigen::Vector3d* truth) noexcept;
  /// The bands with at least one sample, from the centre out.
  std::array<ConeBand, kBands> report(std::size_t& count) const noexcept;

 private:
  double run_from_s_;
  RmseSum sums_[kBands][3];  // [band][reference vs truth, estimate vs truth, reference vs mocap]
};

}  // namespace hasel::control
