// The lease holder's commands (and EStop, for anyone): they go to the loop as Commands.
#include "grpc_common.h"

namespace hasel::service {

// ---- commands -----------------------------------------------------------------------------------

bool ShoulderService::arm_may_go() const {
  StateSample now;
  return rt_.arm_at_rest() && !(rt_.latest(now) && now.state == safety::SupervisorState::kStopping);
}

grpc::ServerUnaryReactor* ShoulderService::Arm(CallbackServerContext* ctx, const pb::ArmRequest* req,
                                               pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kArm;
  // Armed holds the rest pose, where the arm hangs at 0 V: arming never moves the arm.
  c->trajectory = control::make_hold(rt_.l_m_mm(), 0.0, 0.0, 3599.0);
  if (arm_may_go()) return command(ctx, req->lease_id(), std::move(c), resp);
  // A ramp-down is under way, or the arm still moves (it swings back to rest for ~1 s after one):
  // the Arm waits for both to end, up to kArmWaitForRest_s of rig time, off gRPC's threads; the
  // loop then judges it (and refuses it, saying why, if the arm still moves). Regressions (outside
  // tests): an Arm right after a Disarm was accepted while the arm swung, and a run sent at once
  // started 12-17 mm off its reference; an Arm sent during the ramp-down was refused or, when the
  // swing made it wait, accepted, by timing.
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
  auto* r = ctx->DefaultReactor();
  auto* held = c.release();
  const std::uint64_t disarms = disarms_.load();
  const bool posted = settle_.post([this, r, held, req, resp, ctx, disarms](bool cancelled) {
    std::unique_ptr<Command> cmd(held);
    if (cancelled) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    StateSample at;
    const double from_s = rt_.latest(at) ? at.t_s : 0.0;
    const auto wall_until = std::chrono::steady_clock::now() + std::chrono::seconds(10);  // a stalled loop
    while (!arm_may_go() && !ctx->IsCancelled() && !settle_.cancel_flag().load() && disarms_.load() == disarms &&
           std::chrono::steady_clock::now() < wall_until && (!rt_.latest(at) || at.t_s - from_s < kArmWaitForRest_s))
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    // Nobody is left to arm for: a shutdown (its ramp-down would follow an Arm sent now), a client
    // that gave up on its call, or a Disarm or e-stop sent since, the operator's later word.
    // Regression (an outside test): a Disarm sent during the wait was answered, and the rig then
    // armed, 2.4-2.6 kV on every muscle.
    if (settle_.cancel_flag().load())
      return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    if (ctx->IsCancelled())
      return r->Finish(grpc::Status(grpc::StatusCode::CANCELLED, "the client cancelled the Arm while it waited for the arm to hang still"));
    if (disarms_.load() != disarms)
      return r->Finish(grpc::Status(grpc::StatusCode::ABORTED,
                                    "a Disarm or an e-stop came while this Arm waited for the arm to hang still; not armed"));
    grpc::Status lost;  // the lease may have ended while it waited
    if (!may_command(ctx, req->lease_id(), Role::kOperator, lost)) return r->Finish(lost);
    submit(r, std::move(cmd), resp);
  });
  if (!posted) {
    delete held;
    r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "another Arm is waiting for the arm to hang still; retry"));
  }
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::Disarm(CallbackServerContext* ctx, const pb::DisarmRequest* req,
                                                  pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kDisarm;
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
  disarms_.fetch_add(1);  // an Arm waiting for the arm to hang still gives up (Arm)
  auto* r = ctx->DefaultReactor();
  submit(r, std::move(c), resp);
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::Cancel(CallbackServerContext* ctx, const pb::CancelRequest* req,
                                                  pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kCancel;
  const auto pose = rt_.current_pose();  // validated: inside the workspace
  c->trajectory = control::make_hold(rt_.l_m_mm(), pose.phi_rad, pose.theta_rad, 3599.0);
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::ResetFault(CallbackServerContext* ctx, const pb::ResetFaultRequest* req,
                                                      pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  if (req->reason().empty()) {
    grpc::Status denied;
    if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
    return done(ctx, invalid("reason: required (say what was checked)"));
  }
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kReset;
  c->reason = sanitize(req->reason(), 1024);  // into the safety log and the events
  return command(ctx, req->lease_id(), std::move(c), resp);
}

grpc::ServerUnaryReactor* ShoulderService::SetLimits(CallbackServerContext* ctx, const pb::SetLimitsRequest* req,
                                                     pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kAdmin, denied)) return done(ctx, denied);
  std::size_t ch = kNumChannels;
  for (std::size_t i = 0; i < kNumChannels; ++i)
    if (req->channel() == kChannelNames[i]) ch = i;
  if (ch == kNumChannels)
    return done(ctx, invalid(field_message("channel", req->channel(), "must be phi1, phi2, theta1 or theta2")));
  if (!(std::isfinite(req->limit_kv()) && req->limit_kv() > 0.0 && req->limit_kv() <= 5.5))
    return done(ctx, invalid(field_message("limit_kV", req->limit_kv(), "must be in (0, 5.5] kV (the compiled-in ceiling)")));
  if (!(std::isfinite(req->slew_kv_per_s()) && req->slew_kv_per_s() > 0.0 && req->slew_kv_per_s() <= 1000.0))
    return done(ctx, invalid(field_message("slew_kV_per_s", req->slew_kv_per_s(), "must be in (0, 1000] kV/s")));
  // What the channel's amplifier can do, as the backend drives it (the start-up check of the
  // daqmx config, now for SetLimits too; Supervisor::set_limits checks it again in the loop).
  // Regression (an outside test): a limit the AO range
  // cannot reach and a slew above the amplifier's own were accepted; GetInfo then claimed a
  // limit the channel never reached.
  {
    const auto amp = rt_.backend_info().amplifiers[ch];
    const double reach_kV = drivers::reach_kV(amp);
    const std::string who = std::string(kChannelNames[ch]) + "'s amplifier (" + amp.model + ")";
    if (req->limit_kv() > reach_kV)
      return done(ctx, invalid(field_message("limit_kV", req->limit_kv(),
                                             "above what " + who + " reaches: " + std::to_string(reach_kV) + " kV (gain " +
                                                 std::to_string(amp.gain_V_per_V) + " V/V x AO range " +
                                                 std::to_string(amp.input_range_V) + " V, ceiling " +
                                                 std::to_string(amp.output_ceiling_kV) + " kV)")));
    if (req->slew_kv_per_s() > amp.slew_rate_kV_per_s)
      return done(ctx, invalid(field_message("slew_kV_per_s", req->slew_kv_per_s(),
                                             "faster than " + who + " slews: " + std::to_string(amp.slew_rate_kV_per_s) +
                                                 " kV/s")));
  }
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kLimits;
  c->channel = ch;
  c->limits.limit_kV = req->limit_kv();
  c->limits.slew_kV_per_s = req->slew_kv_per_s();
  return command(ctx, req->lease_id(), std::move(c), resp, Role::kAdmin);
}

