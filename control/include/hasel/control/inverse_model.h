#pragma once
// Inverse actuator model for feedforward: per muscle, the HV that holds tendon-space displacement q.
// It is identified from calibration data (mocap pose -> T -> q, against the commanded kV), not from
// the plant's internals: the controller knows only what a lab could measure.
#include <array>
#include <vector>

#include "hasel/common/channels.h"

namespace hasel::control {

struct InverseSample {
  PerChannel q_mm{};   ///< T(x) of the measured pose
  PerChannel hv_kV{};  ///< commanded HV at that moment
};

class ActuatorInverseModel {
 public:
  static constexpr double kBin_mm = 0.2;
  static constexpr double kQMax_mm = 9.0;
  static constexpr std::size_t kBins = static_cast<std::size_t>(kQMax_mm / kBin_mm) + 1;

  /// Fits a monotone table per muscle from samples where that muscle was pulling
  /// (hv > min_active_kV). Below the lowest observed q the voltage tapers linearly to 0 over
  /// taper_mm. The long default taper is a co-contraction floor: an antagonist stays near taut
  /// instead of going slack, and a slack HASEL's sensing pouch reports its own free contraction,
  /// not the pose, which is what made self-sensing ambiguous at the lobe ends (docs/EXPERIMENTS.md).
  /// Throws InvalidArgument when a muscle has too few active samples.
  static ActuatorInverseModel fit(const std::vector<InverseSample>& samples, double min_active_kV = 0.3,
                                  double taper_mm = 8.0);

  /// Voltage for displacement q on channel ch, kV (>= 0). Allocation-free.
  double voltage_kV(std::size_t ch, double q_mm) const;
  bool empty() const { return !fitted_; }

 private:
  std::array<std::array<double, kBins>, kNumChannels> table_{};
  bool fitted_ = false;
};

}  // namespace hasel::control
