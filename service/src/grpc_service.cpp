#include "hasel/service/grpc_service.h"

#include <cmath>
#include <random>
#include <sstream>

#include "hasel/common/error.h"

namespace hasel::service {

namespace pb = hasel::shoulder::v1;

namespace {
pb::SupervisorState to_proto(safety::SupervisorState s) {
  return static_cast<pb::SupervisorState>(static_cast<int>(s) + 1);
}

/// What a command's completion needs: the reactor to finish and the response to fill.
struct Completion {
  grpc::ServerUnaryReactor* reactor;
  pb::CommandResponse* response;
};

std::string new_lease_id() {
  std::random_device rd;
  std::ostringstream os;
  os << std::hex << rd() << rd() << rd() << rd();
  return os.str();
}
}  // namespace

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
}

/// One state subscriber. Only one write is in flight; the fan-out thread offers the newest sample
/// whenever the previous write is done, so a slow client drops samples instead of queueing them.
class StateWriter final : public grpc::ServerWriteReactor<pb::RigState> {
 public:
  StateWriter(ShoulderService* svc, double period_s) : svc_(svc), period_s_(period_s) {}
  /// Fan-out thread: offer a sample. Returns without writing if one is in flight or too soon.
  void offer(const StateSample& s, std::uint64_t version, std::chrono::steady_clock::time_point now) {
    std::lock_guard<std::mutex> lock(mu_);
    if (finished_ || in_flight_ || version == last_version_) return;
    if (last_version_ != 0 && std::chrono::duration<double>(now - last_sent_).count() < period_s_) return;
    to_proto(s, msg_);
    last_version_ = version;
    last_sent_ = now;
    in_flight_ = true;
    StartWrite(&msg_);
  }
  void finish(const grpc::Status& st) {
    std::lock_guard<std::mutex> lock(mu_);
    if (finished_) return;
    finished_ = true;
    Finish(st);
  }
  void OnWriteDone(bool ok) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      in_flight_ = false;
    }
    if (!ok) finish(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
  }
  void OnCancel() override { finish(grpc::Status::CANCELLED); }
  void OnDone() override {
    svc_->unregister(this);
    delete this;
  }

 private:
  ShoulderService* svc_;
  double period_s_;
  std::mutex mu_;
  bool finished_ = false, in_flight_ = false;
  std::uint64_t last_version_ = 0;
  std::chrono::steady_clock::time_point last_sent_{};
  pb::RigState msg_;
};

ShoulderService::ShoulderService(Runtime& rt) : rt_(rt) {}

ShoulderService::~ShoulderService() { finish_streams(); }

void ShoulderService::start_fanout() {
  if (running_.exchange(true)) return;
  fanout_ = std::thread([this] { fanout(); });
}

void ShoulderService::finish_streams() {
  {
    std::lock_guard<std::mutex> lock(subs_mu_);
    for (auto* w : subs_) w->finish(grpc::Status::OK);
  }
  if (running_.exchange(false) && fanout_.joinable()) fanout_.join();
}

void ShoulderService::unregister(StateWriter* w) {
  std::lock_guard<std::mutex> lock(subs_mu_);
  subs_.erase(w);
}

