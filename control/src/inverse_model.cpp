#include "hasel/control/inverse_model.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "hasel/common/error.h"

namespace hasel::control {

ActuatorInverseModel ActuatorInverseModel::fit(const std::vector<InverseSample>& samples, double min_active_kV,
                                               double taper_mm) {
  ActuatorInverseModel m;
  for (std::size_t ch = 0; ch < kNumChannels; ++ch) {
    std::array<std::vector<double>, kBins> bins;
    std::size_t active = 0;
    for (const auto& s : samples) {
      if (!(s.hv_kV[ch] > min_active_kV) || !std::isfinite(s.q_mm[ch])) continue;
      const double b = s.q_mm[ch] / kBin_mm;
      if (b < 0 || b >= static_cast<double>(kBins)) continue;
      bins[static_cast<std::size_t>(b)].push_back(s.hv_kV[ch]);
      ++active;
    }
    require(active >= 50, std::string("inverse_model.") + std::string(kChannelNames[ch]) + ".active_samples", active,
            "too few samples with the muscle pulling (need 50)");
    auto& t = m.table_[ch];
    std::array<bool, kBins> has{};
    for (std::size_t b = 0; b < kBins; ++b) {
      if (bins[b].size() < 3) continue;
      auto& v = bins[b];
      std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
      t[b] = v[v.size() / 2];
      has[b] = true;
    }
    std::size_t first = kBins, last = 0;
    for (std::size_t b = 0; b < kBins; ++b)
      if (has[b]) { first = std::min(first, b); last = std::max(last, b); }
    // Interior gaps: linear between neighbours; monotone by a running maximum.
    for (std::size_t b = first; b <= last; ++b) {
      if (has[b]) continue;
      std::size_t n = b + 1;
      while (!has[n]) ++n;
      std::size_t p = b - 1;
      t[b] = t[p] + (t[n] - t[p]) * static_cast<double>(b - p) / static_cast<double>(n - p);
      has[b] = true;
    }
    for (std::size_t b = first + 1; b <= last; ++b) t[b] = std::max(t[b], t[b - 1]);
    // Below: taper to 0; above: hold the last value (the supervisor's limit caps it anyway).
    const double taper_bins = std::max(1.0, taper_mm / kBin_mm);
    for (std::size_t b = 0; b < first; ++b) {
      const double f = 1.0 - static_cast<double>(first - b) / taper_bins;
      t[b] = std::max(0.0, f) * t[first];
    }
    for (std::size_t b = last + 1; b < kBins; ++b) t[b] = t[last];
  }
  m.fitted_ = true;
  return m;
}

double ActuatorInverseModel::voltage_kV(std::size_t ch, double q_mm) const {
  if (!fitted_ || !std::isfinite(q_mm)) return 0.0;
  const double b = std::clamp(q_mm / kBin_mm, 0.0, static_cast<double>(kBins - 1));
  const auto i = static_cast<std::size_t>(b);
  if (i + 1 >= kBins) return table_[ch][kBins - 1];
  const double f = b - static_cast<double>(i);
  return table_[ch][i] + f * (table_[ch][i + 1] - table_[ch][i]);
}

}  // namespace hasel::control
