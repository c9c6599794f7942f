#pragma once
// The simulated rig's cameras served as a Qualisys Track Manager (issue 6, `mocap: qtm` on the
// simulated rig). The rig produces its camera frames in its own virtual time (SimRig: 150 Hz, the
// camera latency, occasional lost frames, the body untracked during an injected mocap loss); the
// control loop offers each new one here, and a QtmServer in camera mode streams it over the real RT
// protocol to whoever connects, the rig's own QtmClient included. So with `mocap: qtm` the mocap
// feedback crosses real TCP (or UDP) and the real packet layer, end to end.
//
// The cameras report in their own (lab) frame, not the rig's: the rig sits in the lab at
// `R_MR`/`p_MR_mm`, and the client has to map it back with its configured transform, as on the
// real rig.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>

#include <boost/lockfree/spsc_queue.hpp>
#include "hasel/drivers/motion_capture.h"
#include "hasel/drivers/sim/qtm_server.h"
#include "hasel/drivers/sim/sim_rig.h"

namespace hasel::drivers::sim {

struct SimQtmCamerasConfig {
  QtmServerConfig server;  ///< port, body name, camera rate (the rig's mocap rate)
  /// The rig frame's pose in the cameras' frame: p_lab = R_MR p_rig + p_MR_mm.
  Eigen::Matrix3d R_MR = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_MR_mm = Eigen::Vector3d::Zero();
};

class SimQtmCameras {
 public:
  explicit SimQtmCameras(const SimQtmCamerasConfig& cfg);
  void start() { server_.start(); }  ///< throws IoError when it cannot bind
  void stop() { server_.stop(); }
  /// The control loop, after each tick: hands the rig's camera frames captured since the last
  /// call (SimRig::captures_after) to the server. Wait-free, allocation-free. One thread only.
  void offer_captures(const SimRig& rig) noexcept;
  /// One frame in the rig frame (tests feed their own). The server streams it if its number is
  /// new. Same thread as offer_captures.
  void offer(const MocapFrame& rig_frame) noexcept;
  /// The number of the newest frame handed over; 0 before the first.
  std::uint32_t last_offered() const { return last_offered_; }
  QtmServer& server() { return server_; }

 private:
  struct Plain {  // trivially copyable, for the wait-free queue
    double R[9];
    double p[3];
    std::uint32_t frame_number;
    std::int64_t timestamp_us;
    bool tracked;
  };
  bool take(CameraFrame& out);

  SimQtmCamerasConfig cfg_;
  // Every frame, not only the newest: at a high time scale the loop can offer two before the I/O
  // thread wakes, and a frame lost in this hand-over would be our artefact, not the cameras'. Full
  // (the I/O thread stalled for 64 frames): the frame is dropped, and the client sees a gap.
  boost::lockfree::spsc_queue<Plain, boost::lockfree::capacity<64>> queue_;
  std::uint32_t last_offered_ = 0;
  QtmServer server_;
};

}  // namespace hasel::drivers::sim