void ShoulderService::fanout() {
  StateSample s;
  std::uint64_t version = 0;
  while (running_.load()) {
    // Completed commands.
    Command* c = nullptr;
    while (rt_.pop_done(c)) {
      if (c->owned_by_submitter) continue;
      std::unique_ptr<Command> own(c);
      auto* done = static_cast<Completion*>(c->completion);
      if (c->kind == CommandKind::kRun && c->ok) {
        // The loop is already pushing this run's ticks; the recorder holds them until the file is open.
        rt_.recorder().begin_run(rt_.run_meta(c->description));
        recorded_run_ = true;
      }
      if (done != nullptr && done->reactor != nullptr) {
        done->response->set_state(to_proto(c->state_after));
        done->response->set_message(c->message);
        done->reactor->Finish(c->ok ? grpc::Status::OK : grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, c->message));
      }
      delete done;
    }
    // The operator dead-man: a lease whose heartbeat stopped ends with a controlled ramp-down.
    {
      std::lock_guard<std::mutex> lock(lease_mu_);
      if (!lease_id_.empty() &&
          std::chrono::duration<double>(std::chrono::steady_clock::now() - lease_beat_).count() > rt_.config().deadman_s) {
        rt_.deadman_expired();
        lease_id_.clear();
        lease_client_.clear();
      }
    }
    // A recorded run ends when the rig leaves Running; the file gets the final status.
    if (recorded_run_ && rt_.latest(s, &version) && s.state != safety::SupervisorState::kRunning) {
      std::string status = s.state == safety::SupervisorState::kArmed ? "completed"
                           : s.state == safety::SupervisorState::kFault ? "fault: " + std::string(safety::to_string(s.latched))
                           : s.state == safety::SupervisorState::kEStopped ? "estopped"
                                                                           : "stopped";
      rt_.recorder().end_run(status);
      recorded_run_ = false;
    }
    // Health follows the latch.
    if (auto* h = health_.load(); h != nullptr && rt_.latest(s, &version)) {
      const bool serving = s.state != safety::SupervisorState::kFault && s.state != safety::SupervisorState::kEStopped;
      if (static_cast<int>(serving) != health_serving_) {
        h->SetServingStatus(kServiceName, serving);
        health_serving_ = serving ? 1 : 0;
      }
    }
    // State to every subscriber.
    if (rt_.latest(s, &version)) {
      const auto now = std::chrono::steady_clock::now();
      std::lock_guard<std::mutex> lock(subs_mu_);
      for (auto* w : subs_) w->offer(s, version, now);
    }
    std::this_thread::sleep_for(std::chrono::microseconds(250));
  }
}

grpc::ServerUnaryReactor* ShoulderService::GetInfo(grpc::CallbackServerContext* ctx, const pb::GetInfoRequest*,
                                                   pb::RigInfo* info) {
  const auto& cfg = rt_.config();
  const auto& p = cfg.protocol;
  info->set_software_version(p.software_version);
  info->set_api_version("hasel.shoulder.v1");
  info->set_backend("sim");
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    auto* ch = info->add_channels();
    ch->set_name(std::string(kChannelNames[i]));
    ch->set_amplifier(p.rig.amplifier[i].model);
    ch->set_amplifier_gain_v_per_v(p.rig.amplifier[i].gain_V_per_V);
    ch->set_limit_kv(p.supervisor.output.channel[i].limit_kV);
    ch->set_slew_kv_per_s(p.supervisor.output.channel[i].slew_kV_per_s);
  }
  info->set_l_m_mm(p.loop.l_m_mm);
  info->set_r_t_mm(p.loop.tendon_map.r_t_mm);
  info->set_q_t_mm(p.loop.tendon_map.q_t_mm);
  info->set_loop_rate_hz(1.0 / p.loop.tick_s);
  info->set_sensing_rate_hz(p.rig.sensing.sample_rate_Hz);
  info->set_time_scale(cfg.time_scale);
  info->set_estimator_loaded(true);
  info->set_estimator_test_rmse_phi_deg(rt_.calibration().lockin_model.metrics().test_rmse_phi_deg);
  info->set_estimator_test_rmse_theta_deg(rt_.calibration().lockin_model.metrics().test_rmse_theta_deg);
  info->set_feedback(experiments::to_string(cfg.feedback));
  info->set_controller("ff-pi");
  info->set_deadman_s(cfg.deadman_s);
  auto* r = ctx->DefaultReactor();
  r->Finish(grpc::Status::OK);
  return r;
}

