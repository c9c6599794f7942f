#pragma once
// The paper's estimator ([P] "Mapping Self-Sensing Voltages to Displacement"): a third-order
// polynomial regression (phi, theta) = f(V_phi1, V_phi2, V_theta1, V_theta2), all 35 monomials of
// the four inputs, on normalized inputs, fitted by ridge-regularized least squares.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "hasel/common/channels.h"

namespace hasel::estimation {

inline constexpr std::size_t kNumMonomials = 35;  // C(4 + 3, 3)
using Exponents = std::array<int, kNumChannels>;

/// The 35 exponent tuples in graded lexicographic order (degree 0, then 1, 2, 3).
const std::array<Exponents, kNumMonomials>& monomial_order();

/// One training sample: four sensing voltages and the mocap truth.
struct Sample {
  PerChannel voltage_V{};
  double phi_rad = 0.0;
  double theta_rad = 0.0;
};

/// Optional physics-based transform of each input before normalization. kInverseRc inverts the
/// paper's eq. 1, |V_H| = V_AC / sqrt(1 + (w R C_H)^2), to u = 1 / (w R C_H)
/// = 1 / sqrt((V_AC / |V_H|)^2 - 1): proportional to the sensing electrodes' separation for a
/// parallel-plate C_H, so nearly linear in displacement where |V_H| itself saturates.
enum class InputTransform { kNone, kInverseRc };

struct FitOptions {
  InputTransform transform = InputTransform::kNone;
  double excitation_rms_V = 7.0710678;  ///< V_AC at the sensing circuit, RMS (kInverseRc only)
  double ridge_lambda = 1e-6;   ///< relative to the mean diagonal of the normal matrix
  double test_fraction = 0.2;   ///< [P] test size 0.2
  double chunk_s = 1.0;         ///< split by contiguous chunks: neighbours in time are not independent
  double sample_period_s = 0.005;
  std::uint64_t seed = 1;
};

struct FitMetrics {
  double train_rmse_phi_deg = 0, train_rmse_theta_deg = 0;
  double test_rmse_phi_deg = 0, test_rmse_theta_deg = 0;
  double r2_phi = 0, r2_theta = 0, r2 = 0;  ///< on the test split; r2 is the mean of the two
  std::size_t train_samples = 0, test_samples = 0;
  /// The calibrated region (issue 13): the angle from rest, deg, that 99 % of the training poses
  /// lie within (a stray sample does not claim coverage). Beyond it the estimate extrapolates.
  double covered_cone_deg = 0;
};

/// How far past covered_cone_deg a self-sensing run may go (shoulderd refuses one beyond). The
/// covered cone is a 99th percentile, so it sits just inside the training's edge: 44.7 deg for
/// the boot calibration, whose path reaches 45.0. One degree admits the edge the calibration
/// itself drove and keeps out what the estimator has not seen (docs/EXPERIMENTS.md).
inline constexpr double kCalibratedRegionMargin_deg = 1.0;

/// What the training data was, kept in the model file.
struct Provenance {
  std::string source;      ///< e.g. "shoulder-sim calibrate"
  std::string front_end;   ///< "paper" or "lock-in"
  std::string sequence;    ///< name of the excitation sequence
  double duration_s = 0.0;
  std::uint64_t seed = 0;
  std::string software_version;
};

struct Prediction {
  double phi_rad = 0.0;
  double theta_rad = 0.0;
  bool in_range = true;  ///< false when an input lies outside the training range (+5 %)
};

class PolynomialModel {
 public:
  /// Fits on `samples` with an 80/20 chunked split. Throws InvalidArgument on too few, non-finite
  /// or degenerate samples, naming the problem.
  static PolynomialModel fit(const std::vector<Sample>& samples, const FitOptions& opt, const Provenance& prov);

  /// Allocation-free; safe in the tick. Non-finite inputs give NaN outputs and in_range = false.
  /// Inputs beyond the training range (+5 %) are saturated to it and flagged with in_range = false.
  Prediction predict(const PerChannel& voltage_V) const;

  std::string to_json() const;
  /// Throws IoError naming the key for malformed JSON.
  static PolynomialModel from_json(const std::string& text);
  void save(const std::string& path) const;
  static PolynomialModel load(const std::string& path);

  const FitMetrics& metrics() const { return metrics_; }
  const Provenance& provenance() const { return provenance_; }
  const PerChannel& input_min() const { return in_min_; }
  const PerChannel& input_max() const { return in_max_; }

 private:
  PerChannel transformed(const PerChannel& v) const;
  InputTransform transform_ = InputTransform::kNone;
  double excitation_rms_V_ = 0.0;
  PerChannel mean_{}, scale_{}, in_min_{}, in_max_{};
  std::array<double, kNumMonomials> coef_phi_{}, coef_theta_{};
  FitMetrics metrics_;
  Provenance provenance_;
};

}  // namespace hasel::estimation
