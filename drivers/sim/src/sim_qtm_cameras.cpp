#include "hasel/drivers/sim/sim_qtm_cameras.h"

#include <array>
#include <chrono>

namespace hasel::drivers::sim {

SimQtmCameras::SimQtmCameras(const SimQtmCamerasConfig& cfg)
    : cfg_(cfg), server_(cfg.server, [this](CameraFrame& out) { return take(out); }) {}

void SimQtmCameras::offer_captures(const SimRig& rig) noexcept {
  std::array<MocapFrame, SimRig::kCaptureRing> f;
  const auto n = rig.captures_after(last_offered_, f);
  for (std::size_t i = 0; i < n; ++i) offer(f[i]);
}

void SimQtmCameras::offer(const MocapFrame& f) noexcept {
  last_offered_ = f.frame_number;
  Plain p{};
  // Into the cameras' frame: R_MB = R_MR R_RB, p_M = R_MR p_R + p_MR. Column-major, like Eigen.
  Eigen::Map<Eigen::Matrix3d>(p.R) = cfg_.R_MR * f.R_RB;
  Eigen::Map<Eigen::Vector3d>(p.p) = cfg_.R_MR * f.p_RB_mm + cfg_.p_MR_mm;
  p.frame_number = f.frame_number;
  p.timestamp_us = std::chrono::duration_cast<std::chrono::microseconds>(f.timestamp).count();
  p.tracked = f.valid;
  if (queue_.push(p)) server_.frame_ready();
}

bool SimQtmCameras::take(CameraFrame& out) {
  Plain p{};
  if (!queue_.pop(p)) return false;
  out.frame_number = p.frame_number;
  out.timestamp_us = p.timestamp_us;
  out.body.tracked = p.tracked;
  out.body.has_rotation = true;
  out.body.rotation = Eigen::Map<const Eigen::Matrix3d>(p.R);
  out.body.position_mm = Eigen::Map<const Eigen::Vector3d>(p.p);
  return true;
}

}  // namespace hasel::drivers::sim
