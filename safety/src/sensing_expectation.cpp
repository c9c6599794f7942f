#include "hasel/safety/sensing_expectation.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "hasel/common/error.h"

namespace hasel::safety {

SensingExpectation SensingExpectation::fit(const std::vector<ExpectationSample>& samples) {
  SensingExpectation e;
  for (std::size_t c = 0; c < kNumChannels; ++c) {
    std::array<std::vector<double>, kBins> bins;
    std::size_t n = 0;
    for (const auto& s : samples) {
      if (!std::isfinite(s.lagged_kV[c]) || !std::isfinite(s.sensing_V[c]) || s.lagged_kV[c] < 0) continue;
      const auto b = static_cast<std::size_t>(s.lagged_kV[c] / kBin_kV);
      if (b >= kBins) continue;
      bins[b].push_back(s.sensing_V[c]);
      ++n;
    }
    require(n >= 50, "sensing_expectation." + std::string(kChannelNames[c]) + ".samples", n, "too few (need 50)");
    for (std::size_t b = 0; b < kBins; ++b) {
      if (bins[b].size() < 5) continue;
      auto& v = bins[b];
      std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
      e.median_[c][b] = v[v.size() / 2];
      e.has_[c][b] = true;
    }
  }
  return e;
}

bool SensingExpectation::expected_V(std::size_t ch, double kV, double& out) const {
  if (!std::isfinite(kV) || kV < 0) return false;
  const auto b = static_cast<std::size_t>(kV / kBin_kV);
  if (b >= kBins || !has_[ch][b]) return false;
  out = median_[ch][b];
  return true;
}

}  // namespace hasel::safety
