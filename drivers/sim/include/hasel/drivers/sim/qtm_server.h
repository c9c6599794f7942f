#pragma once
// A simulated Qualisys Track Manager RT server (shared/reference/qtm-rt-protocol.md), for tests
// in-process and as `qtm-sim`: a stand-in for QTM that any Qualisys client can use (docs/MOCAP.md,
// "The simulated QTM server"). Boost.Asio on its own thread.
//
// It listens on base+1 (little-endian) and base+2 (big-endian) and models one live QTM system: a
// camera clock at `rate_Hz` numbers every frame, and every connection sees the same numbers.
// It serves every command and every component the official SDKs offer, or answers with an Error
// saying what it does not serve; docs/MOCAP.md lists both. Fault switches break it on purpose.
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "hasel/drivers/qtm/protocol.h"

namespace hasel::drivers::sim {

struct QtmServerConfig {
  /// QTM's base port. 0: free ports, chosen so that little-endian = base+1 and big-endian = base+2
  /// still hold (a client that knows only the base finds both).
  std::uint16_t base_port = 0;
  std::string body_name = "shoulder";
  int max_version_minor = 28;      ///< accepts 1.8 .. 1.max (the Data layout of 1.8 on); rejects the rest
  double rate_Hz = 150.0;          ///< the camera rate ([P] Qualisys at 150 Hz)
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

/// The body's pose in the mocap frame at camera time t (seconds since the server started): a
/// scripted motion, sampled by the server's own camera clock at cfg.rate_Hz.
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
  /// Scripted mode: the server's camera clock ticks at cfg.rate_Hz from start(), numbering frames
  /// from 1, and samples `pose` at each tick.
  QtmServer(const QtmServerConfig& cfg, PoseSource pose);
  /// Camera mode: the cameras set the pace and the numbers. After each frame_ready() the server
  /// takes every frame `camera` has.
  QtmServer(const QtmServerConfig& cfg, CameraSource camera);
  ~QtmServer();
  QtmServer(const QtmServer&) = delete;
  QtmServer& operator=(const QtmServer&) = delete;

  /// Binds and starts the I/O thread. Throws IoError when it cannot bind.
  void start();
  void stop();
  std::uint16_t base_port() const { return static_cast<std::uint16_t>(le_port_ - 1); }
  std::uint16_t little_endian_port() const { return le_port_; }
  std::uint16_t big_endian_port() const { return be_port_; }
  QtmFaults& faults() { return faults_; }
  /// Camera mode, any thread (the control loop): a new frame is there. Never blocks, never
  /// allocates: one write to an eventfd the I/O thread waits on.
  void frame_ready() noexcept;
  /// Frames sent so far (all connections, TCP and UDP).
  std::uint64_t frames_sent() const { return frames_sent_.load(); }
  std::uint64_t connections() const { return connections_.load(); }

  /// The GetParameters 6D XML for a protocol version (also used by the client's tests).
  static std::string parameters_xml(const std::string& body_name, int version_minor);
  /// The XML reply to `GetParameters <what...>` (lower-case words: all, general, 3d, 6d, analog,
  /// force, image, gazevector, eyetracker, skeleton, skeleton:global, calibration). Returns false
  /// and the Error text when one of them is unknown or not available.
  static bool parameters_xml(const std::vector<std::string>& what, const std::string& body_name, int version_minor,
                             double rate_Hz, std::string& xml, std::string& error);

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
