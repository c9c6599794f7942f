// libFuzzer target (issue 11): arbitrary bytes as each unary RPC's request, through shoulderd's own
// parsing, authorization, lease checks and validation, in process: a Runtime on the simulated rig
// and the ShoulderService on a loopback port, called with gRPC's generic stub so that the bytes
// reach the server as they are. The first byte picks the method. Bytes that parse as that
// method's request get the held lease id (so validation is reached, not just the lease check);
// bytes that do not parse are sent raw (the server's own parse-failure path).
//
// After every input: the process is alive, the commanded voltages are finite and within the
// compiled-in ceiling, and a latched fault is reset (with the injected faults cleared) so the
// fuzzer keeps exploring an armable rig.
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>

#include "hasel/experiments/protocol.h"
#include "hasel/service/grpc_service.h"
#include "hasel/service/runtime.h"

namespace {
namespace pb = hasel::shoulder::v1;

struct Method {
  const char* name;
  const google::protobuf::Message* prototype;
};
const Method kMethods[] = {
    {"GetInfo", &pb::GetInfoRequest::default_instance()},
    {"AcquireLease", &pb::AcquireLeaseRequest::default_instance()},
    {"Heartbeat", &pb::HeartbeatRequest::default_instance()},
    {"Arm", &pb::ArmRequest::default_instance()},
    {"Disarm", &pb::DisarmRequest::default_instance()},
    {"RunTrajectory", &pb::RunTrajectoryRequest::default_instance()},
    {"RunTrajectory", &pb::RunTrajectoryRequest::default_instance()},  // the largest validator: twice the share
    {"Cancel", &pb::CancelRequest::default_instance()},
    {"ResetFault", &pb::ResetFaultRequest::default_instance()},
    {"Configure", &pb::ConfigureRequest::default_instance()},
    {"StealLease", &pb::StealLeaseRequest::default_instance()},
    {"SetLimits", &pb::SetLimitsRequest::default_instance()},
    {"EStop", &pb::EStopRequest::default_instance()},
    {"InjectFault", &pb::InjectFaultRequest::default_instance()},
    {"GetFaultLog", &pb::GetFaultLogRequest::default_instance()},
    {"ListRuns", &pb::ListRunsRequest::default_instance()},
    // A stream: the bytes are up to 16 messages, each a length byte and that many bytes (Rig::teleop).
    {"Teleop", &pb::TeleopRequest::default_instance()},
};
constexpr std::size_t kNumMethods = sizeof(kMethods) / sizeof(kMethods[0]);

struct Rig {
  Rig() {
    runs_dir = std::filesystem::temp_directory_path() / ("hasel-fuzz-" + std::to_string(::getpid()));
    hasel::service::RuntimeConfig cfg;
    cfg.protocol = hasel::experiments::default_protocol_config(1);
    cfg.time_scale = 20.0;  // runs end quickly; no wall-time deadline or watchdog faults
    cfg.deadman_s = 60.0;   // the fuzzer is the only client and heartbeats only now and then
    cfg.runs_dir = runs_dir.string();
    runtime = std::make_unique<hasel::service::Runtime>(cfg);
    runtime->start();
    service = std::make_unique<hasel::service::ShoulderService>(*runtime, hasel::service::Authenticator{});
    service->start_fanout();
    grpc::ServerBuilder b;
    int port = 0;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    b.RegisterService(service.get());
    b.SetMaxReceiveMessageSize(4 * 1024 * 1024);
    server = b.BuildAndStart();
    if (!server || port == 0) std::abort();
    channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials());
    stub = std::make_unique<pb::Shoulder::Stub>(channel);
    generic = std::make_unique<grpc::GenericStub>(channel);
    take_lease();
  }
  void take_lease() {
    grpc::ClientContext ctx;
    pb::AcquireLeaseRequest req;
    req.set_client_name("fuzz");
    pb::Lease l;
    if (stub->AcquireLease(&ctx, req, &l).ok()) lease = l.lease_id();
  }
  void call(const std::string& method, const std::string& bytes) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    grpc::Slice slice(bytes);
    grpc::ByteBuffer req(&slice, 1), resp;
    std::mutex mu;
    std::condition_variable cv;
    bool done = false;
    generic->UnaryCall(&ctx, "/hasel.shoulder.v1.Shoulder/" + method, grpc::StubOptions(), &req, &resp,
                       [&](grpc::Status) {
                         std::lock_guard<std::mutex> lock(mu);
                         done = true;
                         cv.notify_one();
                       });
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return done; });
  }
  /// A Teleop stream of the messages in `bytes` (each a length byte, then that many bytes; those
  /// that do not parse as a TeleopRequest are skipped: the typed stream sends only messages). The
  /// first gets the lease unless `own_lease`. The stream then ends, as a client's would.
  void teleop(const std::string& bytes, bool own_lease) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    auto s = stub->Teleop(&ctx);
    std::size_t at = 0;
    for (int n = 0; n < 16 && at < bytes.size(); ++n) {
      const std::size_t len = static_cast<unsigned char>(bytes[at++]);
      pb::TeleopRequest m;
      const bool ok = m.ParseFromString(bytes.substr(at, len));
      at += len;
      if (!ok) continue;
      if (n == 0 && !own_lease) m.set_lease_id(lease);
      if (!s->Write(m)) break;
    }
    s->WritesDone();
    pb::TeleopFeedback f;
    while (s->Read(&f)) {
    }
    s->Finish();
  }
  void keep_armable() {
    hasel::service::StateSample s;
    if (!runtime->latest(s)) return;
    for (double kV : s.commanded_kV)
      if (!(std::isfinite(kV) && kV >= 0.0 && kV <= 5.5 + 1e-9)) {
        std::fprintf(stderr, "commanded %g kV: outside [0, 5.5]\n", kV);
        std::abort();
      }
    // Keep the lease (the fuzzer may release it) and the heartbeat fresh.
    grpc::ClientContext ctx;
    pb::HeartbeatRequest hb;
    hb.set_lease_id(lease);
    pb::Lease l;
    if (!stub->Heartbeat(&ctx, hb, &l).ok()) take_lease();
    using S = hasel::safety::SupervisorState;
    if (s.state == S::kFault || s.state == S::kEStopped) {
      grpc::ClientContext c1, c2;
      pb::InjectFaultRequest clear;
      clear.set_lease_id(lease);
      clear.set_clear(true);
      pb::CommandResponse r;
      stub->InjectFault(&c1, clear, &r);
      pb::ResetFaultRequest reset;
      reset.set_lease_id(lease);
      reset.set_reason("fuzz: keep exploring");
      stub->ResetFault(&c2, reset, &r);
    }
  }
  std::filesystem::path runs_dir;
  std::unique_ptr<hasel::service::Runtime> runtime;
  std::unique_ptr<hasel::service::ShoulderService> service;
  std::unique_ptr<grpc::Server> server;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<pb::Shoulder::Stub> stub;
  std::unique_ptr<grpc::GenericStub> generic;
  std::string lease;
};

Rig* rig = nullptr;
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  rig = new Rig;  // lives for the process: the server's threads outlive any input
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const Method& m = kMethods[data[0] % kNumMethods];
  std::string bytes(reinterpret_cast<const char*>(data + 1), size - 1);
  if (std::string_view(m.name) == "Teleop") {
    rig->teleop(bytes, (data[0] & 0x80) != 0);
    rig->keep_armable();
    return 0;
  }
  std::unique_ptr<google::protobuf::Message> msg(m.prototype->New());
  if (msg->ParseFromString(bytes)) {
    // Most inputs carry the real lease, so validation is reached; a set bit in the first byte
    // leaves the fuzzer's own lease id (the lease check's path).
    if (const auto* f = msg->GetDescriptor()->FindFieldByName("lease_id"); f != nullptr && !(data[0] & 0x80))
      msg->GetReflection()->SetString(msg.get(), f, rig->lease);
    bytes = msg->SerializeAsString();
  }
  rig->call(m.name, bytes);
  rig->keep_armable();
  return 0;
}
