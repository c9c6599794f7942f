#include "hasel/rig/rig_loop.h"

#include <cmath>

namespace hasel::rig {

RigLoop::RigLoop(drivers::SensingDaq& daq, drivers::MotionCapture& mocap, safety::Supervisor& supervisor,
                 const RigLoopConfig& cfg)
    : daq_(daq), mocap_(mocap), supervisor_(supervisor), cfg_(cfg) {
  daq_.allocate(block_);  // the only allocation: at configure time
}

bool RigLoop::tick(TickRecord& out) {
  out.tick = tick_++;
  // 1. Sense.
  out.daq = daq_.read_block(block_);
  const bool daq_ok = out.daq == drivers::DaqStatus::kOk;
  if (daq_ok && front_end_ != nullptr) front_end_->process(block_, out.sensing_V);
  if (daq_ok && aux_front_end_ != nullptr) aux_front_end_->process(block_, out.sensing_aux_V);

  // 2. Estimate (self-sensing) and read the mocap.
  out.estimate_valid = false;
  if (daq_ok && model_ != nullptr) {
    const auto e = estimation::estimate_pose(*model_, out.sensing_V, cfg_.l_m_mm);
    out.estimate_valid = e.valid;
    out.estimate_in_range = e.in_range;
    out.phi_est_rad = e.phi_rad;
    out.theta_est_rad = e.theta_rad;
    out.p_est_mm = e.p_tip_mm;
    if (e.valid) out.q_est_mm = control::tendon_map(e.p_tip_mm, cfg_.tendon_map);
  }
  out.mocap_valid = false;
  if (mocap_.latest(frame_) && frame_.valid) {
    const double age_s = std::chrono::duration<double>(block_.timestamp - frame_.timestamp).count() +
                         static_cast<double>(block_.num_samples) / block_.sample_rate_Hz;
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

  // 3. Reference and control, in tendon space through T.
  out.request_kV.fill(0.0);
  out.t_s = static_cast<double>(traj_tick_) * cfg_.tick_s;
  if (trajectory_ != nullptr) {
    const auto ref = trajectory_->sample(out.t_s);
    out.p_ref_mm = ref.p_mm;
    out.q_ref_mm = control::tendon_map(ref.p_mm, cfg_.tendon_map);
    ++traj_tick_;
    if (controller_ != nullptr && daq_ok) {
      control::ControlInput in;
      in.t_s = out.t_s;
      in.q_ref_mm = out.q_ref_mm;
      const double la = controller_->lookahead_s();
      in.q_ref_ahead_mm = la > 0.0 ? control::tendon_map(trajectory_->sample(out.t_s + la).p_mm, cfg_.tendon_map)
                                   : out.q_ref_mm;
      const bool ss = feedback_ == Feedback::kSelfSensing;
      // Never close the loop on an extrapolated estimate: outside its training range a polynomial
      // is not a measurement. The controller then holds its integrators and runs on feedforward.
      in.feedback_valid = ss ? out.estimate_valid && out.estimate_in_range : out.mocap_valid;
      in.q_fb_mm = ss ? out.q_est_mm : out.q_mocap_mm;
      controller_->update(in, out.request_kV);
    }
  }

  // 4. The supervisor owns the only path to the amplifiers.
  supervisor_.tick(out.request_kV);
  out.commanded_kV = supervisor_.commanded_kV();
  out.state = supervisor_.state();
  return daq_ok;
}

}  // namespace hasel::rig
