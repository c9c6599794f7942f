#include "cli_common.h"

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <chrono>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace hasel::cli {

std::atomic<bool> g_interrupted{false};
std::mutex g_ctx_mu;
grpc::ClientContext* g_ctx = nullptr;

int exit_for(grpc::StatusCode c) {
  switch (c) {
    case grpc::StatusCode::UNAVAILABLE: case grpc::StatusCode::DEADLINE_EXCEEDED: return kUnavailable;
    case grpc::StatusCode::UNAUTHENTICATED: case grpc::StatusCode::PERMISSION_DENIED: return kDenied;
    case grpc::StatusCode::FAILED_PRECONDITION: case grpc::StatusCode::ABORTED: return kPrecondition;
    case grpc::StatusCode::INVALID_ARGUMENT: case grpc::StatusCode::NOT_FOUND: return kInvalid;
    case grpc::StatusCode::CANCELLED: return g_interrupted ? kInterrupted : kOtherRpc;
    default: return kOtherRpc;
  }
}

const char* code_name(grpc::StatusCode c) {
  static const char* names[] = {"OK", "CANCELLED", "UNKNOWN", "INVALID_ARGUMENT", "DEADLINE_EXCEEDED", "NOT_FOUND",
                                "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION",
                                "ABORTED", "OUT_OF_RANGE", "UNIMPLEMENTED", "INTERNAL", "UNAVAILABLE", "DATA_LOSS",
                                "UNAUTHENTICATED"};
  const int i = static_cast<int>(c);
  return i >= 0 && i <= 16 ? names[i] : "UNKNOWN";
}

const char* state_name(pb::SupervisorState s) {
  switch (s) {
    case pb::SUPERVISOR_STATE_DISARMED: return "disarmed";
    case pb::SUPERVISOR_STATE_ARMING: return "arming";
    case pb::SUPERVISOR_STATE_ARMED: return "armed";
    case pb::SUPERVISOR_STATE_RUNNING: return "running";
    case pb::SUPERVISOR_STATE_STOPPING: return "stopping";
    case pb::SUPERVISOR_STATE_FAULT: return "fault";
    case pb::SUPERVISOR_STATE_ESTOPPED: return "estopped";
    default: return "unspecified";
  }
}

std::string read_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot read '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::string to_json(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  o.add_whitespace = true;
  o.always_print_primitive_fields = true;
  o.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

Client::Client(const Options& o) : o_(o) {
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  if (!o.tls_ca.empty()) {
    grpc::SslCredentialsOptions s;
    s.pem_root_certs = read_file(o.tls_ca);
    if (!o.tls_cert.empty()) s.pem_cert_chain = read_file(o.tls_cert);
    if (!o.tls_key.empty()) s.pem_private_key = read_file(o.tls_key);
    creds = grpc::SslCredentials(s);
  }
  stub_ = pb::Shoulder::NewStub(grpc::CreateChannel(o.target, creds));
}

void Client::prepare(grpc::ClientContext& c, bool deadline) const {
  if (!o_.token.empty()) c.AddMetadata("authorization", "Bearer " + o_.token);
  // timeout_s is finite and in (0, 3600] (main() checks --timeout): the cast is defined.
  if (deadline)
    c.set_deadline(std::chrono::system_clock::now() + std::chrono::duration_cast<std::chrono::system_clock::duration>(
                                                          std::chrono::duration<double>(o_.timeout_s)));
}

pb::RigState Client::state() const {
  grpc::ClientContext c;
  prepare(c);
  ActiveCall a(&c);
  auto r = stub_->StreamState(&c, pb::StreamStateRequest());
  pb::RigState m;
  if (!r->Read(&m)) throw RpcFailure{"StreamState", r->Finish()};
  c.TryCancel();
  r->Finish();
  return m;
}

Lease::Lease(const Client& c, const std::string& name) : c_(c) {
  pb::AcquireLeaseRequest r;
  r.set_client_name(name);
  const auto l = c.call("AcquireLease", &pb::Shoulder::Stub::AcquireLease, r);
  id_ = l.lease_id();
  const auto period = std::chrono::milliseconds(std::max<long>(10, static_cast<long>(l.deadman_s() * 1000 / 5)));
  beat_ = std::thread([this, period] {
    while (!stop_.load()) {
      std::this_thread::sleep_for(period);
      pb::HeartbeatRequest h;
      h.set_lease_id(id_);
      grpc::ClientContext ctx;
      c_.prepare(ctx);
      pb::Lease out;
      if (!c_.stub().Heartbeat(&ctx, h, &out).ok()) lost_ = true;
    }
  });
}

Lease::~Lease() {
  if (released_) return;
  try {
    release();
  } catch (...) {  // a destructor must not throw; the command's own outcome is what is reported
  }
}

void Lease::release() {
  if (released_) return;
  released_ = true;
  try {
    const auto st = c_.state().state();
    if (st == pb::SUPERVISOR_STATE_RUNNING) {
      pb::CancelRequest r;
      r.set_lease_id(id_);
      try_call("Cancel", &pb::Shoulder::Stub::Cancel, r);
    }
  } catch (const RpcFailure&) {
  }
  stop_ = true;
  beat_.join();
  pb::ReleaseLeaseRequest r;
  r.set_lease_id(id_);
  c_.call("ReleaseLease", &pb::Shoulder::Stub::ReleaseLease, r);  // ramps down as well
}

pb::RigState wait_state(const Client& c, const std::function<bool(const pb::RigState&)>& done, double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(static_cast<long>(timeout_s * 1000));
  for (;;) {
    auto s = c.state();
    if (done(s)) return s;
    if (g_interrupted) throw RpcFailure{"wait", grpc::Status(grpc::StatusCode::CANCELLED, "interrupted")};
    if (std::chrono::steady_clock::now() > deadline)
      throw RpcFailure{"wait", grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED,
                                            std::string("the rig stayed ") + state_name(s.state()))};
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

pb::RigState wait_state(const Client& c, std::initializer_list<pb::SupervisorState> want, double timeout_s) {
  const std::vector<pb::SupervisorState> states(want);
  return wait_state(
      c, [&](const pb::RigState& s) { return std::find(states.begin(), states.end(), s.state()) != states.end(); }, timeout_s);
}

void arm(const Client& c, const Lease& l) {
  if (c.state().state() == pb::SUPERVISOR_STATE_ARMED) return;
  pb::ArmRequest r;
  r.set_lease_id(l.id());
  c.call("Arm", &pb::Shoulder::Stub::Arm, r);
  // Not "disarmed": the first sample may predate the command (the stream is in tick order), and a
  // refusal comes back from Arm itself; a failed self test latches a fault.
  // Arming can also fall back to Disarmed (the interlock opened during the self test): once the
  // stream has shown Arming, Disarmed is an answer too, not a state to wait out.
  bool seen_arming = false;
  const auto s = wait_state(
      c,
      [&](const pb::RigState& rs) {
        const auto st = rs.state();
        if (st == pb::SUPERVISOR_STATE_ARMING) seen_arming = true;
        return st == pb::SUPERVISOR_STATE_ARMED || st == pb::SUPERVISOR_STATE_FAULT || st == pb::SUPERVISOR_STATE_ESTOPPED ||
               (seen_arming && st == pb::SUPERVISOR_STATE_DISARMED);
      },
      30);
  if (s.state() == pb::SUPERVISOR_STATE_DISARMED)
    throw RpcFailure{"Arm", grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                         "arming fell back to disarmed (the self test failed: see shoulderctl faults)")};
  if (s.state() != pb::SUPERVISOR_STATE_ARMED)
    throw RpcFailure{"Arm", grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                         std::string("arming ended ") + state_name(s.state()) + " (latched " + s.latched_fault() + ")")};
}

std::string bar(double f, int width) {
  const int n = static_cast<int>(std::clamp(f, 0.0, 1.0) * width + 0.5);
  // Appended, not "[" + std::string(...) + ...: GCC 12 gives a false -Wrestrict on that out of line.
  std::string b = "[";
  b.append(static_cast<std::size_t>(n), '#').append(static_cast<std::size_t>(width - n), '.').append("]");
  return b;
}

}  // namespace hasel::cli
