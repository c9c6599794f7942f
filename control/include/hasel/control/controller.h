#pragma once
// Controllers map the reference and the feedback (both already in tendon space through T) to one
// HV request per muscle, in kV. Requests go to the safety supervisor, never to an amplifier.
#include <memory>
#include <string>
#include <string_view>

#include "hasel/common/channels.h"
#include "hasel/control/inverse_model.h"
#include "hasel/control/pid.h"

namespace hasel::control {

struct ControlInput {
  double t_s = 0.0;
  PerChannel q_ref_mm{};        ///< T(x_r)
  PerChannel q_ref_ahead_mm{};  ///< T(x_r(t + lookahead)), for feedforward through the actuator lag
  PerChannel q_fb_mm{};         ///< T(x_e) or T(x_mocap)
  bool feedback_valid = true;
};

class Controller {
 public:
  virtual ~Controller() = default;
  virtual void reset() = 0;
  /// One tick. Allocation-free, never throws.
  virtual void update(const ControlInput& in, PerChannel& request_kV) = 0;
  virtual std::string_view name() const = 0;
  /// How far ahead the controller wants the reference (0 for none).
  virtual double lookahead_s() const { return 0.0; }
  /// Bumpless transfer: takes over an arm that is being held by `held_kV` (what the amplifiers
  /// were last commanded), so that update() with `in` on the same tick requests the same. A run
  /// that starts away from rest and a new controller while Armed start here: a reset() there
  /// dropped the integrators that held the pose, and the arm sagged 7 mm before the loop caught
  /// it (issue 13). reset() is for a start from 0 V. Allocation-free, never throws.
  virtual void take_over(const ControlInput& in, const PerChannel& held_kV) {
    (void)in;
    (void)held_kV;
    reset();
  }
  /// True once the voltages it commands are a pose held (its feedback acts in full), so that a
  /// take-over can carry them on. False while it engages after a reset from 0 V (ff-pi's fade-in):
  /// those voltages are its own start-up, and a take-over of them held the arm near 0 V.
  virtual bool engaged() const { return true; }
  /// True when it holds every pose co-contracted (ff-pi's feedforward: ~2.5 kV a muscle at rest).
  /// Voltages held without it (the paper's PID holds rest near 0 V) are no pose it can take
  /// over: its integrators would cancel its feedforward for good (Runtime::carries_over).
  virtual bool co_contracts() const { return false; }
};

/// Requests 0 V on every channel: the arm hangs at rest on slack tendons. The live calibration's
/// rest phase uses it, so the estimator learns the pose every run starts from and every fault ends
/// in (issue 11, item 5).
class ZeroController final : public Controller {
 public:
  void reset() override {}
  void update(const ControlInput&, PerChannel& request_kV) override { request_kV = PerChannel{}; }
  std::string_view name() const override { return "zero"; }
};

/// The paper's controller: one PaperPid per muscle, output in amplifier input volts, converted to kV
/// through each channel's amplifier gain for the supervisor.
class PaperController final : public Controller {
 public:
  PaperController(const PaperGainSet& gains, const PerChannel& amp_gain_V_per_V, const PerChannel& limit_kV,
                  double output_lowpass_alpha);
  void reset() override;
  void update(const ControlInput& in, PerChannel& request_kV) override;
  void take_over(const ControlInput& in, const PerChannel& held_kV) override;
  std::string_view name() const override { return "paper"; }

 private:
  std::array<PaperPid, kNumChannels> pid_;
  PerChannel gain_kV_per_V_{};
};

struct FfPiGains {
  double kp_kV_per_mm = 1.0;    ///< proportional on the tendon-space error
  /// Integral, per second (not per tick). 7: the largest that keeps every plausible-range result
  /// below (60 rigs, joint friction 0.2-3x, a 15 ms extra lag, 16 ms of mocap latency); 8 lost
  /// the 15 ms lag and the 0.2x friction. Against 4, it halves the lag at the cone's edge, where
  /// the per-muscle inverse model misses the holding voltage by up to 0.4 kV (docs/EXPERIMENTS.md).
  double ki_kV_per_mm_s = 7.0;
  double lookahead_s = 0.04;    ///< feedforward lead over the hydraulic lag and the loop delay
  /// Derivative on the tendon-space error's rate (low-passed): the damping the joint's own
  /// friction does not supply on every plausible rig. Without it, the 6 of 20 seeds whose friction
  /// drew below ~0.6x nominal latched on every run; with 0.02 none does, and seed 1 holds joint
  /// friction 0.2-3x, a 15 ms extra HASEL lag and 16 ms of mocap latency; 0.05 latched at twice
  /// the friction, 0.1 on 12 rigs (docs/EXPERIMENTS.md, "Sweeps"; issue 13, item 6).
  double kd_kV_s_per_mm = 0.02;
  double derivative_tau_s = 0.02;  ///< the rate's first-order low-pass
  /// After a reset (arming, a new controller, a calibration phase) the feedback terms fade in over
  /// this long, a raised cosine from 0 to 1, while the feedforward takes up the co-contraction.
  /// Why: at 0 V the tendons hang slack, and while the first kV zip the pouches against slack
  /// tendons the sensing pouches report their own contraction, not the pose. The estimate then
  /// swings by tens of mm for ~0.1 s with the arm still at rest; at full gain the PI kicked on it,
  /// and on 1 rig in 20 the kick latched `oscillation` (issue 13; docs/EXPERIMENTS.md, "Sweeps").
  double engage_s = 0.5;
};

/// The largest ff-pi gains a rig config or a Configure accepts. At each, swept alone from the
/// defaults over the 20 plausible rigs of `shoulder-sim sweep --seeds 1-20`, only 1-2 of 80 runs
/// still held (the rest latched oscillation or saturation); at kp 4, ki 28 or kd 0.2 none did.
/// Larger gains could never run, only latch (docs/EXPERIMENTS.md, "Gain limits").
inline constexpr double kFfPiMaxKp_kV_per_mm = 2.0;
inline constexpr double kFfPiMaxKi_kV_per_mm_s = 20.0;
inline constexpr double kFfPiMaxKd_kV_s_per_mm = 0.15;

/// Ours: feedforward from the identified inverse actuator model, plus PI in tendon space.
class FfPiController final : public Controller {
 public:
  FfPiController(const ActuatorInverseModel& model, const FfPiGains& g, const PerChannel& limit_kV, double tick_s);
  void reset() override;
  void update(const ControlInput& in, PerChannel& request_kV) override;
  /// The integrators take the held voltage over; the fade-in carries on where it was.
  void take_over(const ControlInput& in, const PerChannel& held_kV) override;
  std::string_view name() const override { return "ff-pi"; }
  double lookahead_s() const override { return g_.lookahead_s; }
  bool engaged() const override { return feedback_weight() >= 1.0; }
  bool co_contracts() const override { return true; }

 private:
  ActuatorInverseModel model_;
  FfPiGains g_;
  PerChannel limit_kV_{};
  double tick_s_;
  double rate_alpha_;
  PerChannel integ_kV_{};
  PerChannel last_e_mm_{}, rate_mm_s_{};
  bool have_last_ = false;
  long ticks_since_reset_ = 0;
  double feedback_weight() const;
  bool feedback_ok(const ControlInput& in) const;
};

}  // namespace hasel::control
