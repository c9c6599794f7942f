#pragma once
// Motion capture: 6-DoF frames at 150 Hz (paper, "Experimental Setup": Qualisys, nine cameras).
#include <Eigen/Core>
#include <chrono>
#include <cstdint>

namespace hasel::drivers {

/// One rigid-body frame in the rig frame. R_RB rotates body into rig coordinates.
struct MocapFrame {
  Eigen::Matrix3d R_RB = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_RB_mm = Eigen::Vector3d::Zero();  ///< body origin in the rig frame, mm
  std::uint32_t frame_number = 0;
  std::chrono::nanoseconds timestamp{0};  ///< capture time of the frame
  bool valid = false;                     ///< false when the body is not tracked
};

class MotionCapture {
 public:
  virtual ~MotionCapture() = default;
  virtual double rate_Hz() const = 0;
  /// Copies the newest frame received so far into `out`. Never blocks; returns false if no frame
  /// has arrived yet.
  virtual bool latest(MocapFrame& out) = 0;
};

}  // namespace hasel::drivers
