// Teleop: live setpoints from the lease holder (issue 14, item 1; docs/SERVICE.md "Teleoperation").
//
// One bidirectional stream is one session:
//  - its first message names the lease; the session is then a run, submitted to the loop like any
//    other, whose trajectory is a control::LiveTrajectory reading a SetpointMailbox;
//  - every later setpoint is validated here, on gRPC's thread, and only a valid one is put in the
//    mailbox (a lock-free word the loop reads each tick): a bad one is answered on the stream and
//    never reaches the loop;
//  - the fan-out thread polls the stream like any subscriber and writes feedback: the newest tick,
//    the counts, whether the arm holds, and the latest refusal;
//  - the stream ending for any reason while its run still runs ramps the rig down, as the dead-man.
#include <deque>
#include <numbers>

#include "grpc_common.h"
#include "hasel/control/setpoint_follower.h"

namespace hasel::service {

using TeleopReactor = grpc::ServerBidiReactor<pb::TeleopRequest, pb::TeleopFeedback>;

class TeleopStream final : public TeleopReactor, public Subscriber {
 public:
  TeleopStream(ShoulderService* svc, grpc::CallbackServerContext* ctx) : svc_(svc), ctx_(ctx) {
    self_ = std::shared_ptr<TeleopStream>(this);
    StartRead(&in_);
  }