grpc::ServerWriteReactor<pb::RigState>* ShoulderService::StreamState(grpc::CallbackServerContext*,
                                                                     const pb::StreamStateRequest* req) {
  const double loop_hz = 1.0 / rt_.config().protocol.loop.tick_s * rt_.config().time_scale;
  const double rate = req->rate_hz();
  auto* w = new StateWriter(this, (rate <= 0.0 || rate >= loop_hz) ? 0.0 : 1.0 / rate);
  if (!std::isfinite(rate) || rate < 0.0) {
    w->finish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                           field_message("rate_Hz", rate, "must be finite and >= 0 (0: every tick)")));
    return w;
  }
  std::lock_guard<std::mutex> lock(subs_mu_);
  if (subs_.size() >= 1000) {
    w->finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "too many state subscribers (1000)"));
    return w;
  }
  subs_.insert(w);
  return w;
}

bool ShoulderService::lease_ok(const std::string& id) {
  std::lock_guard<std::mutex> lock(lease_mu_);
  return !lease_id_.empty() && id == lease_id_;
}

grpc::ServerUnaryReactor* ShoulderService::AcquireLease(grpc::CallbackServerContext* ctx,
                                                        const pb::AcquireLeaseRequest* req, pb::Lease* lease) {
  auto* r = ctx->DefaultReactor();
  std::lock_guard<std::mutex> lock(lease_mu_);
  if (!lease_id_.empty()) {
    r->Finish(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                           "the lease is held by '" + lease_client_ + "'; it must be released or expire first"));
    return r;
  }
  lease_id_ = new_lease_id();
  lease_client_ = req->client_name().empty() ? ctx->peer() : req->client_name();
  lease_beat_ = std::chrono::steady_clock::now();
  lease->set_lease_id(lease_id_);
  lease->set_deadman_s(rt_.config().deadman_s);
  r->Finish(grpc::Status::OK);
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::Heartbeat(grpc::CallbackServerContext* ctx, const pb::HeartbeatRequest* req,
                                                     pb::Lease* lease) {
  auto* r = ctx->DefaultReactor();
  std::lock_guard<std::mutex> lock(lease_mu_);
  if (lease_id_.empty() || req->lease_id() != lease_id_) {
    r->Finish(grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "lease_id: not the current lease (expired or never held)"));
    return r;
  }
  lease_beat_ = std::chrono::steady_clock::now();
  lease->set_lease_id(lease_id_);
  lease->set_deadman_s(rt_.config().deadman_s);
  r->Finish(grpc::Status::OK);
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::ReleaseLease(grpc::CallbackServerContext* ctx,
                                                        const pb::ReleaseLeaseRequest* req, pb::ReleaseLeaseResponse*) {
  auto* r = ctx->DefaultReactor();
  {
    std::lock_guard<std::mutex> lock(lease_mu_);
    if (lease_id_.empty() || req->lease_id() != lease_id_) {
      r->Finish(grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "lease_id: not the current lease"));
      return r;
    }
    lease_id_.clear();
    lease_client_.clear();
  }
  // Releasing while HV is on ramps the rig down: nobody is in control any more.
  auto* c = new Command;
  c->kind = CommandKind::kDisarm;
  c->completion = new Completion{nullptr, nullptr};
  if (!rt_.submit(c)) {
    delete static_cast<Completion*>(c->completion);
    delete c;
    rt_.deadman_expired();
  } else {
    // Completed without a reactor: the fan-out thread only deletes it.
  }
  r->Finish(grpc::Status::OK);
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::command(grpc::CallbackServerContext* ctx, const std::string& lease_id,
                                                   std::unique_ptr<Command> c, pb::CommandResponse* resp) {
  auto* r = ctx->DefaultReactor();
  if (!lease_ok(lease_id)) {
    r->Finish(grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                           "lease_id: this client does not hold the command lease (AcquireLease first)"));
    return r;
  }
  c->completion = new Completion{r, resp};
  Command* raw = c.release();
  if (!rt_.submit(raw)) {
    delete static_cast<Completion*>(raw->completion);
    delete raw;
    r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "the command queue is full; retry"));
  }
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::Arm(grpc::CallbackServerContext* ctx, const pb::ArmRequest* req,
                                               pb::CommandResponse* resp) {
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kArm;
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::Disarm(grpc::CallbackServerContext* ctx, const pb::DisarmRequest* req,
                                                  pb::CommandResponse* resp) {
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kDisarm;
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::Cancel(grpc::CallbackServerContext* ctx, const pb::CancelRequest* req,
                                                  pb::CommandResponse* resp) {
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kCancel;
  const auto pose = rt_.current_pose();  // validated: inside the workspace
  c->trajectory = control::make_hold(rt_.l_m_mm(), pose.phi_rad, pose.theta_rad, 3599.0);
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::ResetFault(grpc::CallbackServerContext* ctx, const pb::ResetFaultRequest* req,
                                                      pb::CommandResponse* resp) {
  if (req->reason().empty()) {
    auto* r = ctx->DefaultReactor();
    r->Finish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "reason: required (say what was checked)"));
    return r;
  }
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kReset;
  c->reason = req->reason();
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::RunTrajectory(grpc::CallbackServerContext* ctx,
                                                         const pb::RunTrajectoryRequest* req, pb::CommandResponse* resp) {
  // Validate and build before anything moves; a rejected request changes nothing.
  const double l_m = rt_.l_m_mm();
  std::unique_ptr<control::Trajectory> main;
  try {
    require(req->repeats() >= 0 && req->repeats() <= 100, "repeats", req->repeats(), "must be 0..100");
    switch (req->trajectory_case()) {
      case pb::RunTrajectoryRequest::kLemniscate: {
        control::LemniscateSpec s;
        const auto& m = req->lemniscate();
        if (m.period_s() != 0) s.period_s = m.period_s();
        if (m.half_width_mm() != 0) s.half_width_mm = m.half_width_mm();
        if (m.half_height_mm() != 0) s.half_height_mm = m.half_height_mm();
        main = control::make_lemniscate(l_m, s);
        break;
      }
      case pb::RunTrajectoryRequest::kStar: {
        control::StarSpec s;
        const auto& m = req->star();
        if (m.period_s() != 0) s.period_s = m.period_s();
        if (m.outer_radius_mm() != 0) s.outer_radius_mm = m.outer_radius_mm();
        if (m.inner_radius_mm() != 0) s.inner_radius_mm = m.inner_radius_mm();
        main = control::make_star(l_m, s);
        break;
      }
      case pb::RunTrajectoryRequest::kCircle:
        main = control::make_circle(l_m, {req->circle().period_s(), req->circle().radius_mm(), 0.0, 0.0});
        break;
      case pb::RunTrajectoryRequest::kHold:
        main = control::make_hold(l_m, req->hold().phi_rad(), req->hold().theta_rad(), req->hold().duration_s());
        break;
      case pb::RunTrajectoryRequest::kGoTo:
        main = control::make_goto(l_m, {}, {req->go_to().phi_rad(), req->go_to().theta_rad()},
                                  req->go_to().duration_s());  // the lead-in starts it where the arm is
        break;
      default:
        throw InvalidArgument("trajectory: not set (lemniscate, star, circle, hold or go_to)");
    }
  } catch (const InvalidArgument& e) {
    auto* r = ctx->DefaultReactor();
    r->Finish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, e.what()));
    return r;
  }
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kRun;
  try {
    // Start where the arm is: a smooth 2 s move to the trajectory's first point.
    c->trajectory = std::make_unique<control::Sequenced>(l_m, rt_.current_pose(), std::move(main), 2.0, 0.0,
                                                         std::max(1, req->repeats()));
    c->description = req->ShortDebugString();
  } catch (const InvalidArgument& e) {
    auto* r = ctx->DefaultReactor();
    r->Finish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, e.what()));
    return r;
  }
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::EStop(grpc::CallbackServerContext* ctx, const pb::EStopRequest*,
                                                 pb::CommandResponse* resp) {
  rt_.estop();  // never waits; lease or not
  resp->set_state(pb::SUPERVISOR_STATE_ESTOPPED);
  resp->set_message("e-stop: the amplifiers' enable line is down; reset with a reason to continue");
  auto* r = ctx->DefaultReactor();
  r->Finish(grpc::Status::OK);
  return r;
}

}  // namespace hasel::service