grpc::ServerUnaryReactor* ShoulderService::Configure(CallbackServerContext* ctx, const pb::ConfigureRequest* req,
                                                     pb::ConfigureResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
  // One Configure at a time, from here until its settings are in effect: each merges onto the
  // settings it reads here, so one that read them before another took effect would undo it.
  // Regression (the suite on a busy host): a Configure(kd) that slipped in between a
  // Configure(paper)'s read and its claim was answered kd 0.05, then undone to 0.02.
  auto claim = ConfigureClaim::try_take(configure_claimed_);
  if (!claim)
    return done(ctx, grpc::Status(grpc::StatusCode::ABORTED,
                                  "another Configure is being prepared or taking effect (the paper's model may be being "
                                  "fitted, about 0.6 s); retry once it is answered"));
  auto s = rt_.settings();
  const auto before = s;
  // Validate everything first; a rejected request changes nothing.
  if (!pb::Feedback_IsValid(req->feedback()))
    return done(ctx, invalid(field_message("feedback", req->feedback(), "unknown enum value")));
  if (!pb::Controller_IsValid(req->controller()))
    return done(ctx, invalid(field_message("controller", req->controller(), "unknown enum value")));
  if (req->feedback() == pb::FEEDBACK_MOCAP) s.feedback = rig::Feedback::kMocap;
  if (req->feedback() == pb::FEEDBACK_SELF_SENSING) s.feedback = rig::Feedback::kSelfSensing;
  if (req->controller() == pb::CONTROLLER_PAPER) s.controller = experiments::ControllerKind::kPaper;
  if (req->controller() == pb::CONTROLLER_FF_PI) s.controller = experiments::ControllerKind::kFfPi;
  auto gain = [&](const std::string& field, double v, double hi, const char* why = "") {
    require(std::isfinite(v) && v >= 0.0 && v <= hi, field, v, "must be in [0, " + format_number(hi) + "]" + why);
  };
  constexpr const char* kUnstable = ": beyond it no plausible rig held a run (docs/EXPERIMENTS.md, \"Gain limits\")";
  try {
    // Gains are proto3 `optional`: a field the request does not set stays as it is. "+ 0.0" makes
    // a -0 sent by a client the 0 it means (an outside test saw "kd -0" echoed back).
    if (req->has_ff_pi_gains()) {
      const auto& g = req->ff_pi_gains();
      if (g.has_kp_kv_per_mm()) gain("ff_pi_gains.kp_kV_per_mm", s.ff_pi.kp_kV_per_mm = g.kp_kv_per_mm() + 0.0, control::kFfPiMaxKp_kV_per_mm, kUnstable);
      if (g.has_ki_kv_per_mm_s()) gain("ff_pi_gains.ki_kV_per_mm_s", s.ff_pi.ki_kV_per_mm_s = g.ki_kv_per_mm_s() + 0.0, control::kFfPiMaxKi_kV_per_mm_s, kUnstable);
      if (g.has_lookahead_s()) gain("ff_pi_gains.lookahead_s", s.ff_pi.lookahead_s = g.lookahead_s() + 0.0, 0.5);
      if (g.has_kd_kv_s_per_mm()) gain("ff_pi_gains.kd_kV_s_per_mm", s.ff_pi.kd_kV_s_per_mm = g.kd_kv_s_per_mm() + 0.0, control::kFfPiMaxKd_kV_s_per_mm, kUnstable);
    }
    if (req->has_paper_gains()) {
      const auto& g = req->paper_gains();
      require(g.channel_size() == static_cast<int>(kNumChannels), "paper_gains.channel", g.channel_size(),
              "must have 4 entries (phi1, phi2, theta1, theta2)");
      for (int i = 0; i < g.channel_size(); ++i) {
        const std::string f = "paper_gains.channel[" + std::to_string(i) + "]";
        const auto& c = g.channel(i);
        auto& to = s.paper.gains[static_cast<std::size_t>(i)];
        if (c.has_kp_v_per_mm()) gain(f + ".kp_V_per_mm", to.kp_V_per_mm = c.kp_v_per_mm(), 100.0);
        if (c.has_ki_v_per_mm_tick()) gain(f + ".ki_V_per_mm_tick", to.ki_V_per_mm_tick = c.ki_v_per_mm_tick(), 10.0);
        if (c.has_kd_v_tick_per_mm()) gain(f + ".kd_V_tick_per_mm", to.kd_V_tick_per_mm = c.kd_v_tick_per_mm(), 1000.0);
      }
    }
    // The paper controller's gains follow Table II unless the request sets its own.
    if (req->has_table_ii_gains() && req->table_ii_gains() && req->has_paper_gains())
      throw InvalidArgument(field_message("table_ii_gains", "true",
                                          "contradicts paper_gains (set one: Table II's sets, or gains of your own)"));
    if (req->has_paper_gains()) s.paper_table_ii = false;
    if (req->has_table_ii_gains()) s.paper_table_ii = req->table_ii_gains();
    follow_table_ii(s);
  } catch (const InvalidArgument& e) {
    return done(ctx, invalid(e.what()));
  }
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kConfigure;
  c->settings = s;
  // A new controller whenever anything it depends on changed (the paper's low-pass and Table II
  // set follow the feedback); built here, swapped in by the loop, the old one freed back here.
  const bool rebuild = s.controller != before.controller || req->has_ff_pi_gains() || s.paper != before.paper ||
                       (s.controller == experiments::ControllerKind::kPaper && s.feedback != before.feedback);
  if (rebuild) c->controller = rt_.build_controller(s);
  auto* r = ctx->DefaultReactor();
  c->completion = std::make_unique<Completion>(r, nullptr, resp);
  static_cast<Completion*>(c->completion.get())->claim = std::move(claim);  // released once in effect
  const auto submit = [this, r](std::unique_ptr<Command> cmd) {
    Command* raw = cmd.release();
    if (!rt_.submit(raw)) {
      delete raw;  // and its completion
      r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "the command queue is full; retry"));
    }
  };
  // While running the loop refuses any Configure: answered at once, as before, not after a fit.
  StateSample now;
  using S = safety::SupervisorState;
  const bool running = rt_.latest(now) && (now.state == S::kArming || now.state == S::kRunning || now.state == S::kStopping);
  if (running || !rt_.needs_paper_model(s)) {
    submit(std::move(c));
    return r;
  }
  // The paper's controller on self-sensing estimates with the paper's model, which the simulated
  // rig fits on first use (its own mocap runs in virtual time, ~0.7 s): on the work queue, never
  // on a gRPC thread an e-stop or a heartbeat needs.
  // Until this Configure is answered, another is refused (the claim above): it would merge onto
  // the settings from before this one and undo it. Regression (an outside test): a Configure sent
  // during the fit was answered first, and the fitted one then took effect over it.
  auto* held = c.release();
  const bool posted = work_.post([this, r, held, submit](bool cancelled) {
    std::unique_ptr<Command> cmd(held);
    if (cancelled) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    try {
      cmd->paper_model = rt_.startup_paper_model();
    } catch (const Error& e) {
      return r->Finish(grpc::Status(grpc::StatusCode::INTERNAL, std::string("the paper's model: ") + e.what()));
    }
    submit(std::move(cmd));
  });
  if (!posted) {
    delete held;
    r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "too many requests being prepared; retry"));
  }
  return r;
}

