#pragma once
// Motion capture from a Qualisys Track Manager over its RT protocol (shared/reference/qtm-rt-protocol.md).
// Boost.Asio on the client's own I/O thread, never the control thread: it connects to base+1
// (little-endian, TCP_NODELAY), checks the welcome, negotiates the version from 1.28 down, sends
// GetState, logs QTMVersion, finds the configured body in the GetParameters 6D XML (tinyxml2), and
// streams 6D frames over TCP or UDP. Frames reach the loop through a seqlock (latest()).
//
// A lost link reconnects with backoff; meanwhile the newest frame ages and the supervisor's
// mocap-lost check acts. Any protocol error resets the connection.
#include <Eigen/Core>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "hasel/common/seqlock.h"
#include "hasel/drivers/motion_capture.h"
#include "hasel/drivers/qtm/protocol.h"

namespace hasel::drivers::qtm {

struct QtmClientConfig {
  std::string host = "127.0.0.1";
  std::uint16_t base_port = 22222;  ///< the client connects to base+1 (little-endian)
  bool big_endian = false;          ///< connect to base+2 and speak big-endian instead
  std::string body = "shoulder";    ///< the rigid body's name in QTM
  double rate_Hz = 150.0;           ///< StreamFrames Frequency:N ([P] 150 Hz); the silence timeout's scale
  bool all_frames = false;          ///< StreamFrames AllFrames instead: every camera frame
  bool udp = false;                 ///< stream over UDP to `udp_port` (0: any free port)
  std::uint16_t udp_port = 0;
  /// Mocap frame -> rig frame: p_rig = R_RM p_mocap + p_RM_mm, R_RB = R_RM R_MB.
  Eigen::Matrix3d R_RM = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_RM_mm = Eigen::Vector3d::Zero();
  std::chrono::milliseconds reply_timeout{2000};
  std::chrono::milliseconds backoff_min{100}, backoff_max{2000};
  /// The port the client talks to: base+1 is QTM's little-endian port, base+2 its big-endian one.
  int port() const { return base_port + (big_endian ? 2 : 1); }
};

/// What the client has seen (any thread).
struct QtmClientStats {
  std::uint64_t connects = 0, frames = 0, untracked = 0, gaps = 0, regressions = 0, protocol_errors = 0, events = 0;
  int version_minor = 0;
  std::string qtm_version, last_error;
  int body_index = -1;
};

class QtmClient final : public MotionCapture {
 public:
  /// `clock` stamps each frame on arrival, in the clock the loop compares frames against (the
  /// DAQ's). Default: steady_clock since its epoch.
  explicit QtmClient(const QtmClientConfig& cfg, std::function<std::chrono::nanoseconds()> clock = {});
  ~QtmClient() override;
  QtmClient(const QtmClient&) = delete;
  QtmClient& operator=(const QtmClient&) = delete;

  void start();
  void stop();
  double rate_Hz() const override { return cfg_.rate_Hz; }
  const QtmClientConfig& config() const { return cfg_; }
  bool latest(MocapFrame& out) override;
  QtmClientStats stats() const;
  bool connected() const { return connected_.load(); }

  /// The transform that maps a body measured at `p_mocap`/`R_mocap` onto a known rig pose
  /// `p_rig`/`R_rig` (calibration from a known pose: the arm at rest).
  static void transform_from_known_pose(const Eigen::Matrix3d& R_mocap, const Eigen::Vector3d& p_mocap_mm,
                                        const Eigen::Matrix3d& R_rig, const Eigen::Vector3d& p_rig_mm,
                                        Eigen::Matrix3d& R_RM, Eigen::Vector3d& p_RM_mm);

  /// Finds a body's index (data order) in GetParameters 6D XML; -1 when absent. Throws
  /// InvalidArgument when the XML does not parse or has no The_6D.
  static int body_index(const std::string& xml, const std::string& body);

 private:
  struct Impl;
  struct Plain {  // trivially copyable for the seqlock
    double R[9];
    double p[3];
    std::uint32_t frame_number;
    std::int64_t timestamp_ns;
    bool valid;
  };
  void publish(const Plain& f) { slot_.publish(f); }
  QtmClientConfig cfg_;
  std::function<std::chrono::nanoseconds()> clock_;
  std::unique_ptr<Impl> impl_;
  std::atomic<bool> running_{false}, connected_{false};
  SeqlockSlot<Plain> slot_;  // single writer: the I/O thread
  mutable std::mutex stats_mu_;
  QtmClientStats stats_;
  std::thread thread_;
};

}  // namespace hasel::drivers::qtm
