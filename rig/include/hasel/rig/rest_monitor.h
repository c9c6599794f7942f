#pragma once
// Whether the arm hangs still, for Arm. Armed holds the rest pose from a reference at rest and a
// run starts from where the arm is, so an arm armed while it still swings back after a ramp-down
// is pulled about by the hold, and a run sent at once starts off its own reference. Measured on
// the simulated rig (an outside test, issue 13): after a Disarm from 32 deg the tip stays > 1 mm
// from rest for ~0.9 s of rig time, at up to 290 mm/s, and a run sent right after an Arm there
// started 12-17 mm off.
//
// Still means: by mocap, the tip has stayed inside a small ball for `still_s`. The ball follows
// the tip (an anchor re-set whenever the tip leaves it), so an arm that static friction holds a
// little off rest is still too. Without mocap nothing sees the arm: then the outputs must have
// held 0 V for `without_mocap_s`, longer than the swing takes to die out.
#include <Eigen/Core>

namespace hasel::rig {

struct RestMonitorConfig {
  double band_mm = 1.0;          ///< the ball's radius: 20x the mocap's noise ([P] Qualisys, ~0.05 mm)
  double still_s = 0.3;          ///< about half the hanging arm's swing period (~0.6 s)
  double without_mocap_s = 2.0;  ///< twice the 0.9 s measured swing-out, where no camera can tell
  double mocap_fresh_s = 0.1;    ///< a mocap frame older than this does not count as seeing the arm
};

/// Loop thread only (update and the queries); allocation-free.
class RestMonitor {
 public:
  explicit RestMonitor(const RestMonitorConfig& c = {}) noexcept : c_(c) {}

  /// Every tick, with the rig time, whether every output is at 0 V, and the tip by mocap.
  void update(double t_s, bool outputs_zero, bool mocap_valid, const Eigen::Vector3d& p_mocap_mm) noexcept {
    if (!started_) zero_since_s_ = still_since_s_ = t_s, started_ = true;
    if (!outputs_zero) zero_since_s_ = t_s;
    if (mocap_valid) {
      const double off = (p_mocap_mm - anchor_mm_).norm();
      if (!have_anchor_ || off > c_.band_mm || t_s - last_mocap_s_ > c_.mocap_fresh_s) {
        if (have_anchor_ && off > c_.band_mm) last_move_mm_ = off;
        anchor_mm_ = p_mocap_mm;
        still_since_s_ = t_s;
        have_anchor_ = true;
      }
      last_mocap_s_ = t_s;
    }
  }

  /// Mocap sees the arm (a frame within mocap_fresh_s).
  bool seen(double t_s) const noexcept { return have_anchor_ && t_s - last_mocap_s_ <= c_.mocap_fresh_s; }
  /// How long the arm has been still by mocap, or the outputs at 0 V without it.
  double still_for_s(double t_s) const noexcept { return t_s - (seen(t_s) ? still_since_s_ : zero_since_s_); }
  double needed_s(double t_s) const noexcept { return seen(t_s) ? c_.still_s : c_.without_mocap_s; }
  bool at_rest(double t_s) const noexcept { return started_ && still_for_s(t_s) >= needed_s(t_s); }
  /// The last step out of the ball (mm): how far the tip moved when it was last seen moving.
  double last_move_mm() const noexcept { return last_move_mm_; }
  const RestMonitorConfig& config() const noexcept { return c_; }

 private:
  RestMonitorConfig c_;
  bool started_ = false, have_anchor_ = false;
  Eigen::Vector3d anchor_mm_ = Eigen::Vector3d::Zero();
  double still_since_s_ = 0.0, zero_since_s_ = 0.0, last_mocap_s_ = 0.0, last_move_mm_ = 0.0;
};

}  // namespace hasel::rig
