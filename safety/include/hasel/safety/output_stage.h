#pragma once
// The only path to the amplifiers. Every channel's request passes one fixed pipeline each tick:
//   1. finite check  2. clamp to [0, limit_kV]  3. slew limit  4. kV -> amplifier input volts
//   5. check against the DAQ's analog-out range
// (libfranka filters, rate-limits, then checks finiteness; EPICS' ao record clips, then rate-limits).
#include <array>

#include "hasel/common/channels.h"
#include "hasel/drivers/amplifier.h"

namespace hasel::safety {

/// Compiled-in ceiling. Configuration may lower a channel's limit, never raise it past this.
inline constexpr double kHardCeiling_kV = 5.5;

struct ChannelLimits {
  double limit_kV = kHardCeiling_kV;   ///< per-channel clamp
  double slew_kV_per_s = 100.0;        ///< per-channel rate limit
};

struct OutputConfig {
  std::array<ChannelLimits, kNumChannels> channel{};
  double tick_s = 0.005;
};

/// Per-channel result flags of one pass, for the supervisor to act on.
struct OutputReport {
  std::array<bool, kNumChannels> non_finite{};
  std::array<bool, kNumChannels> clamped{};
  std::array<bool, kNumChannels> slew_limited{};
  std::array<bool, kNumChannels> out_of_range{};
  bool driver_error = false;
  bool any_fault() const {
    for (std::size_t i = 0; i < kNumChannels; ++i)
      if (non_finite[i] || out_of_range[i]) return true;
    return driver_error;
  }
};

class OutputStage {
 public:
  /// Throws InvalidArgument (naming the channel and key) for a limit above the ceiling, a
  /// non-positive slew rate, or an amplifier whose gain or range is unusable.
  OutputStage(drivers::AmplifierOutputs& amps, const OutputConfig& cfg);

  /// Runs the pipeline on `request_kV` and writes the amplifiers. With `hv_allowed` false the
  /// target is 0 V at once on every channel. Allocation-free, never throws.
  OutputReport apply(const PerChannel& request_kV, bool hv_allowed);
  /// Ramps toward 0 at `rate_kV_per_s` (a controlled discharge), or at once when rate <= 0.
  OutputReport ramp_down(double rate_kV_per_s);

  /// Replaces one channel's limits (the supervisor validates and logs; only while disarmed).
  void set_limits(std::size_t channel, const ChannelLimits& l) { cfg_.channel[channel] = l; }
  drivers::AmplifierOutputs& amplifiers() { return amps_; }
  const PerChannel& commanded_kV() const { return commanded_kV_; }
  const PerChannel& commanded_input_V() const { return input_V_; }
  const OutputConfig& config() const { return cfg_; }

 private:
  OutputReport write(const PerChannel& target_kV, const PerChannel& slew_kV_per_s, OutputReport rep);
  drivers::AmplifierOutputs& amps_;
  OutputConfig cfg_;
  PerChannel gain_kV_per_V_{};
  PerChannel input_range_V_{};
  PerChannel commanded_kV_{};
  PerChannel input_V_{};
};

}  // namespace hasel::safety
