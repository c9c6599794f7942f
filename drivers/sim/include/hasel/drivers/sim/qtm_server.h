#pragma once
// A simulated Qualisys Track Manager RT server (shared/reference/qtm-rt-protocol.md, "What a faithful
// test server does"), for tests in-process and as `qtm-sim`. Boost.Asio on its own thread.
//
// It listens on base+1 (little-endian) and base+2 (big-endian), sends the welcome, accepts protocol
// versions up to `max_version_minor` (rejecting higher ones with an Error, to exercise a client's
// fallback), answers GetState with an Event, QTMVersion, GetParameters 6D (the XML with every element
// the official C++ SDK requires), StreamFrames over TCP or UDP (stopped silently by StreamFrames
// Stop), GetCurrentFrame 6D; commands match case-insensitively and anything else gets
// "Parse Error". Fault switches break it on purpose.
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "hasel/drivers/qtm/protocol.h"

namespace hasel::drivers::sim {

struct QtmServerConfig {
  std::uint16_t base_port = 0;     ///< 0: free ports (the little-endian one is reported)
  std::string body_name = "shoulder";
  int max_version_minor = 26;      ///< accepts 1.23 .. 1.max; rejects above
  double rate_Hz = 150.0;          ///< [P] Qualisys at 150 Hz
};

/// Switches a test flips while the server runs.
struct QtmFaults {
  std::atomic<int> drop_every_n{0};        ///< drop every n-th frame (0: none)
  std::atomic<bool> freeze{false};         ///< repeat the last frame (same number, same pose)
  std::atomic<bool> nan{false};            ///< send the body as not tracked (all NaN)
  std::atomic<bool> close_now{false};      ///< close every connection at the next frame
  std::atomic<bool> split_bytes{false};    ///< write every packet one byte at a time (TCP)
  std::atomic<bool> interleave_events{false};  ///< an Event before every reply and every 10th frame
  std::atomic<bool> error_on_connect{false};   ///< send an Error instead of the welcome
};

/// The body's pose in the mocap frame at time t (seconds since the server started): a scripted
/// motion, streamed on the server's own timer at the client's requested frequency.
using PoseSource = std::function<qtm::Body(double t_s)>;

/// One frame of a camera system that keeps its own time (the simulated rig's cameras).
struct CameraFrame {
  std::uint32_t frame_number = 0;  ///< the cameras' count: a skipped number is a lost frame
  std::int64_t timestamp_us = 0;   ///< capture time
  qtm::Body body;                  ///< in the mocap frame; tracked = false for NaN
};
/// The cameras' next frame not yet taken, in order; false when there is none. Called on the
/// server's I/O thread, after frame_ready(), until it returns false.
using CameraSource = std::function<bool(CameraFrame& out)>;

class QtmServer {
 public:
  QtmServer(const QtmServerConfig& cfg, PoseSource pose);
  /// Camera mode: the cameras set the pace. After each frame_ready() the server takes every frame
  /// `camera` has and streams each, if its number is new, to every streaming client: all of them (AllFrames, or a Frequency at
  /// or above cfg.rate_Hz, the camera rate) or every n-th (a lower Frequency, FrequencyDivisor:n).
  QtmServer(const QtmServerConfig& cfg, CameraSource camera);
  ~QtmServer();
  QtmServer(const QtmServer&) = delete;
  QtmServer& operator=(const QtmServer&) = delete;

  /// Binds and starts the I/O thread. Throws IoError when it cannot bind.
  void start();
  void stop();
  std::uint16_t little_endian_port() const { return le_port_; }
  std::uint16_t big_endian_port() const { return be_port_; }
  QtmFaults& faults() { return faults_; }
  /// Camera mode, any thread (the control loop): a new frame is there. Never blocks, never
  /// allocates: one write to an eventfd the I/O thread waits on.
  void frame_ready() noexcept;
  /// Frames sent so far (all connections, TCP and UDP).
  std::uint64_t frames_sent() const { return frames_sent_.load(); }
  std::uint64_t connections() const { return connections_.load(); }

  /// The parameter XML for a protocol version (also used by the client's tests).
  static std::string parameters_xml(const std::string& body_name, int version_minor);

 private:
  struct Impl;
  QtmServerConfig cfg_;
  PoseSource pose_;
  CameraSource camera_;
  std::atomic<int> wake_fd_{-1};
  QtmFaults faults_;
  std::unique_ptr<Impl> impl_;
  std::uint16_t le_port_ = 0, be_port_ = 0;
  std::atomic<std::uint64_t> frames_sent_{0}, connections_{0};
  std::thread thread_;
};

}  // namespace hasel::drivers::sim
