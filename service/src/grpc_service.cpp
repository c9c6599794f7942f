#include "grpc_common.h"

#include "hasel/common/thread_name.h"

namespace hasel::service {

void to_proto(const StateSample& s, pb::RigState& m) {
  m.set_sequence(s.sequence);
  m.set_t_s(s.t_s);
  m.set_state(to_proto(s.state));
  auto v3 = [](const double* p, pb::Vector3* v) {
    v->set_x_mm(p[0]);
    v->set_y_mm(p[1]);
    v->set_z_mm(p[2]);
  };
  v3(s.ref_mm, m.mutable_reference());
  v3(s.est_mm, m.mutable_estimate());
  v3(s.mocap_mm, m.mutable_mocap());
  m.set_estimate_valid(s.estimate_valid);
  m.set_estimate_in_range(s.estimate_in_range);
  m.set_mocap_valid(s.mocap_valid);
  auto rep = [](const PerChannel& a, google::protobuf::RepeatedField<double>* f) {
    f->Clear();
    for (double x : a) f->Add(x);
  };
  rep(s.q_ref_mm, m.mutable_q_ref_mm());
  rep(s.q_est_mm, m.mutable_q_est_mm());
  rep(s.commanded_kV, m.mutable_commanded_kv());
  rep(s.sensing_V, m.mutable_sensing_v());
  m.set_latched_fault(std::string(safety::to_string(s.latched)));
  m.set_latched_fault_channel(s.latched_channel >= 0 ? std::string(kChannelNames[static_cast<std::size_t>(s.latched_channel)]) : "");
  m.set_tick_compute_s(s.compute_s);
  m.set_overruns(s.overruns);
  m.set_published_steady_ns(s.published_ns);
}

// ---- the service --------------------------------------------------------------------------------

ShoulderService::ShoulderService(Runtime& rt, Authenticator auth)
    : rt_(rt), auth_(std::move(auth)), wave_(std::make_unique<WaveformSample>()) {
  new_states_.reserve(kMaxPerRound);
}

ShoulderService::~ShoulderService() { finish_streams(); }

void ShoulderService::set_health(grpc::HealthCheckServiceInterface* h) {
  // Regression (the busy-machine suite): the service name was first set by the fan-out thread's
  // first round, and a health check that came before it got NOT_FOUND "service name unknown".
  // Set here, before shoulderd says it listens; the fan-out thread sets it again on its first round.
  if (h != nullptr) {
    StateSample s;
    const bool serving = !rt_.latest(s) ||
                         (s.state != safety::SupervisorState::kFault && s.state != safety::SupervisorState::kEStopped);
    h->SetServingStatus(kServiceName, serving);
  }
  health_.store(h);
}

void ShoulderService::start_fanout() {
  if (running_.exchange(true)) return;
  fanout_ = std::thread([this] {
    name_this_thread("hasel-fanout");
    fanout();
  });
}

void ShoulderService::finish_streams() {
  {
    std::lock_guard<std::mutex> lock(subs_mu_);
    for (auto* w : subs_) w->finish(grpc::Status::OK);
  }
  if (running_.exchange(false) && fanout_.joinable()) fanout_.join();
  std::lock_guard<std::mutex> lock(estop_mu_);  // the fan-out thread has stopped: answer what waits
  for (auto& e : estops_) e.reactor->Finish(grpc::Status::OK);
  estops_.clear();
}

std::size_t ShoulderService::subscribers() const {
  std::lock_guard<std::mutex> lock(subs_mu_);
  return subs_.size();
}

void ShoulderService::unregister(Subscriber* s) {
  std::lock_guard<std::mutex> lock(subs_mu_);
  subs_.erase(s);
}

void ShoulderService::add_subscriber(Subscriber* s) {
  {
    std::lock_guard<std::mutex> lock(subs_mu_);
    if (subs_.size() < kMaxSubscribers) {
      subs_.insert(s);
      return;
    }
  }
  s->finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                         "too many subscribers (" + std::to_string(kMaxSubscribers) + ")"));
}

void EncodedTicks::reset(const std::vector<StateSample>* ticks) {
  ticks_ = ticks;
  // assign() keeps the capacity: after the first rounds the fan-out allocates no vectors here.
  bytes_.resize(ticks->size());
  encoded_.assign(ticks->size(), false);
}

const grpc::ByteBuffer& EncodedTicks::bytes(std::size_t i) {
  if (!encoded_[i]) {
    to_proto((*ticks_)[i], msg_);
    bool own = false;
    bytes_[i].Clear();
    if (!grpc::SerializationTraits<pb::RigState>::Serialize(msg_, &bytes_[i], &own).ok()) bytes_[i].Clear();
    encoded_[i] = true;
    ++encodings_;
  }
  return bytes_[i];
}

