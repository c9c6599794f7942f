#include "hasel/safety/output_stage.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "hasel/common/error.h"

namespace hasel::safety {

OutputStage::OutputStage(drivers::AmplifierOutputs& amps, const OutputConfig& cfg) : amps_(amps), cfg_(cfg) {
  require(cfg.tick_s > 0.0 && std::isfinite(cfg.tick_s), "tick_s", cfg.tick_s, "must be positive");
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const std::string ch = "channels." + std::string(kChannelNames[i]);
    const auto& c = cfg.channel[i];
    require(std::isfinite(c.limit_kV) && c.limit_kV >= 0.0 && c.limit_kV <= kHardCeiling_kV, ch + ".limit_kV",
            c.limit_kV, "must be in [0, 5.5] kV (the compiled-in ceiling)");
    require(std::isfinite(c.slew_kV_per_s) && c.slew_kV_per_s > 0.0, ch + ".slew_kV_per_s", c.slew_kV_per_s,
            "must be positive");
    const auto& info = amps.info(static_cast<Channel>(i));
    require(info.gain_V_per_V > 0.0, ch + ".amplifier.gain_V_per_V", info.gain_V_per_V, "must be positive");
    require(info.input_range_V > 0.0, ch + ".amplifier.input_range_V", info.input_range_V, "must be positive");
    gain_kV_per_V_[i] = info.gain_V_per_V * 1e-3;
    input_range_V_[i] = info.input_range_V;
  }
  // Start-up: 0 V on every channel, whatever the hardware held before.
  write(PerChannel{}, PerChannel{}, OutputReport{});
}

OutputReport OutputStage::apply(const PerChannel& request_kV, bool hv_allowed) {
  OutputReport rep;
  PerChannel target{}, slew{};
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    double r = request_kV[i];
    // 1. finite check: a NaN or inf never reaches the clamp; the channel's target becomes 0.
    if (!std::isfinite(r)) {
      rep.non_finite[i] = true;
      r = 0.0;
    }
    // 2. clamp to [0, limit_kV].
    const double c = std::clamp(r, 0.0, cfg_.channel[i].limit_kV);
    rep.clamped[i] = c != r;
    target[i] = hv_allowed ? c : 0.0;
    // Disarmed means 0 V now, so the rate limit only applies to HV that is allowed.
    slew[i] = hv_allowed ? cfg_.channel[i].slew_kV_per_s : 0.0;
  }
  return write(target, slew, rep);
}

OutputReport OutputStage::ramp_down(double rate_kV_per_s) {
  PerChannel slew{};
  slew.fill(rate_kV_per_s > 0.0 ? rate_kV_per_s : 0.0);
  return write(PerChannel{}, slew, OutputReport{});
}

OutputReport OutputStage::write(const PerChannel& target_kV, const PerChannel& slew_kV_per_s, OutputReport rep) {
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    // 3. slew limit (0 = no limit: used for an immediate drop to 0, which is always safe).
    double next = target_kV[i];
    if (slew_kV_per_s[i] > 0.0) {
      const double step = slew_kV_per_s[i] * cfg_.tick_s;
      next = std::clamp(target_kV[i], commanded_kV_[i] - step, commanded_kV_[i] + step);
      rep.slew_limited[i] = next != target_kV[i];
    }
    commanded_kV_[i] = next;
    // 4. unit conversion to amplifier input volts.
    double v = next / gain_kV_per_V_[i];
    // 5. the DAQ's analog-out range; never expected to trip after the clamp, so it is a fault.
    if (!(std::abs(v) <= input_range_V_[i])) {
      rep.out_of_range[i] = true;
      v = 0.0;
      commanded_kV_[i] = 0.0;
    }
    input_V_[i] = v;
  }
  const drivers::AmplifierCommand cmd(drivers::AmplifierCommand::Key{}, input_V_);
  rep.driver_error = !amps_.write(cmd);
  return rep;
}

}  // namespace hasel::safety
