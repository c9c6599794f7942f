#pragma once
// The paper's PID, one per muscle ([P] "Control Architecture", Table II), in its discrete per-tick
// form so that Table II's gains apply verbatim:
//   u_k = Kp e_k + Ki sum_{j<=k} e_j + Kd (e_k - e_{k-1}),   e = q_r - q_e in mm (tendon space),
// u in amplifier *input* volts. Units: Kp [V/mm], Ki [V/(mm tick)], Kd [V tick/mm].
#include <algorithm>
#include <array>
#include <cmath>

#include "hasel/common/channels.h"

namespace hasel::control {

struct PidGains {
  double kp_V_per_mm = 0.0;
  double ki_V_per_mm_tick = 0.0;
  double kd_V_tick_per_mm = 0.0;
  bool operator==(const PidGains&) const = default;
};

/// Table II, per muscle in channel order (phi1, phi2, theta1, theta2).
struct PaperGainSet {
  std::array<PidGains, kNumChannels> gains;
  bool operator==(const PaperGainSet&) const = default;
};
enum class PaperRun { kLemniscateSelfSensing, kLemniscateMocap, kStarSelfSensing, kStarMocap };
PaperGainSet table_ii_gains(PaperRun run);

class PaperPid {
 public:
  /// output_max_V: the largest amplifier input (limit_kV / gain). lowpass_alpha in (0, 1]: the
  /// one-pole output filter's coefficient per tick (1 = no filter; [P]: self-sensing needed one).
  PaperPid(const PidGains& g = {}, double output_max_V = 5.5, double lowpass_alpha = 1.0)
      : g_(g), u_max_(output_max_V), alpha_(lowpass_alpha) {}

  double update(double e_mm) {
    if (!std::isfinite(e_mm)) return out_;  // hold: the caller reports the bad input
    const double d = primed_ ? e_mm - e_prev_ : 0.0;
    e_prev_ = e_mm;
    primed_ = true;
    const double unsat = g_.kp_V_per_mm * e_mm + integ_ + g_.ki_V_per_mm_tick * e_mm + g_.kd_V_tick_per_mm * d;
    // Anti-windup by conditional integration: the integrator does not push further into a limit.
    const bool high = unsat > u_max_ && e_mm > 0.0, low = unsat < 0.0 && e_mm < 0.0;
    if (!high && !low) integ_ += g_.ki_V_per_mm_tick * e_mm;
    integ_ = std::clamp(integ_, -u_max_, u_max_);
    const double u = std::clamp(g_.kp_V_per_mm * e_mm + integ_ + g_.kd_V_tick_per_mm * d, 0.0, u_max_);
    out_ += alpha_ * (u - out_);
    return out_;  // never negative: a HASEL only pulls, and the supervisor clamps again
  }
  void reset() { integ_ = e_prev_ = out_ = 0.0; primed_ = false; }
  /// Bumpless transfer: the next update(e_mm) returns u_V (within [0, output_max]): the integrator
  /// takes up what the proportional and this tick's integral part do not, the filter starts at it.
  void take_over(double e_mm, double u_V) {
    if (!std::isfinite(e_mm)) e_mm = 0.0;
    u_V = std::isfinite(u_V) ? std::clamp(u_V, 0.0, u_max_) : 0.0;
    integ_ = std::clamp(u_V - (g_.kp_V_per_mm + g_.ki_V_per_mm_tick) * e_mm, -u_max_, u_max_);
    e_prev_ = e_mm;
    primed_ = true;
    out_ = u_V;
  }
  double integrator() const { return integ_; }

 private:
  PidGains g_;
  double u_max_, alpha_;
  double integ_ = 0.0, e_prev_ = 0.0, out_ = 0.0;
  bool primed_ = false;
};

}  // namespace hasel::control
