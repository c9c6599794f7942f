#pragma once
// hasel.shoulder.v1.Shoulder over the gRPC callback API. Reactions never block: commands are
// queued into the loop and completed by the fan-out thread, which also serves every subscriber
// (state, events, waveform, calibration progress) from the loop's latest sample: one write in
// flight per subscriber, the newest sample wins, the sequence number shows what was dropped. It
// also enforces the lease's dead-man time.
#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_set>
#include <vector>

#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/support/byte_buffer.h>

#include "hasel/service/auth.h"
#include "hasel/service/runtime.h"
#include "hasel/service/fault_log_tail.h"
#include "hasel/service/work_queue.h"
#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

namespace hasel::service {

/// What the fan-out thread read this round, shared by every subscriber.
/// This round's ticks, each converted and serialized at most once for every state subscriber
/// (issue 14, item 4: with 32 subscribers the fan-out had encoded each tick 32 times). Fan-out
/// thread only: the subscribers are polled one after the other.
class EncodedTicks {
 public:
  void reset(const std::vector<StateSample>* ticks);
  std::size_t size() const { return ticks_ == nullptr ? 0 : ticks_->size(); }
  const StateSample& tick(std::size_t i) const { return (*ticks_)[i]; }
  /// The wire bytes of tick i (a RigState), encoded on first use this round. Copies of the
  /// buffer share its slices by reference count.
  const grpc::ByteBuffer& bytes(std::size_t i);
  /// How many ticks were encoded since construction (for the tests: one per tick, not per client).
  std::uint64_t encodings() const { return encodings_; }