grpc::ServerWriteReactor<pb::CalibrationProgress>* ShoulderService::Calibrate(CallbackServerContext* ctx,
                                                                              const pb::CalibrateRequest* req) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return new FinishedWriter<pb::CalibrationProgress>(bad);
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied))
    return new FinishedWriter<pb::CalibrationProgress>(denied);
  const double duration = req->duration_s() == 0.0 ? 120.0 : req->duration_s();
  const std::uint64_t seed = req->seed() == 0 ? 1 : req->seed();
  if (!(std::isfinite(duration) && duration >= 20.0 && duration <= 1200.0))
    return new FinishedWriter<pb::CalibrationProgress>(
        invalid(field_message("duration_s", duration, "must be in [20, 1200] s (0: 120)")));
  const auto before = rt_.calibration_progress().version;
  const auto start = rt_.start_calibration(duration, seed);
  if (!start.started()) {
    using R = CalibrationStart::Refusal;
    const auto code = start.refusal == R::kBusy        ? grpc::StatusCode::FAILED_PRECONDITION
                      : start.refusal == R::kQueueFull ? grpc::StatusCode::RESOURCE_EXHAUSTED
                                                       : grpc::StatusCode::INVALID_ARGUMENT;
    return new FinishedWriter<pb::CalibrationProgress>(grpc::Status(code, start.message));
  }
  auto* w = new CalibrationWriter(this, before);
  add_subscriber(w);
  return w;
}