  void OnReadDone(bool ok) override {
    bool subscribe = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!ok) {  // the client ended its side, or went away
        // gRPC ends the read alike when the client half-closes and when a message does not parse
        // (a raw method, as StreamState's, would tell them apart, but a bidirectional method's raw
        // and typed handlers cannot both be declared on the generated service).
        end_session_locked("the teleop stream ended (the client closed it, or sent a message that does not parse)");
        return finish_locked(grpc::Status::OK);
      }
      if (finished_ || finish_after_write_) return;
      ++messages_;
      if (messages_ == 1) subscribe = first_locked();
      else later_locked();
      if (!finished_ && !finish_after_write_) StartRead(&in_);
    }
    // Outside mu_: a full subscriber list finishes this stream through finish(), which takes it.
    if (subscribe) svc_->add_subscriber(this);
  }

  void OnWriteDone(bool ok) override {
    std::lock_guard<std::mutex> lock(mu_);
    in_flight_ = false;
    if (!ok) {
      end_session_locked("the teleop stream's client stopped reading");
      return finish_locked(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
    }
    if (finish_after_write_) finish_locked(final_);
  }

  void OnCancel() override {
    std::lock_guard<std::mutex> lock(mu_);
    end_session_locked("the teleop stream was cancelled (its client is gone)");
    finish_locked(grpc::Status::CANCELLED);
  }

  void OnDone() override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      done_ = true;
    }
    svc_->unregister(this);
    self_.reset();  // freed here, or by the session's command once the loop has answered it
  }

  void finish(const grpc::Status& st) override {  // shutdown, or the subscriber list was full
    std::lock_guard<std::mutex> lock(mu_);
    end_session_locked("the teleop stream was ended by shoulderd: " + st.error_message());
    finish_locked(st);
  }

  void poll(const FanoutFrame& f) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (done_ || finished_ || !answered_) return;
    // Has the session's run ended? Its last tick carries the end marker; a later tick of another
    // run (or none) says the same.
    const StateSample* newest = nullptr;
    bool due = !refusals_.empty();
    if (f.new_states != nullptr)
      for (const auto& s : *f.new_states) {
        newest = &s;
        if (s.run == run_number_) seen_run_ = true;
        if (seen_run_ && (s.run != run_number_ || s.run_end != 0)) ended_ = true;
        if (!have_sent_ || s.sequence >= last_sent_ + every_) due = true;
      }
    if (newest == nullptr || in_flight_ || finish_after_write_) return;
    if (!due && !ended_) return;
    write_feedback_locked(*newest);
    if (ended_) {
      const bool held = newest->state == S::kArmed;  // Cancel, or the session's duration ran out
      finish_after_write_ = true;
      final_ = held ? grpc::Status::OK
                    : grpc::Status(grpc::StatusCode::ABORTED,
                                   std::string("teleop: the session ended: the rig is ") +
                                       std::string(safety::to_string(newest->state)) +
                                       (newest->latched != safety::FaultCode::kNone
                                            ? std::string(" (latched ") + std::string(safety::to_string(newest->latched)) + ")"
                                            : std::string()));
    }
  }

 private:
  using S = safety::SupervisorState;

  // ---- the first message: the session -----------------------------------------------------------
  /// True when the session's run was submitted (the stream then joins the fan-out).
  bool first_locked() {
    if (auto bad = check_request_strings(in_); !bad.ok()) return fail_locked(bad);
    grpc::Status denied;
    if (!svc_->may_command(ctx_, in_.lease_id(), Role::kOperator, denied)) return fail_locked(denied);
    lease_id_ = in_.lease_id();
    auto& rt = svc_->runtime();
    const auto& cfg = rt.config();
    const double loop_hz = 1.0 / cfg.protocol.loop.tick_s;
    const double hold = in_.hold_after_s() == 0.0 ? cfg.teleop.hold_after_s : in_.hold_after_s();
    if (!(std::isfinite(hold) && hold >= 0.02 && hold <= 10.0))
      return fail_locked(invalid(field_message("hold_after_s", in_.hold_after_s(), "must be in [0.02, 10] s (0: the config's)")));
    const double rate = in_.state_rate_hz() == 0.0 ? 50.0 : in_.state_rate_hz();
    if (!(std::isfinite(rate) && rate >= 0.1 && rate <= loop_hz))
      return fail_locked(invalid(field_message("state_rate_Hz", in_.state_rate_hz(),
                                                 "must be in [0.1, " + std::to_string(loop_hz) + "] Hz (0: 50)")));
    every_ = static_cast<std::uint64_t>(std::max(1.0, std::round(loop_hz / rate)));
    // Where the setpoints may go: the workspace cone, and on self-sensing the estimator's
    // calibrated region (beyond it the estimate extrapolates; the loop refuses a run there too).
    cone_deg_ = control::kWorkspaceConeRad * 180.0 / std::numbers::pi;
    self_sensing_ = rt.settings().feedback == rig::Feedback::kSelfSensing;
    if (self_sensing_)
      cone_deg_ = std::min(cone_deg_, rt.estimator_metrics().covered_cone_deg + estimation::kCalibratedRegionMargin_deg);
    const auto& ml = cfg.motion_limits;
    const control::SetpointLimits lim{ml.max_speed_mm_per_s, ml.max_accel_mm_per_s2, cfg.teleop.max_jerk_mm_per_s3,
                                      cone_deg_ * std::numbers::pi / 180.0};
    mailbox_ = std::make_shared<control::SetpointMailbox>();
    auto c = std::make_unique<Command>();
    c->kind = CommandKind::kRun;
    try {
      c->trajectory = std::make_unique<control::LiveTrajectory>(rt.l_m_mm(), cfg.protocol.loop.tick_s, lim, rt.current_pose(),
                                                                ml.max_duration_s, hold, mailbox_);
    } catch (const InvalidArgument& e) {
      return fail_locked(invalid(e.what()));
    }
    c->max_angle_deg = cone_deg_;  // the loop's region check: the filter never goes further
    c->duration_s = ml.max_duration_s;
    {  // as a run's (grpc_trajectories.cpp): its name, then its parameters (ListRuns, meta.json)
      std::ostringstream d;
      d << "teleop hold_after_s=" << hold;
      c->description = d.str();
    }
    if (in_.setpoint_case() != pb::TeleopRequest::SETPOINT_NOT_SET) setpoint_locked();  // before the run starts
    auto cmp = std::make_unique<Completion>(nullptr, nullptr);
    cmp->on_answer = [keep = self_](const Command& cmd, const std::string& run_id, const std::string& record_error) {
      keep->answered(cmd, run_id, record_error);
    };
    c->completion = std::move(cmp);
    Command* raw = c.release();
    if (!rt.submit(raw)) {
      delete raw;
      return fail_locked(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "the command queue is full; retry"));
    }
    submitted_ = true;
    return true;
  }

  bool fail_locked(const grpc::Status& st) {
    finish_locked(st);
    return false;
  }

  /// The fan-out thread, once the loop has run the session's command.
  void answered(const Command& c, const std::string& run_id, const std::string& record_error) {
    std::lock_guard<std::mutex> lock(mu_);
    auto& rt = svc_->runtime();
    if (c.ok() && record_error.empty()) {
      run_number_ = c.run_number;
      run_id_ = run_id;
      started_ = true;
      rt.post_event(EventKind::kTeleop, "session started (run " + run_id + ")");
      // The client went away before the loop started the run: it ramps down at once.
      if (client_gone_) ramp_down_locked(gone_why_, true);
    }
    if (done_ || finished_) return;
    answered_ = true;
    if (!record_error.empty())
      return finish_locked(grpc::Status(grpc::StatusCode::INTERNAL, "recording failed: " + record_error +
                                                                        "; the session is stopped and the rig ramps down"));
    if (!c.ok()) return finish_locked(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, std::string(c.message_view())));
  }

  // ---- every later message: a setpoint ----------------------------------------------------------
  void later_locked() {
    const std::string at = "setpoint " + std::to_string(messages_) + ": ";
    if (auto bad = check_request_strings(in_); !bad.ok()) return refuse_locked(at + bad.error_message());
    if (!in_.lease_id().empty() && in_.lease_id() != lease_id_)
      return refuse_locked(at + "lease_id: a later message may leave it empty or repeat the session's, not name another");
    if (in_.hold_after_s() != 0.0 || in_.state_rate_hz() != 0.0)
      return refuse_locked(at + "hold_after_s, state_rate_Hz: set them in the first message only");
    // The lease still ours, or the stream ends here and this setpoint never reaches the loop. A
    // steal takes the rig over as it is (the run goes on, holding once the setpoints stop, for the
    // new holder to Cancel); an expired lease has ramped the rig down already.
    grpc::Status denied;
    if (!svc_->may_command(ctx_, lease_id_, Role::kOperator, denied)) {
      lease_lost_ = true;
      svc_->runtime().post_event(EventKind::kTeleop, "a setpoint from a client that lost the lease ended its stream: " +
                                                         denied.error_message());
      return finish_locked(denied);
    }
    if (in_.setpoint_case() != pb::TeleopRequest::SETPOINT_NOT_SET) setpoint_locked();
  }

  /// Validates in_'s setpoint; a valid one goes to the loop, a bad one is answered.
  void setpoint_locked() {
    const double l_m = svc_->runtime().l_m_mm();
    const auto& ml = svc_->runtime().config().motion_limits;
    const std::string at = "setpoint " + std::to_string(messages_);
    EulerAngles e{};
    if (in_.has_joint()) {
      const auto& j = in_.joint();
      if (!std::isfinite(j.phi_rad())) return refuse_locked(field_message(at + ": joint.phi_rad", j.phi_rad(), "must be finite"));
      if (!std::isfinite(j.theta_rad()))
        return refuse_locked(field_message(at + ": joint.theta_rad", j.theta_rad(), "must be finite"));
      // Joint angles, not turns: the cone check below sees cos(phi) cos(theta), which repeats
      // every turn, and 1e8 rad passed it as some angle inside the cone (an outside test).
      for (const auto& [name, v] : {std::pair{": joint.phi_rad", j.phi_rad()}, std::pair{": joint.theta_rad", j.theta_rad()}})
        if (std::abs(v) > std::numbers::pi / 2.0)
          return refuse_locked(field_message(at + name, v, "must be within +-pi/2 rad (a joint angle, not a number of turns)"));
      e = {j.phi_rad(), j.theta_rad()};
    } else {
      const auto& t = in_.task();
      const Eigen::Vector3d x(t.x_mm(), t.y_mm(), t.z_mm());
      if (!x.allFinite()) {
        std::ostringstream v;
        v << "(" << t.x_mm() << ", " << t.y_mm() << ", " << t.z_mm() << ")";
        return refuse_locked(field_message(at + ": task", v.str(), "must be finite"));
      }
      const double off = std::abs(x.norm() - l_m);
      if (off > ml.sphere_tolerance_mm)
        return refuse_locked(field_message(at + ": task", fmt::format("{:.2f} mm off the sphere", off),
                                           fmt::format("must lie on the sphere of radius l_m = {:.1f} mm (tolerance {:.2f} mm)",
                                                       l_m, ml.sphere_tolerance_mm)));
      e = euler_from_tip(x);
    }
    const double angle_deg = control::workspace_angle_rad(e.phi_rad, e.theta_rad) * 180.0 / std::numbers::pi;
    if (!(angle_deg <= cone_deg_))
      return refuse_locked(field_message(
          at + (in_.has_joint() ? ": joint" : ": task"), fmt::format("{:.2f} deg from rest", angle_deg),
          self_sensing_ && cone_deg_ < control::kWorkspaceConeRad * 180.0 / std::numbers::pi - 1e-9
              ? fmt::format("outside the estimator's calibrated region ({:.2f} deg) on self-sensing feedback", cone_deg_)
              : fmt::format("outside the {:.0f} deg workspace cone", cone_deg_)));
    mailbox_->put(e.phi_rad, e.theta_rad, std::chrono::steady_clock::now());
    ++received_;
  }

  void refuse_locked(const std::string& why) {
    ++refused_;
    // Every refusal goes in the next feedback message, which is due at once. Bounded: a client
    // refused more than this between two messages loses the oldest reasons (the count says how
    // many). An outside test lost reasons above ~200 refusals/s when each message carried one.
    if (refusals_.size() == kMaxPendingRefusals) refusals_.pop_front();
    refusals_.emplace_back(messages_, why);
  }

  // ---- ending --------------------------------------------------------------------------------------
  /// The stream is ending: a session whose run still runs ramps down, as the dead-man does.
  void end_session_locked(const std::string& why) {
    if (!submitted_ || client_gone_ || lease_lost_) return;
    // An admin stole the lease: the rig is the new holder's now, as the steal found it, and this
    // stream's end is no reason to ramp it down. (An outside test: closing the robbed stream
    // latched deadman on the new holder's rig.)
    if (!svc_->lease_is(lease_id_)) {
      lease_lost_ = true;
      return;
    }
    client_gone_ = true;
    gone_why_ = why;
    if (started_) ramp_down_locked(why, false);
  }

  /// `now`: the run was accepted this moment (its first ticks may not be published yet);
  /// otherwise only while the newest tick is still this session's run (never another's).
  void ramp_down_locked(const std::string& why, bool now_started) {
    auto& rt = svc_->runtime();
    StateSample now;
    if (ended_) return;
    if (!now_started && (!rt.latest(now) || now.run != run_number_ || now.state != S::kRunning)) return;
    // Cancelled: the loop is braking the session to rest and ends it then; a client that closes
    // its stream right after the Cancel's answer has nothing left to ramp down. (Regression, the
    // suite on a busy host: jog's close raced the end of the braking and latched deadman.)
    if (mailbox_ && mailbox_->stopping.load(std::memory_order_acquire)) return;
    rt.deadman_expired();
    rt.post_event(EventKind::kTeleop, why + "; ramping down");
    spdlog::warn("teleop: {}; ramping down", why);
  }

  void write_feedback_locked(const StateSample& s) {
    out_.Clear();
    to_proto(s, *out_.mutable_state());
    out_.set_started(started_);
    out_.set_run_id(run_id_);
    out_.set_setpoints_accepted(received_);
    out_.set_setpoints_refused(refused_);
    if (mailbox_) {
      out_.set_setpoints_used(mailbox_->used.load(std::memory_order_relaxed));
      out_.set_holding(mailbox_->holding.load(std::memory_order_relaxed));
      const auto ns = mailbox_->last_latency_ns.load(std::memory_order_relaxed);
      out_.set_setpoint_to_tick_s(ns >= 0 ? static_cast<double>(ns) * 1e-9 : 0.0);
    }
    for (const auto& [index, reason] : refusals_) {
      auto* r = out_.add_refusals();
      r->set_index(index);
      r->set_reason(reason);
    }
    refusals_.clear();
    have_sent_ = true;
    last_sent_ = s.sequence;
    in_flight_ = true;
    StartWrite(&out_);
  }

  void finish_locked(const grpc::Status& st) {
    if (finished_) return;
    if (in_flight_) {
      finish_after_write_ = true;
      final_ = st;
      return;
    }
    finished_ = true;
    Finish(st);
  }

  ShoulderService* svc_;
  grpc::CallbackServerContext* ctx_;
  std::shared_ptr<TeleopStream> self_;
  std::mutex mu_;
  pb::TeleopRequest in_;
  pb::TeleopFeedback out_;
  std::string lease_id_, run_id_, gone_why_;
  static constexpr std::size_t kMaxPendingRefusals = 64;
  std::deque<std::pair<std::uint64_t, std::string>> refusals_;
  std::shared_ptr<control::SetpointMailbox> mailbox_;
  double cone_deg_ = 0.0;
  bool self_sensing_ = false;
  std::uint64_t messages_ = 0, received_ = 0, refused_ = 0;
  std::uint64_t every_ = 4, last_sent_ = 0;
  std::uint32_t run_number_ = 0;
  bool submitted_ = false, answered_ = false, started_ = false, seen_run_ = false, ended_ = false;
  bool client_gone_ = false, have_sent_ = false, lease_lost_ = false;
  bool done_ = false, finished_ = false, in_flight_ = false, finish_after_write_ = false;
  grpc::Status final_;
};

TeleopReactor* ShoulderService::Teleop(CallbackServerContext* ctx) {
  // Authorization waits for the first message (it names the lease); the stream exists from here.
  return new TeleopStream(this, ctx);
}

}  // namespace hasel::service
