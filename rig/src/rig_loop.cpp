#include "hasel/rig/rig_loop.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace hasel::rig {

RigLoop::RigLoop(drivers::SensingDaq& daq, drivers::MotionCapture& mocap, drivers::AmplifierOutputs& amps,
                 safety::Supervisor& supervisor, const RigLoopConfig& cfg)
    : daq_(daq), mocap_(mocap), amps_(amps), supervisor_(supervisor), cfg_(cfg),
      limiter_(cfg.l_m_mm, cfg.tick_s, cfg.reference_limits) {
  daq_.allocate(block_);  // the only allocations: at configure time
  previous_codes_.assign(block_.codes.size(), 0);
}

bool RigLoop::tick(TickRecord& out) {
  if (watchdog_ != nullptr) watchdog_->heartbeat();
  out.tick = tick_++;
  // 1. Sense.
  out.daq = daq_.read_block(block_);
  // The interlock after the block: on hardware the line is sampled with it, so an opening is seen
  // (and HV dropped) in the tick whose block saw it.
  if (interlock_ != nullptr) interlock_closed_ = interlock_->closed();
  const bool daq_ok = out.daq == drivers::DaqStatus::kOk;
  auto& in = inputs_;
  in.sensing_stuck.fill(false);
  if (daq_ok) {
    // A live analog input never repeats a whole block bit for bit: noise alone prevents it.
    for (std::size_t c = 0; c < kNumChannels && have_previous_; ++c) {
      bool same = true;
      for (std::size_t k = 0; k < block_.num_samples && same; ++k)
        same = block_.codes[k * kNumChannels + c] == previous_codes_[k * kNumChannels + c];
      in.sensing_stuck[c] = same;
    }
    std::copy(block_.codes.begin(), block_.codes.end(), previous_codes_.begin());
    have_previous_ = true;
  }
  if (daq_ok && front_end_ != nullptr) front_end_->process(block_, out.sensing_V);
  if (daq_ok && aux_front_end_ != nullptr) aux_front_end_->process(block_, out.sensing_aux_V);

  // 2. Estimate (self-sensing) and read the mocap.
  out.estimate_valid = false;
  if (daq_ok && model_ != nullptr) {
    const bool aux = estimator_input_ == EstimatorInput::kAuxFrontEnd && aux_front_end_ != nullptr;
    const auto e = estimation::estimate_pose(*model_, aux ? out.sensing_aux_V : out.sensing_V, cfg_.l_m_mm);
    out.estimate_valid = e.valid;
    out.estimate_in_range = e.in_range;
    out.phi_est_rad = e.phi_rad;
    out.theta_est_rad = e.theta_rad;
    out.p_est_mm = e.p_tip_mm;
    if (e.valid) out.q_est_mm = control::tendon_map(e.p_tip_mm, cfg_.tendon_map);
  }
  out.mocap_valid = false;
  // The rig's clock at this tick: the end of its block, or, for a tick without one, a period past
  // the last. Regression (an outside test): a failed read left block_ as it was, so the age was
  // measured to the last good block and the last frame stayed fresh for ever (StreamState showed
  // mocap_valid with a frozen pose until a reset).
  if (daq_ok)
    block_end_ = block_.timestamp + std::chrono::nanoseconds(static_cast<std::int64_t>(
                                        1e9 * static_cast<double>(block_.num_samples) / block_.sample_rate_Hz));
  else
    block_end_ += std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 * cfg_.tick_s));
  const auto block_end = block_end_;
  // The supervisor's mocap age is the time since the last *tracked* frame: one untracked frame
  // (an occlusion, QTM's NaN body) is not a lost link, but a body that stays untracked is.
  // Before any tracked frame the age counts from the loop's first block: "no frame this long".
  const bool tracked = mocap_.latest(frame_) && frame_.valid;
  if (tracked) last_valid_frame_ = frame_.timestamp;
  else if (last_valid_frame_.count() < 0 && daq_ok) last_valid_frame_ = block_.timestamp;
  const double age_s = last_valid_frame_.count() < 0
                           ? 1e9
                           : std::chrono::duration<double>(block_end - last_valid_frame_).count();
  if (tracked) {
    if (age_s <= cfg_.mocap_stale_s) {
      out.mocap_valid = true;
      const auto e = euler_from_rotation(frame_.R_RB);
      out.phi_mocap_rad = e.phi_rad;
      out.theta_mocap_rad = e.theta_rad;
      // [P] x = R x0 from the measured rotation.
      out.p_mocap_mm = tip_position_mm(frame_.R_RB, cfg_.l_m_mm);
      out.q_mocap_mm = control::tendon_map(out.p_mocap_mm, cfg_.tendon_map);
    }
  }

  // 3. Reference and control, in tendon space through T. A tick without a DAQ block holds the
  // last request: one lost block is survivable, and the supervisor counts the failures.
  out.request_kV = daq_ok ? PerChannel{} : last_request_kV_;
  out.t_s = static_cast<double>(traj_tick_) * cfg_.tick_s;
  out.reference_limited = false;
  if (trajectory_ != nullptr) {
    // The last line behind validation: the controller's reference never exceeds the motion limits.
    trajectory_->advance(out.t_s);  // a live trajectory (teleop) reads its setpoints here
    out.p_ref_mm = limiter_.step(trajectory_->sample(out.t_s).p_mm);
    out.reference_limited = limiter_.limiting();
    if (out.reference_limited) ++limited_ticks_;
    out.q_ref_mm = control::tendon_map(out.p_ref_mm, cfg_.tendon_map);
    ++traj_tick_;
    if (controller_ != nullptr && daq_ok) {
      control::ControlInput ci;
      ci.t_s = out.t_s;
      ci.q_ref_mm = out.q_ref_mm;
      const double la = controller_->lookahead_s();
      // While the limiter acts, the trajectory's future is not where the reference goes: no look-ahead.
      ci.q_ref_ahead_mm = la > 0.0 && !out.reference_limited
                              ? control::tendon_map(trajectory_->sample(out.t_s + la).p_mm, cfg_.tendon_map)
                              : out.q_ref_mm;
      const bool ss = feedback_ == Feedback::kSelfSensing;
      // Never close the loop on an extrapolated estimate: outside its training range a polynomial
      // is not a measurement. The controller then holds its integrators and runs on feedforward.
      ci.feedback_valid = ss ? out.estimate_valid && out.estimate_in_range : out.mocap_valid;
      ci.q_fb_mm = ss ? out.q_est_mm : out.q_mocap_mm;
      if (take_over_) {
        controller_->take_over(ci, supervisor_.commanded_kV());
        take_over_ = false;
      }
      controller_->update(ci, out.request_kV);
    }
  }
  if (daq_ok) last_request_kV_ = out.request_kV;

  // 4. The supervisor owns the only path to the amplifiers.
  const bool ss = feedback_ == Feedback::kSelfSensing;
  in.tick = out.tick;
  // Rig time for the fault log and the black box, on the same clock as the recordings: the loop's
  // own ticks (one block each, so the DAQ's sample clock); trajectory time restarts every run.
  in.t_s = static_cast<double>(out.tick) * cfg_.tick_s;
  in.trajectory_t_s = out.t_s;
  in.tick_s = cfg_.tick_s;
  in.daq = out.daq;
  in.first_sample = block_.first_sample;
  in.num_samples = block_.num_samples;
  in.expected_samples = daq_.block_size();
  in.sensing_V = out.sensing_V;
  in.excitation_rms_V = block_.excitation.amplitude_V / std::numbers::sqrt2;
  in.estimator_in_use = ss && controller_ != nullptr;
  in.estimate_in_range = out.estimate_valid && out.estimate_in_range;
  in.phi_est_rad = out.phi_est_rad;
  in.theta_est_rad = out.theta_est_rad;
  in.mocap_in_use = !ss && controller_ != nullptr;
  in.mocap_valid = out.mocap_valid;
  in.mocap_age_s = age_s;
  in.phi_mocap_rad = out.phi_mocap_rad;
  in.theta_mocap_rad = out.theta_mocap_rad;
  in.tracking_active = trajectory_ != nullptr && controller_ != nullptr;
  in.tracking_error_mm = ss ? (out.estimate_valid ? (out.p_ref_mm - out.p_est_mm).norm() : 0.0)
                            : (out.mocap_valid ? (out.p_ref_mm - out.p_mocap_mm).norm() : 0.0);
  for (std::size_t c = 0; c < kNumChannels; ++c) in.amplifier_fault[c] = amps_.status(static_cast<Channel>(c)).fault;
  in.interlock_closed = interlock_closed_;
  in.missed_periods = missed_periods_;
  missed_periods_ = 0;
  supervisor_.tick(out.request_kV, in);
  out.commanded_kV = supervisor_.commanded_kV();
  out.state = supervisor_.state();
  return daq_ok;
}

}  // namespace hasel::rig