 private:
  const std::vector<StateSample>* ticks_ = nullptr;
  std::vector<grpc::ByteBuffer> bytes_;
  std::vector<bool> encoded_;
  hasel::shoulder::v1::RigState msg_;
  std::uint64_t encodings_ = 0;
};

struct FanoutFrame {
  const std::vector<StateSample>* new_states = nullptr;  // every tick since the last round, in order
  EncodedTicks* encoded = nullptr;                       // the same ticks, on the wire
  bool have_state = false;
  StateSample state;
  std::uint64_t state_version = 0;
  const WaveformSample* waveform = nullptr;  // null when no waveform subscriber or none yet
  std::uint64_t waveform_version = 0;
  std::uint64_t last_event = 0;
  std::chrono::steady_clock::time_point now;
};

/// A subscriber the fan-out thread serves. finish() may be called from any thread.
class Subscriber {
 public:
  virtual ~Subscriber() = default;
  virtual void poll(const FanoutFrame& f) = 0;
  virtual void finish(const grpc::Status& st) = 0;
};

// StreamState is a raw method: its writers send ByteBuffers that the fan-out encoded once per
// tick (EncodedTicks). The wire format is RigState's, unchanged for clients.
class ShoulderService final
    : public hasel::shoulder::v1::Shoulder::WithRawCallbackMethod_StreamState<hasel::shoulder::v1::Shoulder::CallbackService> {
 public:
  ShoulderService(Runtime& rt, Authenticator auth);
  ~ShoulderService() override;

  void start_fanout();
  /// grpc.health.v1: the fan-out thread reports this service NOT_SERVING while a fault or an
  /// e-stop is latched, SERVING otherwise.
  /// The health service, registered at once with the rig's status (then the fan-out thread
  /// keeps it following the latch).
  void set_health(grpc::HealthCheckServiceInterface* h);
  static constexpr const char* kServiceName = "hasel.shoulder.v1.Shoulder";
  /// Ends every stream with OK and stops the fan-out thread (shutdown path).
  void finish_streams();
  std::size_t subscribers() const;

  using CallbackServerContext = grpc::CallbackServerContext;
  grpc::ServerUnaryReactor* GetInfo(CallbackServerContext*, const hasel::shoulder::v1::GetInfoRequest*,
                                    hasel::shoulder::v1::RigInfo*) override;
  grpc::ServerWriteReactor<grpc::ByteBuffer>* StreamState(CallbackServerContext*, const grpc::ByteBuffer*) override;
  grpc::ServerWriteReactor<hasel::shoulder::v1::Event>* StreamEvents(
      CallbackServerContext*, const hasel::shoulder::v1::StreamEventsRequest*) override;
  grpc::ServerWriteReactor<hasel::shoulder::v1::Waveform>* StreamWaveform(
      CallbackServerContext*, const hasel::shoulder::v1::StreamWaveformRequest*) override;
  grpc::ServerUnaryReactor* AcquireLease(CallbackServerContext*, const hasel::shoulder::v1::AcquireLeaseRequest*,
                                         hasel::shoulder::v1::Lease*) override;
  grpc::ServerUnaryReactor* Heartbeat(CallbackServerContext*, const hasel::shoulder::v1::HeartbeatRequest*,
                                      hasel::shoulder::v1::Lease*) override;
  grpc::ServerUnaryReactor* ReleaseLease(CallbackServerContext*, const hasel::shoulder::v1::ReleaseLeaseRequest*,
                                         hasel::shoulder::v1::ReleaseLeaseResponse*) override;
  grpc::ServerUnaryReactor* StealLease(CallbackServerContext*, const hasel::shoulder::v1::StealLeaseRequest*,
                                       hasel::shoulder::v1::Lease*) override;
  grpc::ServerUnaryReactor* Arm(CallbackServerContext*, const hasel::shoulder::v1::ArmRequest*,
                                hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* Disarm(CallbackServerContext*, const hasel::shoulder::v1::DisarmRequest*,
                                   hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* RunTrajectory(CallbackServerContext*, const hasel::shoulder::v1::RunTrajectoryRequest*,
                                          hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* Cancel(CallbackServerContext*, const hasel::shoulder::v1::CancelRequest*,
                                   hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* ResetFault(CallbackServerContext*, const hasel::shoulder::v1::ResetFaultRequest*,
                                       hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* Configure(CallbackServerContext*, const hasel::shoulder::v1::ConfigureRequest*,
                                      hasel::shoulder::v1::ConfigureResponse*) override;
  grpc::ServerWriteReactor<hasel::shoulder::v1::CalibrationProgress>* Calibrate(
      CallbackServerContext*, const hasel::shoulder::v1::CalibrateRequest*) override;
  grpc::ServerUnaryReactor* SetLimits(CallbackServerContext*, const hasel::shoulder::v1::SetLimitsRequest*,
                                      hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* EStop(CallbackServerContext*, const hasel::shoulder::v1::EStopRequest*,
                                  hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* InjectFault(CallbackServerContext*, const hasel::shoulder::v1::InjectFaultRequest*,
                                        hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* GetFaultLog(CallbackServerContext*, const hasel::shoulder::v1::GetFaultLogRequest*,
                                        hasel::shoulder::v1::GetFaultLogResponse*) override;
  grpc::ServerUnaryReactor* ListRuns(CallbackServerContext*, const hasel::shoulder::v1::ListRunsRequest*,
                                     hasel::shoulder::v1::ListRunsResponse*) override;
  grpc::ServerWriteReactor<hasel::shoulder::v1::FileChunk>* DownloadRun(
      CallbackServerContext*, const hasel::shoulder::v1::DownloadRunRequest*) override;
  grpc::ServerBidiReactor<hasel::shoulder::v1::TeleopRequest, hasel::shoulder::v1::TeleopFeedback>* Teleop(
      CallbackServerContext*) override;

  void unregister(Subscriber* s);
  /// Registers a stream with the fan-out thread, or finishes it RESOURCE_EXHAUSTED when there
  /// are kMaxSubscribers already.
  void add_subscriber(Subscriber* s);
  static constexpr std::size_t kMaxSubscribers = 1000;
  /// The longest `authorization` header value accepted (the server's metadata limit is 64 KiB).
  static constexpr std::size_t kMaxAuthorizationBytes = 4096;
  Runtime& runtime() { return rt_; }

 private:
  friend class TeleopStream;  // grpc_teleop.cpp: the lease checks and the command path
  /// The caller's identity if it authenticates and has at least `min`; else the status to return.
  std::optional<Identity> authorize(CallbackServerContext* ctx, Role min, grpc::Status& denied) const;
  /// Whether `lease_id` is the lease held now (constant-time compare).
  bool lease_is(const std::string& lease_id);
  /// authorize() plus the lease check, for commands.
  bool may_command(CallbackServerContext* ctx, const std::string& lease_id, Role min, grpc::Status& denied);
  grpc::ServerUnaryReactor* command(CallbackServerContext* ctx, const std::string& lease_id, std::unique_ptr<Command> c,
                                    hasel::shoulder::v1::CommandResponse* resp, Role min = Role::kOperator);
  /// Hands `c` to the loop; `r` is finished when the loop has run it (or at once, queue full).
  void submit(grpc::ServerUnaryReactor* r, std::unique_ptr<Command> c, hasel::shoulder::v1::CommandResponse* resp);
  /// The request's trajectory behind its lead-in from the current pose, checked against the
  /// motion limits. Throws InvalidArgument naming the field.
  /// Validates and builds a run (check_motion_limits); `summary`: what the loop will execute;
  /// `description`: its name and parameters with the defaults filled in ("lemniscate period_s=25
  /// ..., repeats=1 lead_in_s=2 settle_s=0"; never the lease id), for meta.json and ListRuns.
  std::unique_ptr<control::Sequenced> build_trajectory(const hasel::shoulder::v1::RunTrajectoryRequest& req,
                                                       control::MotionSummary& summary, std::string& description) const;
 public:
  /// Stops the validation worker: a trajectory being validated is abandoned, and every request
  /// still waiting is answered UNAVAILABLE. Before the runtime stops (shutdown).
  void stop_work() {
    work_.stop();
    files_.stop();
    settle_.stop();
  }
  static constexpr std::size_t kMaxPendingValidations = 4;
  /// How long an Arm waits for the arm to hang still (rig time): three times the ~0.9 s it swings
  /// back after a ramp-down from the cone's edge, within the clients' 10 s deadline at time scale 1.
  static constexpr double kArmWaitForRest_s = 3.0;

 private:
  void fanout();
  /// A new lease for `id` (lease_mu_ held): its id, holder, owner and first beat, into `lease`.
  void grant_lease_locked(const Identity& id, const std::string& client_name, hasel::shoulder::v1::Lease& lease);
  std::string lease_name(const Identity& id, const std::string& client_name) const;

  Runtime& rt_;
  Authenticator auth_;
  std::mutex lease_mu_;
  std::string lease_id_, lease_client_;
  std::string lease_owner_;  // the identity (token name) that acquired the lease
  bool lease_bound_to_locked(const Identity& id, grpc::Status& denied) const;  // lease_mu_ held
  // EStop answers waiting for the latch (fan-out thread finishes them).
  struct PendingEStop {
    grpc::ServerUnaryReactor* reactor;
    std::uint64_t after_sequence;
    std::chrono::steady_clock::time_point deadline;
  };
  static constexpr std::size_t kMaxPendingEStops = 1000;
  static constexpr std::chrono::seconds kEStopAnswerTimeout{1};
  std::mutex estop_mu_;
  std::vector<PendingEStop> estops_;
  std::chrono::steady_clock::time_point lease_beat_{};
  mutable std::mutex subs_mu_;
  std::unordered_set<Subscriber*> subs_;
  std::atomic<bool> running_{false};
  std::atomic<grpc::HealthCheckServiceInterface*> health_{nullptr};
  int health_serving_ = -1;    // fan-out thread only: last status set
  std::unique_ptr<WaveformSample> wave_;  // fan-out thread only
  static constexpr std::size_t kMaxPerRound = 4096;
  std::vector<StateSample> new_states_;   // fan-out thread only
  EncodedTicks encoded_;                  // fan-out thread only
  std::thread fanout_;
  std::atomic<bool> configure_claimed_{false};  // a Configure is prepared or taking effect (ConfigureClaim)
  WorkQueue work_{kMaxPendingValidations};  // RunTrajectory's build and validation, off gRPC's threads
  /// GetFaultLog's and ListRuns's file reads: one worker of their own, so observers reading files
  /// never hold the callback threads that heartbeats, leases and e-stops need.
  static constexpr std::size_t kMaxPendingFileReads = 8;
  WorkQueue files_{kMaxPendingFileReads};
  /// Arms waiting for the arm to hang still (Arm): a worker of their own, so a wait never holds a
  /// run's validation or a fit. Only the lease holder arms, so two is plenty.
  static constexpr std::size_t kMaxPendingArms = 2;
  WorkQueue settle_{kMaxPendingArms};
  std::atomic<std::uint64_t> disarms_{0};  // Disarms and e-stops so far: a waiting Arm gives up on one
  /// No ramp-down under way and the arm hanging still: an Arm goes to the loop at once.
  bool arm_may_go() const;
  FaultLogTail fault_log_tail_{rt_.fault_log_path()};  // files_ only
  grpc::Status busy_files() const;
};

/// StateSample -> RigState.
void to_proto(const StateSample& s, hasel::shoulder::v1::RigState& out);

}  // namespace hasel::service