grpc::ServerUnaryReactor* ShoulderService::EStop(CallbackServerContext* ctx, const pb::EStopRequest* req,
                                                 pb::CommandResponse* resp) {
  // An e-stop is never refused for its words: the reason is cut to its bound and escaped for the
  // log, after the outputs are down (found by an outside test: a 1025-byte reason left HV on).
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kObserver, denied);
  if (!id) return done(ctx, denied);
  StateSample before;
  const bool have = rt_.latest(before);
  rt_.estop();  // never waits; lease or not: the amplifiers are zeroed here
  disarms_.fetch_add(1);  // an Arm waiting for the arm to hang still gives up (Arm)
  rt_.post_event(EventKind::kEStop, "e-stop by '" + sanitize(id->name, 64) + "'" + (req->reason().empty() ? "" : ": " + sanitize(req->reason(), 1024)));
  resp->set_state(pb::SUPERVISOR_STATE_ESTOPPED);
  resp->set_message("e-stop: the amplifiers' enable line is down; reset with a reason to continue");
  // The supervisor latches the e-stop at its next tick. The answer waits for it (the fan-out
  // thread finishes it once a later tick shows EStopped), so a call made after EStop returns
  // -- a ResetFault, an Arm -- sees the e-stop. If the loop does not tick (stopped), the answer
  // goes after kEStopAnswerTimeout anyway: the outputs are already zero.
  auto* r = ctx->DefaultReactor();
  {
    std::lock_guard<std::mutex> lock(estop_mu_);
    if (estops_.size() < kMaxPendingEStops) {
      estops_.push_back({r, have ? before.sequence : 0, std::chrono::steady_clock::now() + kEStopAnswerTimeout});
      return r;
    }
  }
  r->Finish(grpc::Status::OK);  // a flood of e-stops: the flag is set all the same
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::InjectFault(CallbackServerContext* ctx, const pb::InjectFaultRequest* req,
                                                       pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
  if (!rt_.fault_injection())
    return done(ctx, grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                  "InjectFault: fault injection exists only on the simulated rig (backend " +
                                      rt_.backend_info().name + "); the hardware's faults are real"));
  auto c = std::make_unique<Command>();
  c->kind = CommandKind::kInjectFault;
  c->clear_faults = req->clear();
  try {
    c->script = drivers::sim::FaultScript::parse(req->script());
  } catch (const InvalidArgument& e) {
    return done(ctx, invalid(std::string("script: ") + e.what()));
  }
  if (c->script.events.size() > 32)
    return done(ctx, invalid(field_message("script", std::to_string(c->script.events.size()) + " events", "at most 32")));
  StateSample now;
  rt_.latest(now);
  for (auto& e : c->script.events) {
    if (e.at_tick) return done(ctx, invalid("script: 'tick N' lines are not accepted here; use 't SECONDS' (from now)"));
    e.at_s += now.t_s;  // from now, in rig time
  }
  c->fired.assign(c->script.events.size(), false);
  rt_.post_event(EventKind::kInject, "fault script injected: " + sanitize(req->script(), 1024));
  return command(ctx, req->lease_id(), std::move(c), resp);
}

}  // namespace hasel::service
