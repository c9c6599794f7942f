#include "cli_common.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "hasel/common/channels.h"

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

namespace {

using google::protobuf::FieldDescriptor;

nlohmann::ordered_json field_value(const google::protobuf::Message& m, const FieldDescriptor* f, int i);

}  // namespace

nlohmann::ordered_json tick_json(const pb::RigState& s) {
  // docs/DATA.md's columns (common/tick_schema.h), in that order: the names of state.csv.
  nlohmann::ordered_json j;
  j["sequence"] = s.sequence();
  j["t_s"] = s.t_s();
  j["state"] = state_name(s.state());
  const pb::Vector3* v[3] = {&s.reference(), &s.estimate(), &s.mocap()};
  const char* vn[3] = {"reference", "estimate", "mocap"};
  for (int k = 0; k < 3; ++k) {
    j[std::string(vn[k]) + "_x_mm"] = v[k]->x_mm();
    j[std::string(vn[k]) + "_y_mm"] = v[k]->y_mm();
    j[std::string(vn[k]) + "_z_mm"] = v[k]->z_mm();
  }
  j["estimate_valid"] = s.estimate_valid();
  j["estimate_in_range"] = s.estimate_in_range();
  j["mocap_valid"] = s.mocap_valid();
  const auto per_channel = [&](const char* group, const char* unit, const google::protobuf::RepeatedField<double>& x) {
    for (std::size_t c = 0; c < kChannelNames.size(); ++c)
      j[std::string(group) + "_" + std::string(kChannelNames[c]) + "_" + unit] =
          static_cast<int>(c) < x.size() ? nlohmann::ordered_json(x[static_cast<int>(c)]) : nlohmann::ordered_json();
  };
  per_channel("q_ref", "mm", s.q_ref_mm());
  per_channel("q_est", "mm", s.q_est_mm());
  per_channel("commanded", "kV", s.commanded_kv());
  per_channel("sensing", "V", s.sensing_v());
  j["latched_fault"] = s.latched_fault();
  j["latched_fault_channel"] = s.latched_fault_channel();
  j["tick_compute_s"] = s.tick_compute_s();
  j["overruns"] = s.overruns();
  j["published_steady_ns"] = s.published_steady_ns();  // live only: not in state.csv
  return j;
}

nlohmann::ordered_json json_of(const google::protobuf::Message& m) {
  // Every field, by its proto name, 64-bit integers as numbers (protobuf's JSON prints them as
  // strings), unset `optional` fields as null, and a RigState as its flat tick (docs/DATA.md).
  if (const auto* s = dynamic_cast<const pb::RigState*>(&m)) return tick_json(*s);
  nlohmann::ordered_json j = nlohmann::ordered_json::object();
  const auto* d = m.GetDescriptor();
  const auto* r = m.GetReflection();
  for (int k = 0; k < d->field_count(); ++k) {
    const auto* f = d->field(k);
    if (f->is_repeated()) {
      auto a = nlohmann::ordered_json::array();
      for (int i = 0; i < r->FieldSize(m, f); ++i) a.push_back(field_value(m, f, i));
      j[f->name()] = a;
    } else if (f->has_presence() && !r->HasField(m, f)) {
      j[f->name()] = nullptr;  // an unset optional, or a oneof's other members
    } else {
      j[f->name()] = field_value(m, f, -1);
    }
  }
  return j;
}

namespace {

nlohmann::ordered_json field_value(const google::protobuf::Message& m, const FieldDescriptor* f, int i) {
  const auto* r = m.GetReflection();
  const bool rep = i >= 0;
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32: return rep ? r->GetRepeatedInt32(m, f, i) : r->GetInt32(m, f);
    case FieldDescriptor::CPPTYPE_INT64: return rep ? r->GetRepeatedInt64(m, f, i) : r->GetInt64(m, f);
    case FieldDescriptor::CPPTYPE_UINT32: return rep ? r->GetRepeatedUInt32(m, f, i) : r->GetUInt32(m, f);
    case FieldDescriptor::CPPTYPE_UINT64: return rep ? r->GetRepeatedUInt64(m, f, i) : r->GetUInt64(m, f);
    case FieldDescriptor::CPPTYPE_DOUBLE: return rep ? r->GetRepeatedDouble(m, f, i) : r->GetDouble(m, f);
    case FieldDescriptor::CPPTYPE_FLOAT: return rep ? r->GetRepeatedFloat(m, f, i) : r->GetFloat(m, f);
    case FieldDescriptor::CPPTYPE_BOOL: return rep ? r->GetRepeatedBool(m, f, i) : r->GetBool(m, f);
    case FieldDescriptor::CPPTYPE_ENUM: {
      const auto* e = rep ? r->GetRepeatedEnum(m, f, i) : r->GetEnum(m, f);
      if (e->type()->full_name() == "hasel.shoulder.v1.SupervisorState")  // as in a tick: "running"
        return state_name(static_cast<pb::SupervisorState>(e->number()));
      return e->name();
    }
    case FieldDescriptor::CPPTYPE_STRING:
      if (f->type() == FieldDescriptor::TYPE_BYTES) return nlohmann::ordered_json();  // never printed
      return rep ? r->GetRepeatedString(m, f, i) : r->GetString(m, f);
    case FieldDescriptor::CPPTYPE_MESSAGE: return json_of(rep ? r->GetRepeatedMessage(m, f, i) : r->GetMessage(m, f));
  }
  return nullptr;
}

}  // namespace

std::string to_json(const google::protobuf::Message& m) { return json_of(m).dump(2); }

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
  auto now = c.state().state();
  if (now == pb::SUPERVISOR_STATE_ARMED) return;
  // Right after a cancelled or Ctrl-C'd run the rig is still ramping down (Stopping), and Arm
  // would be refused ("arming needs state disarmed, not stopping"): wait for the ramp's end, up
  // to the same bound as arming's own, then arm. An outside test found `run` failing so.
  if (now == pb::SUPERVISOR_STATE_STOPPING)
    now = wait_state(c, [](const pb::RigState& rs) { return rs.state() != pb::SUPERVISOR_STATE_STOPPING; }, 30).state();
  if (now == pb::SUPERVISOR_STATE_ARMED) return;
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
