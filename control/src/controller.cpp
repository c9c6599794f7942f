#include "hasel/control/controller.h"

#include <algorithm>
#include <cmath>
#include <numbers>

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

void PaperController::take_over(const ControlInput& in, const PerChannel& held_kV) {
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double e = in.feedback_valid ? in.q_ref_mm[i] - in.q_fb_mm[i] : 0.0;
    pid_[i].take_over(e, held_kV[i] / gain_kV_per_V_[i]);
  }
}

void PaperController::update(const ControlInput& in, PerChannel& request_kV) {
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double e = in.feedback_valid ? in.q_ref_mm[i] - in.q_fb_mm[i] : 0.0;
    request_kV[i] = pid_[i].update(e) * gain_kV_per_V_[i];
  }
}

FfPiController::FfPiController(const ActuatorInverseModel& model, const FfPiGains& g, const PerChannel& limit_kV,
                               double tick_s)
    : model_(model), g_(g), limit_kV_(limit_kV), tick_s_(tick_s),
      rate_alpha_(g.derivative_tau_s > 0.0 ? 1.0 - std::exp(-tick_s / g.derivative_tau_s) : 1.0) {
  require(!model.empty(), "inverse_model", "empty", "ff-pi needs a fitted inverse actuator model (run calibration)");
  require(g.kp_kV_per_mm >= 0 && std::isfinite(g.kp_kV_per_mm), "kp_kV_per_mm", g.kp_kV_per_mm, "must be >= 0");
  require(g.ki_kV_per_mm_s >= 0 && std::isfinite(g.ki_kV_per_mm_s), "ki_kV_per_mm_s", g.ki_kV_per_mm_s, "must be >= 0");
  require(g.lookahead_s >= 0 && g.lookahead_s < 1.0, "lookahead_s", g.lookahead_s, "must be in [0, 1)");
  require(g.kd_kV_s_per_mm >= 0 && std::isfinite(g.kd_kV_s_per_mm), "kd_kV_s_per_mm", g.kd_kV_s_per_mm, "must be >= 0");
  require(g.derivative_tau_s >= 0 && g.derivative_tau_s <= 1.0, "derivative_tau_s", g.derivative_tau_s,
          "must be in [0, 1] s");
  require(g.engage_s >= 0 && g.engage_s <= 5.0, "engage_s", g.engage_s, "must be in [0, 5] s");
}

void FfPiController::reset() {
  integ_kV_.fill(0.0);
  rate_mm_s_.fill(0.0);
  have_last_ = false;
  ticks_since_reset_ = 0;
}

double FfPiController::feedback_weight() const {
  // 0 on the first tick after a reset, 1 from engage_s on, a raised cosine between (FfPiGains).
  const double x = g_.engage_s > 0.0 ? static_cast<double>(ticks_since_reset_) * tick_s_ / g_.engage_s : 1.0;
  return x >= 1.0 ? 1.0 : 0.5 - 0.5 * std::cos(std::numbers::pi * x);
}

bool FfPiController::feedback_ok(const ControlInput& in) const {
  bool valid = in.feedback_valid;
  for (std::size_t i = 0; i < kNumChannels; ++i) valid = valid && std::isfinite(in.q_fb_mm[i]);
  return valid;
}

void FfPiController::take_over(const ControlInput& in, const PerChannel& held_kV) {
  const bool valid = feedback_ok(in);
  const double w = feedback_weight();
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double e = valid ? w * (in.q_ref_mm[i] - in.q_fb_mm[i]) : 0.0;
    const double held = std::isfinite(held_kV[i]) ? std::clamp(held_kV[i], 0.0, limit_kV_[i]) : 0.0;
    // update() on this tick: ff + kp e + (integ + ki e dt), with no rate yet.
    const double ff = model_.voltage_kV(i, in.q_ref_ahead_mm[i]);
    integ_kV_[i] = std::clamp(held - ff - (g_.kp_kV_per_mm + g_.ki_kV_per_mm_s * tick_s_) * e, -limit_kV_[i], limit_kV_[i]);
    rate_mm_s_[i] = 0.0;
    last_e_mm_[i] = e;
  }
  have_last_ = valid;
}

void FfPiController::update(const ControlInput& in, PerChannel& request_kV) {
  const bool valid = feedback_ok(in);
  const double w = feedback_weight();
  if (w < 1.0) ++ticks_since_reset_;
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const double ff = model_.voltage_kV(i, in.q_ref_ahead_mm[i]);
    const double e = valid ? w * (in.q_ref_mm[i] - in.q_fb_mm[i]) : 0.0;
    // The error's rate, low-passed: damping the joint's own friction does not supply on every rig
    // (issue 13, item 6). Without feedback it decays; the first tick back has no rate.
    const double de = valid && have_last_ ? (e - last_e_mm_[i]) / tick_s_ : 0.0;
    rate_mm_s_[i] += rate_alpha_ * (de - rate_mm_s_[i]);
    last_e_mm_[i] = e;
    const double pd = g_.kp_kV_per_mm * e + g_.kd_kV_s_per_mm * rate_mm_s_[i];
    const double unsat = ff + pd + integ_kV_[i];
    const bool high = unsat > limit_kV_[i] && e > 0.0, low = unsat < 0.0 && e < 0.0;
    if (!high && !low) integ_kV_[i] += g_.ki_kV_per_mm_s * e * tick_s_;
    integ_kV_[i] = std::clamp(integ_kV_[i], -limit_kV_[i], limit_kV_[i]);
    request_kV[i] = std::clamp(ff + pd + integ_kV_[i], 0.0, limit_kV_[i]);
  }
  have_last_ = valid;
}

}  // namespace hasel::control