void ShoulderService::fanout() {
  FanoutFrame f;
  while (running_.load()) {
    // Completed commands.
    Command* c = nullptr;
    while (rt_.pop_done(c)) {
      rt_.completed(*c);
      if (c->owner == CommandOwner::kSubmitter) continue;
      std::unique_ptr<Command> own(c);  // frees whatever the command replaced, here, not in the loop
      // Every command this service submits carries its own Completion (or none).
      auto* cmp = static_cast<Completion*>(c->completion.get());
      // A Configure releases its claim (ConfigureClaim) now that its
      // settings are in effect, before its answer goes out: a client that retries once answered is
      // never refused for it. (Released when the command was freed, after the answer, a quick next
      // Configure was refused ABORTED: a clean-clone run.)
      if (cmp != nullptr) cmp->claim.reset();
      std::string run_id, record_error;
      if (c->kind == CommandKind::kRun && c->ok()) {
        // The loop is already pushing this run's ticks (and may have ended it); the recorder holds
        // them until the file is open, and closes it on the loop's end marker.
        run_id = rt_.recorder().begin_run(c->run_number, rt_.run_meta(c->description),
                                          {c->lead_in_s, c->last_period_from_s}, record_error);
        // A run that cannot be recorded does not go on: nothing of it would be kept.
        if (run_id.empty()) rt_.ramp_down("recording failed: " + record_error + "; the run is stopped and the rig ramps down");
      }
      if (cmp != nullptr && cmp->on_answer) cmp->on_answer(*c, run_id, record_error);
      if (cmp != nullptr && cmp->reactor != nullptr) {
        const std::string msg(c->message_view());
        if (cmp->response != nullptr) {
          cmp->response->set_state(to_proto(c->state_after));
          cmp->response->set_message(msg);
          if (!run_id.empty()) {
            cmp->response->set_run_id(run_id);
            cmp->response->set_lead_in_s(c->lead_in_s);
            cmp->response->set_duration_s(c->duration_s);
          }
        }
        if (cmp->configure != nullptr && c->ok()) {
          cmp->configure->set_feedback(to_proto(c->settings.feedback));
          cmp->configure->set_controller(to_proto(c->settings.controller));
          to_proto(c->settings.ff_pi, cmp->configure->mutable_ff_pi_gains());
          to_proto(c->settings.paper, cmp->configure->mutable_paper_gains());
          cmp->configure->set_table_ii_gains(c->settings.paper_table_ii);
        }
        if (!record_error.empty())
          cmp->reactor->Finish(grpc::Status(grpc::StatusCode::INTERNAL, "recording failed: " + record_error +
                                                                            "; the run is stopped and the rig ramps down"));
        else
          cmp->reactor->Finish(c->ok() ? grpc::Status::OK : grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, msg));
      }
    }
    // The operator dead-man: a lease whose heartbeat stopped ends with a controlled ramp-down.
    {
      std::lock_guard<std::mutex> lock(lease_mu_);
      const double since_beat_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - lease_beat_).count();
      if (!lease_id_.empty() && since_beat_s > rt_.config().deadman_s) {
        rt_.deadman_expired();
        // The measured gap, not only the limit: whoever reads the event log can tell a client that
        // stopped beating (seconds) from one that was late by a scheduling hiccup (just over).
        rt_.post_event(EventKind::kLease, fmt::format("expired: '{}' sent no heartbeat for {:.1f} ms (dead-man {:.0f} ms); ramping down",
                                            lease_client_, 1e3 * since_beat_s, 1e3 * rt_.config().deadman_s));
        spdlog::warn("lease of '{}' expired (no heartbeat for {:.3f} s, dead-man {} s): ramping down", lease_client_,
                     since_beat_s, rt_.config().deadman_s);
        lease_id_.clear();
        lease_client_.clear();
      }
    }
    f.now = std::chrono::steady_clock::now();
    new_states_.clear();
    StateSample ns;
    while (new_states_.size() < kMaxPerRound && rt_.pop_state(ns)) new_states_.push_back(ns);
    f.new_states = &new_states_;
    encoded_.reset(&new_states_);
    f.encoded = &encoded_;
    // A run ended in these ticks: its file is closed with its status before any client sees the
    // state that follows (a client that saw Armed finds the run completed in ListRuns).
    if (std::any_of(new_states_.begin(), new_states_.end(), [](const StateSample& x) { return x.run_end != 0; }))
      rt_.recorder().drain();
    f.have_state = rt_.latest(f.state, &f.state_version);
    f.last_event = rt_.last_event_sequence();
    f.waveform = nullptr;
    if (rt_.latest_waveform(*wave_, &f.waveform_version)) f.waveform = wave_.get();
    // E-stop answers, once the latch is visible (EStop).
    {
      std::lock_guard<std::mutex> lock(estop_mu_);
      for (auto it = estops_.begin(); it != estops_.end();) {
        const bool latched = f.have_state && f.state.state == safety::SupervisorState::kEStopped &&
                             f.state.sequence > it->after_sequence;
        if (!latched && f.now < it->deadline) {
          ++it;
          continue;
        }
        it->reactor->Finish(grpc::Status::OK);
        it = estops_.erase(it);
      }
    }
    // Health follows the latch.
    if (auto* h = health_.load(); h != nullptr && f.have_state) {
      const bool serving = f.state.state != safety::SupervisorState::kFault && f.state.state != safety::SupervisorState::kEStopped;
      if (static_cast<int>(serving) != health_serving_) {
        h->SetServingStatus(kServiceName, serving);
        health_serving_ = serving ? 1 : 0;
      }
    }
    {
      std::lock_guard<std::mutex> lock(subs_mu_);
      for (auto* w : subs_) w->poll(f);
    }
    // Until the loop publishes again (or 1 ms: commands, the dead-man and shutdown still run when
    // the loop is stopped).
    rt_.wait_published(std::chrono::microseconds(1000));
  }
}

