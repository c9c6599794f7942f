#pragma once
// Private to shoulderctl: the exit codes, the Ctrl-C plumbing, the client, the lease and the
// helpers the commands share (docs/CLI.md).
#include <grpcpp/grpcpp.h>

#include <nlohmann/json.hpp>

#include <atomic>
#include <functional>
#include <initializer_list>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

namespace hasel::cli {

namespace pb = hasel::shoulder::v1;

// Exit codes (docs/CLI.md).
enum Exit : int {
  kOk = 0,
  kRunNotCompleted = 1,   // a run ended other than completed; disarm or cancel ended in fault or e-stop
  kUsage = 2,             // bad command line or local input (a CSV)
  kUnavailable = 3,       // cannot reach the server (or TLS failed)
  kDenied = 4,            // UNAUTHENTICATED or PERMISSION_DENIED
  kPrecondition = 5,      // FAILED_PRECONDITION (wrong state, lease held by another)
  kInvalid = 6,           // INVALID_ARGUMENT
  kOtherRpc = 7,          // any other gRPC error
  kInterrupted = 130,     // Ctrl-C
};

/// Not an exit code: what a command returns when it ran to its end. main() then exits kOk, or
/// kInterrupted if Ctrl-C came meanwhile, and it looks only after the command has returned, so
/// a Ctrl-C during the command's lease release (Lease::release, or ~Lease) still counts.
inline constexpr int kFinished = -1;

extern std::atomic<bool> g_interrupted;
extern std::mutex g_ctx_mu;
extern grpc::ClientContext* g_ctx;  // the blocking call Ctrl-C cancels

struct ActiveCall {
  explicit ActiveCall(grpc::ClientContext* c) {
    std::lock_guard<std::mutex> l(g_ctx_mu);
    g_ctx = c;
  }
  ~ActiveCall() {
    std::lock_guard<std::mutex> l(g_ctx_mu);
    g_ctx = nullptr;
  }
};

struct RpcFailure {
  std::string method;
  grpc::Status status;
};

int exit_for(grpc::StatusCode c);
const char* code_name(grpc::StatusCode c);
const char* state_name(pb::SupervisorState s);
std::string read_file(const std::string& path);
/// --json: every field by its proto name, numbers as numbers, a RigState as its flat tick.
std::string to_json(const google::protobuf::Message& m);
/// One tick in docs/DATA.md's names (state.csv's columns) plus published_steady_ns.
nlohmann::ordered_json tick_json(const pb::RigState& s);
nlohmann::ordered_json json_of(const google::protobuf::Message& m);

/// The global options (before the subcommand).
struct Options {
  std::string target = "127.0.0.1:50051", token, tls_ca, tls_cert, tls_key;
  double timeout_s = 10.0;
  bool json = false;
};

class Client {
 public:
  explicit Client(const Options& o);
  void prepare(grpc::ClientContext& c, bool deadline = true) const;
  template <typename Req, typename Resp>
  Resp call(const char* name, grpc::Status (pb::Shoulder::Stub::*fn)(grpc::ClientContext*, const Req&, Resp*),
            const Req& req) const {
    grpc::ClientContext c;
    prepare(c);
    Resp resp;
    ActiveCall a(&c);
    const auto st = (stub_.get()->*fn)(&c, req, &resp);
    if (!st.ok()) throw RpcFailure{name, st};
    return resp;
  }
  pb::RigState state() const;
  pb::Shoulder::Stub& stub() const { return *stub_; }
  const Options& options() const { return o_; }

 private:
  Options o_;
  std::unique_ptr<pb::Shoulder::Stub> stub_;
};

/// The lease for the duration of one command. Leaving cancels a run, disarms and releases.
/// A command calls release() at the end of its normal path, so a refused release is reported.
class Lease {
 public:
  explicit Lease(const Client& c, const std::string& name = "shoulderctl");
  /// Releases unless release() did; an error then goes unreported (the command is failing, or was
  /// interrupted, already).
  ~Lease();
  /// Cancels a run, stops the heartbeat and releases (which ramps down): what leaving does, but a
  /// refused or failed ReleaseLease throws RpcFailure. Once only; the lease is gone either way.
  void release();
  const std::string& id() const { return id_; }
  bool lost() const { return lost_; }

 private:
  template <typename Req, typename Resp>
  void try_call(const char* name, grpc::Status (pb::Shoulder::Stub::*fn)(grpc::ClientContext*, const Req&, Resp*),
                const Req& req) {
    try {
      c_.call(name, fn, req);
    } catch (const RpcFailure&) {
    }
  }
  const Client& c_;
  std::string id_;
  bool released_ = false;
  std::atomic<bool> stop_{false}, lost_{false};
  std::thread beat_;
};

/// Polls the rig's state until `done` says so; throws on Ctrl-C or after `timeout_s`, naming the
/// state the rig stayed in.
pb::RigState wait_state(const Client& c, const std::function<bool(const pb::RigState&)>& done, double timeout_s);
/// Until the rig is in one of `want`.
pb::RigState wait_state(const Client& c, std::initializer_list<pb::SupervisorState> want, double timeout_s);

/// Arms unless armed already; throws unless the rig ends armed.
void arm(const Client& c, const Lease& l);

/// A progress bar, f in [0, 1].
std::string bar(double f, int width = 30);

}  // namespace hasel::cli
