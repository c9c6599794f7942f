#include "upstream.h"

#include <google/protobuf/util/json_util.h>

#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <stdexcept>

namespace hasel::web {
namespace {


using Invoke = std::function<CallResult(pb::Shoulder::Stub&, grpc::ClientContext&, const std::string&)>;

// One entry per method: parse the request (unknown fields refused, naming them), call, print.
template <class Req, class Resp>
Invoke unary(grpc::Status (pb::Shoulder::Stub::*fn)(grpc::ClientContext*, const Req&, Resp*)) {
  return [fn](pb::Shoulder::Stub& stub, grpc::ClientContext& c, const std::string& json) {
    Req req;
    CallResult r;
    google::protobuf::util::JsonParseOptions po;
    po.ignore_unknown_fields = false;
    if (!json.empty()) {
      auto st = google::protobuf::util::JsonStringToMessage(json, &req, po);
      if (!st.ok()) {
        r.code = "INVALID_ARGUMENT";
        r.message = "request: " + std::string(st.message()) + " (the gateway sent nothing)";
        return r;
      }
    }
    Resp resp;
    grpc::Status s = (stub.*fn)(&c, req, &resp);
    r.ok = s.ok();
    r.code = code_name(s.error_code());
    r.message = s.error_message();
    if (r.ok) r.json = to_json(resp);
    return r;
  };
}

const std::map<std::string, Invoke>& methods() {
  using S = pb::Shoulder::Stub;
  static const std::map<std::string, Invoke> m = {
      {"GetInfo", unary(&S::GetInfo)},           {"AcquireLease", unary(&S::AcquireLease)},
      {"StealLease", unary(&S::StealLease)},     {"Heartbeat", unary(&S::Heartbeat)},
      {"ReleaseLease", unary(&S::ReleaseLease)}, {"Arm", unary(&S::Arm)},
      {"Disarm", unary(&S::Disarm)},             {"RunTrajectory", unary(&S::RunTrajectory)},
      {"Cancel", unary(&S::Cancel)},             {"ResetFault", unary(&S::ResetFault)},
      {"EStop", unary(&S::EStop)},               {"Configure", unary(&S::Configure)},
      {"GetFaultLog", unary(&S::GetFaultLog)},   {"ListRuns", unary(&S::ListRuns)},
  };
  return m;
}

}  // namespace

std::string read_file(const std::string& flag, const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error(flag + " " + path + ": cannot be read");
  std::ostringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::string code_name(grpc::StatusCode c) {
  switch (c) {
    case grpc::OK: return "OK";
    case grpc::CANCELLED: return "CANCELLED";
    case grpc::UNKNOWN: return "UNKNOWN";
    case grpc::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::NOT_FOUND: return "NOT_FOUND";
    case grpc::ALREADY_EXISTS: return "ALREADY_EXISTS";
    case grpc::PERMISSION_DENIED: return "PERMISSION_DENIED";
    case grpc::UNAUTHENTICATED: return "UNAUTHENTICATED";
    case grpc::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::ABORTED: return "ABORTED";
    case grpc::OUT_OF_RANGE: return "OUT_OF_RANGE";
    case grpc::UNIMPLEMENTED: return "UNIMPLEMENTED";
    case grpc::INTERNAL: return "INTERNAL";
    case grpc::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::DATA_LOSS: return "DATA_LOSS";
    default: return "UNKNOWN";
  }
}

std::string to_json(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  o.always_print_primitive_fields = true;
  o.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

Upstream::Upstream(const UpstreamOptions& o) : target_(o.target) {
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  if (!o.tls_ca.empty()) {
    grpc::SslCredentialsOptions s;
    s.pem_root_certs = read_file("--target-tls-ca", o.tls_ca);
    if (!o.tls_cert.empty()) s.pem_cert_chain = read_file("--target-tls-cert", o.tls_cert);
    if (!o.tls_key.empty()) s.pem_private_key = read_file("--target-tls-key", o.tls_key);
    creds = grpc::SslCredentials(s);
  }
  grpc::ChannelArguments args;
  // Reconnect quickly after shoulderd restarts: the console should show the rig again within a
  // second, not after gRPC's default back-off of up to two minutes.
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 250);
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 250);
  stub_ = pb::Shoulder::NewStub(grpc::CreateCustomChannel(o.target, creds, args));
}

void Upstream::prepare(grpc::ClientContext& c, const std::string& token, std::chrono::milliseconds deadline) {
  if (!token.empty()) c.AddMetadata("authorization", "Bearer " + token);
  if (deadline.count() > 0) c.set_deadline(std::chrono::system_clock::now() + deadline);
}

const char* Upstream::unary_methods() {
  return "GetInfo, AcquireLease, StealLease, Heartbeat, ReleaseLease, Arm, Disarm, RunTrajectory, Cancel, "
         "ResetFault, EStop, Configure, GetFaultLog, ListRuns";
}

CallResult Upstream::call(const std::string& method, const std::string& token, const std::string& request_json) const {
  auto it = methods().find(method);
  if (it == methods().end()) {
    CallResult r;
    r.code = "INVALID_ARGUMENT";
    r.message = "method: \"" + method + "\" is not one the console may call (" + unary_methods() + ")";
    return r;
  }
  grpc::ClientContext c;
  prepare(c, token, std::chrono::milliseconds(method == "GetFaultLog" || method == "ListRuns" ? 10000 : 5000));
  return it->second(*stub_, c, request_json);
}

}  // namespace hasel::web
