#include "hasel/control/controller.h"

#include <algorithm>
#include <cmath>

#include "hasel/common/error.h"

namespace hasel::control {

PaperController::PaperController(const PaperGainSet& gains, const PerChannel& amp_gain, const PerChannel& limit_kV,
                                 double alpha) {
  require(alpha > 0.0 && alpha <= 1.0, "output_lowpass_alpha", alpha, "must be in (0, 1]");
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    require(amp_gain[i] > 0.0, "amplifier_gain_V_per_V", amp_gain[i], "must be positive");
    gain_kV_per_V_[i] = amp_gain[i] * 1e-3;
    pid_[i] = PaperPid(gains.gains[i], limit_kV[i] / gain_kV_per_V_[i], alpha);
  }
}

void PaperController::reset() {
  for (auto& p : pid_) p.reset();
}

void PaperController::update(const ControlInput& in, PerChannel& request_kV) {
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double e = in.feedback_valid ? in.q_ref_mm[i] - in.q_fb_mm[i] : 0.0;
    request_kV[i] = pid_[i].update(e) * gain_kV_per_V_[i];
  }
}

FfPiController::FfPiController(const ActuatorInverseModel& model, const FfPiGains& g, const PerChannel& limit_kV,
                               double tick_s)
    : model_(model), g_(g), limit_kV_(limit_kV), tick_s_(tick_s) {
  require(!model.empty(), "inverse_model", "empty", "ff-pi needs a fitted inverse actuator model (run calibration)");
  require(g.kp_kV_per_mm >= 0 && std::isfinite(g.kp_kV_per_mm), "kp_kV_per_mm", g.kp_kV_per_mm, "must be >= 0");
  require(g.ki_kV_per_mm_s >= 0 && std::isfinite(g.ki_kV_per_mm_s), "ki_kV_per_mm_s", g.ki_kV_per_mm_s, "must be >= 0");
  require(g.lookahead_s >= 0 && g.lookahead_s < 1.0, "lookahead_s", g.lookahead_s, "must be in [0, 1)");
}

void FfPiController::reset() { integ_kV_.fill(0.0); }

void FfPiController::update(const ControlInput& in, PerChannel& request_kV) {
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double ff = model_.voltage_kV(i, in.q_ref_ahead_mm[i]);
    const double e = in.feedback_valid && std::isfinite(in.q_fb_mm[i]) ? in.q_ref_mm[i] - in.q_fb_mm[i] : 0.0;
    const double unsat = ff + g_.kp_kV_per_mm * e + integ_kV_[i];
    const bool high = unsat > limit_kV_[i] && e > 0.0, low = unsat < 0.0 && e < 0.0;
    if (!high && !low) integ_kV_[i] += g_.ki_kV_per_mm_s * e * tick_s_;
    integ_kV_[i] = std::clamp(integ_kV_[i], -limit_kV_[i], limit_kV_[i]);
    request_kV[i] = std::clamp(ff + g_.kp_kV_per_mm * e + integ_kV_[i], 0.0, limit_kV_[i]);
  }
}

}  // namespace hasel::control
