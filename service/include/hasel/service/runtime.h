#pragma once
// The rig runtime behind shoulderd: the simulated rig (or real drivers), the supervisor, the
// watchdog, the rig loop on its real-time thread, the state slot the loop publishes into, the
// command queue into the loop, and the lease. It knows nothing of gRPC: service/src/grpc_service
// translates between the two.
//
// Threads: the loop thread (RealtimeRunner) ticks, and between ticks executes queued commands;
// the service's fan-out thread reads the state slot, completes commands and checks the lease; gRPC
// threads only enqueue. The loop thread never takes a lock.
#include <atomic>
#include <boost/lockfree/queue.hpp>
#include <chrono>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/realtime_runner.h"
#include "hasel/rig/seqlock.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/recorder.h"

namespace hasel::service {

/// One tick as published to clients. Plain data for the seqlock.
struct StateSample {
  std::uint64_t sequence = 0;
  double t_s = 0.0;
  safety::SupervisorState state = safety::SupervisorState::kDisarmed;
  double ref_mm[3]{}, est_mm[3]{}, mocap_mm[3]{};
  bool estimate_valid = false, estimate_in_range = false, mocap_valid = false;
  PerChannel q_ref_mm{}, q_est_mm{}, commanded_kV{}, sensing_V{};
  safety::FaultCode latched = safety::FaultCode::kNone;
  int latched_channel = -1;
  double compute_s = 0.0;
  std::uint64_t overruns = 0;
};

enum class CommandKind : std::uint8_t { kArm, kDisarm, kRun, kCancel, kReset };

/// A command travelling into the loop and back. Created by a gRPC thread, executed by the loop
/// thread, completed by the fan-out thread once `done` is set.
struct Command {
  CommandKind kind = CommandKind::kArm;
  std::unique_ptr<control::Trajectory> trajectory;  // kRun: built and validated by the caller
  std::string reason;                                // kReset
  std::string description;                           // kRun: the request, for meta.json
  std::atomic<bool> done{false};
  bool ok = false;
  std::string message;
  safety::SupervisorState state_after = safety::SupervisorState::kDisarmed;
  void* completion = nullptr;  // the transport's handle (a gRPC reactor), opaque here
  bool owned_by_submitter = false;  // true: whoever pops it from done must not delete it
};

struct RuntimeConfig {
  experiments::ProtocolConfig protocol;   // rig, supervisor, loop, gains
  double time_scale = 1.0;
  double deadman_s = 0.25;
  rig::Feedback feedback = rig::Feedback::kSelfSensing;
  std::string runs_dir = "runs";
};

class Runtime {
 public:
  /// Builds the simulated rig and calibrates it in virtual time (the estimator, the inverse
  /// model and the sensing expectation), then starts Disarmed at 0 V. Throws on bad config.
  explicit Runtime(const RuntimeConfig& cfg);
  ~Runtime();

  std::vector<std::string> start();  ///< starts the loop thread; returns privilege warnings
  void stop();                       ///< ramps down (Stopping), then stops the loop thread

  /// Any thread. False when the queue is full (the caller answers RESOURCE_EXHAUSTED).
  bool submit(Command* c) { return commands_.push(c); }
  /// Any thread, never blocks.
  void estop() noexcept { supervisor_->estop(); }
  void deadman_expired() noexcept { supervisor_->deadman_expired(); }

  bool latest(StateSample& out, std::uint64_t* version = nullptr) const { return slot_.read(out, version); }
  /// Completed commands come back through here (fan-out thread).
  bool pop_done(Command*& c) { return done_.pop(c); }

  const RuntimeConfig& config() const { return cfg_; }
  const experiments::CalibrationResult& calibration() const { return *cal_; }
  const rig::RealtimeRunner& runner() const { return *runner_; }
  Recorder& recorder() { return *recorder_; }
  /// meta.json for a run, without its status (the recorder adds it).
  std::string run_meta(const std::string& trajectory) const;
  double l_m_mm() const { return cfg_.protocol.loop.l_m_mm; }
  /// The loop's current pose estimate for a lead-in (fan-out thread; from the slot).
  EulerAngles current_pose() const;

 private:
  void tick(bool missed);
  void execute(Command& c);

  RuntimeConfig cfg_;
  std::unique_ptr<experiments::CalibrationResult> cal_;
  std::unique_ptr<drivers::sim::SimRig> rig_;
  std::unique_ptr<safety::Watchdog> watchdog_;
  std::unique_ptr<safety::Supervisor> supervisor_;
  std::unique_ptr<rig::RigLoop> loop_;
  std::unique_ptr<estimation::LockInFrontEnd> fe_;
  std::unique_ptr<control::FfPiController> controller_;
  std::unique_ptr<control::Trajectory> trajectory_;
  std::unique_ptr<rig::RealtimeRunner> runner_;
  std::unique_ptr<safety::FaultLog> log_;
  std::unique_ptr<Recorder> recorder_;
  rig::SeqlockSlot<StateSample> slot_;
  boost::lockfree::queue<Command*, boost::lockfree::capacity<64>> commands_;
  boost::lockfree::queue<Command*, boost::lockfree::capacity<64>> done_;
  boost::lockfree::queue<control::Trajectory*, boost::lockfree::capacity<64>> retired_;
  rig::TickRecord rec_;
  std::atomic<bool> log_thread_running_{false};
  std::thread log_thread_;
};

}  // namespace hasel::service
