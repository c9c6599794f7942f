// The command lease: acquire, steal, heartbeat, release.
#include "grpc_common.h"

namespace hasel::service {

// ---- the lease ----------------------------------------------------------------------------------

/// The holder as the logs show it: the client's own name, and the token's name when there are tokens.
std::string ShoulderService::lease_name(const Identity& id, const std::string& client_name) const {
  // Bounded and escaped: it goes into logs, events and other clients' errors.
  const std::string token_name = sanitize(id.name, 64);
  if (client_name.empty()) return token_name;
  const std::string name = sanitize(client_name, string_field_limit("client_name"));
  return auth_.has_tokens() ? name + " (" + token_name + ")" : name;
}

void ShoulderService::grant_lease_locked(const Identity& id, const std::string& client_name, pb::Lease& lease) {
  lease_id_ = new_lease_id();
  lease_client_ = lease_name(id, client_name);
  lease_owner_ = id.name;
  lease_beat_ = std::chrono::steady_clock::now();
  lease.set_lease_id(lease_id_);
  lease.set_deadman_s(rt_.config().deadman_s);
}

grpc::ServerUnaryReactor* ShoulderService::AcquireLease(CallbackServerContext* ctx, const pb::AcquireLeaseRequest* req,
                                                        pb::Lease* lease) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kOperator, denied);
  if (!id) return done(ctx, denied);
  std::lock_guard<std::mutex> lock(lease_mu_);
  if (!lease_id_.empty())
    return done(ctx, grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                  "the lease is held by '" + lease_client_ + "'; it must be released or expire first "
                                  "(an admin may StealLease)"));
  grant_lease_locked(*id, req->client_name(), *lease);
  rt_.post_event(EventKind::kLease, "acquired by '" + lease_client_ + "'");
  spdlog::info("lease acquired by '{}'", lease_client_);
  return done(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* ShoulderService::StealLease(CallbackServerContext* ctx, const pb::StealLeaseRequest* req,
                                                      pb::Lease* lease) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kAdmin, denied);
  if (!id) return done(ctx, denied);
  if (req->reason().empty()) return done(ctx, invalid("reason: required (it goes into the log)"));
  std::lock_guard<std::mutex> lock(lease_mu_);
  const std::string from = lease_client_.empty() ? "nobody" : "'" + lease_client_ + "'";
  grant_lease_locked(*id, req->client_name(), *lease);
  const std::string text = "stolen from " + from + " by admin '" + lease_client_ + "': " + sanitize(req->reason(), 1024);
  rt_.post_event(EventKind::kLease, text);
  spdlog::warn("lease {}", text);
  return done(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* ShoulderService::Heartbeat(CallbackServerContext* ctx, const pb::HeartbeatRequest* req,
                                                     pb::Lease* lease) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kOperator, denied);
  if (!id) return done(ctx, denied);
  std::lock_guard<std::mutex> lock(lease_mu_);
  if (lease_id_.empty() || !constant_time_equal(req->lease_id(), lease_id_))
    return done(ctx, grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                                  "lease_id: not the current lease (expired, stolen or never held)"));
  if (!lease_bound_to_locked(*id, denied)) return done(ctx, denied);
  lease_beat_ = std::chrono::steady_clock::now();
  lease->set_lease_id(lease_id_);
  lease->set_deadman_s(rt_.config().deadman_s);
  return done(ctx, grpc::Status::OK);
}

grpc::ServerUnaryReactor* ShoulderService::ReleaseLease(CallbackServerContext* ctx, const pb::ReleaseLeaseRequest* req,
                                                        pb::ReleaseLeaseResponse*) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kOperator, denied);
  if (!id) return done(ctx, denied);
  {
    std::lock_guard<std::mutex> lock(lease_mu_);
    if (lease_id_.empty() || !constant_time_equal(req->lease_id(), lease_id_))
      return done(ctx, grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "lease_id: not the current lease"));
    if (!lease_bound_to_locked(*id, denied)) return done(ctx, denied);
    rt_.post_event(EventKind::kLease, "released by '" + lease_client_ + "'");
    lease_id_.clear();
    lease_client_.clear();
  }
  // Releasing while HV is on ramps the rig down: nobody is in control any more.
  auto* c = new Command;
  c->kind = CommandKind::kDisarm;
  // No completion: nobody waits for the answer; the fan-out thread only frees it.
  if (!rt_.submit(c)) {
    delete c;
    rt_.deadman_expired();
  }
  return done(ctx, grpc::Status::OK);
}

}  // namespace hasel::service
