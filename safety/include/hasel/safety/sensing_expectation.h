#pragma once
// What each channel's sensing voltage should read for the (lagged) HV commanded to it: the
// reference of the breakdown / torn-pouch check. Identified at calibration from the rig's own
// data, as a monotone-free median table per channel.
#include <array>
#include <vector>

#include "hasel/common/channels.h"

namespace hasel::safety {

struct ExpectationSample {
  PerChannel lagged_kV{};
  PerChannel sensing_V{};
};

class SensingExpectation {
 public:
  static constexpr double kBin_kV = 0.25;
  static constexpr std::size_t kBins = 23;  // 0 .. 5.5 kV
  /// Throws InvalidArgument when a channel has fewer than 50 samples.
  static SensingExpectation fit(const std::vector<ExpectationSample>& samples);
  /// Expected V_H, and whether the table has data near this command.
  bool expected_V(std::size_t ch, double kV, double& out) const;

 private:
  std::array<std::array<double, kBins>, kNumChannels> median_{};
  std::array<std::array<bool, kBins>, kNumChannels> has_{};
};

}  // namespace hasel::safety