// ---- who may do what ----------------------------------------------------------------------------

std::optional<Identity> ShoulderService::authorize(CallbackServerContext* ctx, Role min, grpc::Status& denied) const {
  const auto& md = ctx->client_metadata();
  const auto it = md.find("authorization");
  const std::string_view value = it == md.end() ? std::string_view{} : std::string_view(it->second.data(), it->second.size());
  if (auth_.has_tokens()) {
    // Exactly one credential, of a bounded size: which of two tokens counts must never be a guess.
    if (const auto n = md.count("authorization"); n > 1) {
      denied = grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                            "authorization: " + std::to_string(n) + " headers; send exactly one");
      return std::nullopt;
    }
    if (value.size() > kMaxAuthorizationBytes) {
      denied = grpc::Status(grpc::StatusCode::UNAUTHENTICATED, "authorization: " + std::to_string(value.size()) +
                                                                   " bytes; at most " + std::to_string(kMaxAuthorizationBytes));
      return std::nullopt;
    }
  }
  auto id = auth_.authenticate(value, ctx->peer());
  if (!id) {
    denied = grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                          it == md.end() ? "authorization: missing; send 'authorization: Bearer <token>'"
                                         : "authorization: the token is not valid");
    return std::nullopt;
  }
  if (static_cast<int>(id->role) < static_cast<int>(min)) {
    denied = grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "role: '" + id->name + "' is " +
                                                                   std::string(to_string(id->role)) + "; this needs " +
                                                                   std::string(to_string(min)));
    return std::nullopt;
  }
  return id;
}

bool ShoulderService::lease_is(const std::string& lease_id) {
  std::lock_guard<std::mutex> lock(lease_mu_);
  return !lease_id_.empty() && constant_time_equal(lease_id, lease_id_);
}

bool ShoulderService::may_command(CallbackServerContext* ctx, const std::string& lease_id, Role min, grpc::Status& denied) {
  const auto id = authorize(ctx, min, denied);
  if (!id) return false;
  std::lock_guard<std::mutex> lock(lease_mu_);
  if (lease_id_.empty() || !constant_time_equal(lease_id, lease_id_)) {
    denied = grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                          lease_id_.empty() ? "lease_id: nobody holds the command lease (AcquireLease first)"
                                            : "lease_id: this client does not hold the command lease (held by '" +
                                                  lease_client_ + "')");
    return false;
  }
  return lease_bound_to_locked(*id, denied);
}

bool ShoulderService::lease_bound_to_locked(const Identity& id, grpc::Status& denied) const {
  // With tokens, a lease works only for the identity whose token acquired it: an id that leaked
  // to another operator is not a key. Without tokens every local client is the same operator.
  if (!auth_.has_tokens() || id.name == lease_owner_) return true;
  denied = grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                        "lease_id: the lease belongs to another identity (held by '" + lease_client_ +
                            "'); a lease works only with the token that acquired it");
  return false;
}

grpc::ServerUnaryReactor* ShoulderService::command(CallbackServerContext* ctx, const std::string& lease_id,
                                                   std::unique_ptr<Command> c, pb::CommandResponse* resp, Role min) {
  grpc::Status denied;
  if (!may_command(ctx, lease_id, min, denied)) return done(ctx, denied);
  auto* r = ctx->DefaultReactor();
  submit(r, std::move(c), resp);
  return r;
}

void ShoulderService::submit(grpc::ServerUnaryReactor* r, std::unique_ptr<Command> c, pb::CommandResponse* resp) {
  c->completion = std::make_unique<Completion>(r, resp);
  Command* raw = c.release();
  if (!rt_.submit(raw)) {
    delete raw;  // and its completion
    r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "the command queue is full; retry"));
  }
}

}  // namespace hasel::service
