#pragma once
// hasel.shoulder.v1.Shoulder over the gRPC callback API. Reactions never block: commands are
// queued into the loop and completed by the fan-out thread, which also serves every state
// subscriber from the loop's latest sample (one write in flight per subscriber, the newest sample
// wins, the sequence number shows what was dropped) and enforces the lease's dead-man time.
#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_set>

#include "hasel/service/runtime.h"
#include <grpcpp/health_check_service_interface.h>

#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

namespace hasel::service {

class StateWriter;

class ShoulderService final : public hasel::shoulder::v1::Shoulder::CallbackService {
 public:
  explicit ShoulderService(Runtime& rt);
  ~ShoulderService() override;

  void start_fanout();
  /// grpc.health.v1: the fan-out thread reports this service NOT_SERVING while a fault or an
  /// e-stop is latched, SERVING otherwise.
  void set_health(grpc::HealthCheckServiceInterface* h) { health_.store(h); }
  static constexpr const char* kServiceName = "hasel.shoulder.v1.Shoulder";
  /// Ends every stream with OK and stops the fan-out thread (shutdown path).
  void finish_streams();

  grpc::ServerUnaryReactor* GetInfo(grpc::CallbackServerContext*, const hasel::shoulder::v1::GetInfoRequest*,
                                    hasel::shoulder::v1::RigInfo*) override;
  grpc::ServerWriteReactor<hasel::shoulder::v1::RigState>* StreamState(
      grpc::CallbackServerContext*, const hasel::shoulder::v1::StreamStateRequest*) override;
  grpc::ServerUnaryReactor* AcquireLease(grpc::CallbackServerContext*, const hasel::shoulder::v1::AcquireLeaseRequest*,
                                         hasel::shoulder::v1::Lease*) override;
  grpc::ServerUnaryReactor* Heartbeat(grpc::CallbackServerContext*, const hasel::shoulder::v1::HeartbeatRequest*,
                                      hasel::shoulder::v1::Lease*) override;
  grpc::ServerUnaryReactor* ReleaseLease(grpc::CallbackServerContext*, const hasel::shoulder::v1::ReleaseLeaseRequest*,
                                         hasel::shoulder::v1::ReleaseLeaseResponse*) override;
  grpc::ServerUnaryReactor* Arm(grpc::CallbackServerContext*, const hasel::shoulder::v1::ArmRequest*,
                                hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* Disarm(grpc::CallbackServerContext*, const hasel::shoulder::v1::DisarmRequest*,
                                   hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* RunTrajectory(grpc::CallbackServerContext*, const hasel::shoulder::v1::RunTrajectoryRequest*,
                                          hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* Cancel(grpc::CallbackServerContext*, const hasel::shoulder::v1::CancelRequest*,
                                   hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* ResetFault(grpc::CallbackServerContext*, const hasel::shoulder::v1::ResetFaultRequest*,
                                       hasel::shoulder::v1::CommandResponse*) override;
  grpc::ServerUnaryReactor* EStop(grpc::CallbackServerContext*, const hasel::shoulder::v1::EStopRequest*,
                                  hasel::shoulder::v1::CommandResponse*) override;

  void unregister(StateWriter* w);

 private:
  grpc::ServerUnaryReactor* command(grpc::CallbackServerContext* ctx, const std::string& lease_id,
                                    std::unique_ptr<Command> c, hasel::shoulder::v1::CommandResponse* resp);
  bool lease_ok(const std::string& id);
  void fanout();

  Runtime& rt_;
  std::mutex lease_mu_;
  std::string lease_id_, lease_client_;
  std::chrono::steady_clock::time_point lease_beat_{};
  std::mutex subs_mu_;
  std::unordered_set<StateWriter*> subs_;
  std::atomic<bool> running_{false};
  bool recorded_run_ = false;  // fan-out thread only
  std::atomic<grpc::HealthCheckServiceInterface*> health_{nullptr};
  int health_serving_ = -1;    // fan-out thread only: last status set
  std::thread fanout_;
};

/// StateSample -> RigState.
void to_proto(const StateSample& s, hasel::shoulder::v1::RigState& out);

}  // namespace hasel::service
