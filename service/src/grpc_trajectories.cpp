// RunTrajectory's request validation: a trajectory built and checked against the motion limits.
#include "grpc_common.h"

namespace hasel::service {

// ---- trajectories -------------------------------------------------------------------------------

std::unique_ptr<control::Sequenced> ShoulderService::build_trajectory(const pb::RunTrajectoryRequest& req,
                                                                      control::MotionSummary& summary,
                                                                      std::string& description) const {
  const double l_m = rt_.l_m_mm();
  // The run's name and the parameters it ran with, defaults filled in (ListRuns, meta.json).
  const auto describe = [&description](const char* name, std::initializer_list<std::pair<const char*, double>> params) {
    std::ostringstream d;
    d << name;
    for (const auto& [k, v] : params) d << ' ' << k << '=' << v;
    description = d.str();
  };
  const auto& lim = rt_.config().motion_limits;
  require(req.repeats() >= 0 && req.repeats() <= 100, "repeats", req.repeats(), "must be 0..100");
  std::unique_ptr<control::Trajectory> main;
  switch (req.trajectory_case()) {
    case pb::RunTrajectoryRequest::kLemniscate: {
      control::LemniscateSpec s;
      const auto& m = req.lemniscate();
      if (m.period_s() != 0) s.period_s = m.period_s();
      if (m.half_width_mm() != 0) s.half_width_mm = m.half_width_mm();
      if (m.half_height_mm() != 0) s.half_height_mm = m.half_height_mm();
      describe("lemniscate", {{"period_s", s.period_s}, {"half_width_mm", s.half_width_mm}, {"half_height_mm", s.half_height_mm}});
      main = control::make_lemniscate(l_m, s);
      break;
    }
    case pb::RunTrajectoryRequest::kStar: {
      control::StarSpec s;
      const auto& m = req.star();
      if (m.period_s() != 0) s.period_s = m.period_s();
      if (m.outer_radius_mm() != 0) s.outer_radius_mm = m.outer_radius_mm();
      if (m.inner_radius_mm() != 0) s.inner_radius_mm = m.inner_radius_mm();
      describe("star", {{"period_s", s.period_s}, {"outer_radius_mm", s.outer_radius_mm}, {"inner_radius_mm", s.inner_radius_mm}});
      main = control::make_star(l_m, s);
      break;
    }
    case pb::RunTrajectoryRequest::kCircle:
      describe("circle", {{"period_s", req.circle().period_s()}, {"radius_mm", req.circle().radius_mm()}});
      main = control::make_circle(l_m, {req.circle().period_s(), req.circle().radius_mm(), 0.0, 0.0});
      break;
    case pb::RunTrajectoryRequest::kHold:
      describe("hold", {{"phi_rad", req.hold().phi_rad()}, {"theta_rad", req.hold().theta_rad()}, {"duration_s", req.hold().duration_s()}});
      main = control::make_hold(l_m, req.hold().phi_rad(), req.hold().theta_rad(), req.hold().duration_s());
      break;
    case pb::RunTrajectoryRequest::kGoTo:
      describe("go_to", {{"phi_rad", req.go_to().phi_rad()}, {"theta_rad", req.go_to().theta_rad()}, {"duration_s", req.go_to().duration_s()}});
      main = control::make_goto(l_m, {}, {req.go_to().phi_rad(), req.go_to().theta_rad()},
                                req.go_to().duration_s());  // the lead-in starts it where the arm is
      break;
    case pb::RunTrajectoryRequest::kWaypoints: {
      const auto& w = req.waypoints();
      const bool joint = w.joint_size() > 0, task = w.task_size() > 0;
      require(joint != task, "waypoints", std::to_string(w.joint_size()) + " joint, " + std::to_string(w.task_size()) + " task",
              "give exactly one of joint or task");
      const std::size_t n = static_cast<std::size_t>(joint ? w.joint_size() : w.task_size());
      description = std::string("waypoints ") + (joint ? "joint" : "task") + " points=" + std::to_string(n);
      require(n <= lim.max_points, joint ? "waypoints.joint" : "waypoints.task", n,
              "too many points (max_points " + std::to_string(lim.max_points) + ")");
      std::vector<control::Waypoint> pts;
      pts.reserve(n);
      for (std::size_t i = 0; i < n; ++i) {
        if (joint) {
          const auto& p = w.joint(static_cast<int>(i));
          pts.push_back({p.t_s(), p.phi_rad(), p.theta_rad()});
          continue;
        }
        const auto& p = w.task(static_cast<int>(i));
        const std::string f = "waypoints.task[" + std::to_string(i) + "]";
        const Eigen::Vector3d x(p.x_mm(), p.y_mm(), p.z_mm());
        if (!x.allFinite()) {
          std::ostringstream v;
          v << "(" << p.x_mm() << ", " << p.y_mm() << ", " << p.z_mm() << ")";
          throw InvalidArgument(field_message(f, v.str(), "must be finite"));
        }
        const double off = std::abs(x.norm() - l_m);
        require(off <= lim.sphere_tolerance_mm, f, std::to_string(off) + " mm off the sphere",
                "must lie on the sphere of radius l_m = " + std::to_string(l_m) + " mm (tolerance " +
                    std::to_string(lim.sphere_tolerance_mm) + " mm)");
        // The cone around the rest pose (0, 0, -l_m).
        const double angle = std::acos(std::clamp(-x.z() / x.norm(), -1.0, 1.0));
        require(angle <= control::kWorkspaceConeRad, f, std::to_string(angle * 180.0 / std::numbers::pi) + " deg from rest",
                "outside the 45 deg workspace cone");
        const auto e = euler_from_tip(x);
        pts.push_back({p.t_s(), e.phi_rad, e.theta_rad});
      }
      try {
        main = control::make_waypoints(l_m, pts);
      } catch (const InvalidArgument& e) {
        // make_waypoints names "waypoints[i]"; say which list.
        std::string m = e.what();
        const auto at = m.find("waypoints[");
        if (at != std::string::npos) m.insert(at + 9, joint ? ".joint" : ".task");
        throw InvalidArgument(m);
      }
      break;
    }
    default:
      if (req.trajectory_case() == pb::RunTrajectoryRequest::TRAJECTORY_NOT_SET)
        throw InvalidArgument("trajectory: not set (lemniscate, star, circle, hold, go_to or waypoints)");
      throw InvalidArgument("trajectory: unknown kind " + std::to_string(static_cast<int>(req.trajectory_case())));
  }
  // Start where the arm is: a smooth minimum-jerk move to the trajectory's first point, long
  // enough to respect the speed limit (its peak speed is 1.875 distance / duration) with margin.
  const auto from = rt_.current_pose();
  const auto start = main->sample(0.0);
  const Eigen::Vector3d p_from = tip_position_mm(rotation_from_euler(from.phi_rad, from.theta_rad), l_m);
  const double dist = (start.p_mm - p_from).norm();
  for (const auto& [field, v] : {std::pair{"lead_in_s", req.lead_in_s()}, std::pair{"settle_s", req.settle_s()}})
    require(std::isfinite(v) && v >= 0.0 && v <= 60.0, field, v, "must be in [0, 60] s");
  const double lead_in_s =
      std::max(req.lead_in_s() > 0.0 ? req.lead_in_s() : 2.0, 1.875 * dist / (0.5 * lim.max_speed_mm_per_s));
  auto seq = std::make_unique<control::Sequenced>(l_m, from, std::move(main), lead_in_s, req.settle_s(),
                                                  std::max(1, req.repeats()));
  control::check_motion_limits(*seq, lim, rt_.config().protocol.loop.tick_s, "trajectory", &work_.cancel_flag(), &summary);
  std::ostringstream d;
  d << ", repeats=" << std::max(1, req.repeats()) << " lead_in_s=" << lead_in_s << " settle_s=" << req.settle_s();
  description += d.str();
  return seq;
}

grpc::ServerUnaryReactor* ShoulderService::RunTrajectory(CallbackServerContext* ctx, const pb::RunTrajectoryRequest* req,
                                                         pb::CommandResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  if (!may_command(ctx, req->lease_id(), Role::kOperator, denied)) return done(ctx, denied);
  // Validate and build before anything moves; a rejected request changes nothing. On the worker:
  // 100 000 waypoints over an hour are ~10^6 samples to check, which must not hold a gRPC thread
  // that a heartbeat needs. req and resp stay valid until r finishes.
  auto* r = ctx->DefaultReactor();
  const bool posted = work_.post([this, ctx, req, resp, r](bool cancelled) {
    if (cancelled) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    auto c = std::make_unique<Command>();
    c->kind = CommandKind::kRun;
    try {
      control::MotionSummary summary;
      auto seq = build_trajectory(*req, summary, c->description);
      c->max_angle_deg = summary.max_angle_rad * 180.0 / std::numbers::pi;
      c->max_angle_at_s = summary.max_angle_at_s;
      c->lead_in_s = seq->main_start_s();
      c->last_period_from_s = seq->measured_start_s();
      c->duration_s = seq->duration_s();
      c->trajectory = std::move(seq);
    } catch (const InvalidArgument& e) {
      if (work_.cancel_flag().load()) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
      return r->Finish(invalid(e.what()));
    }
    // The paper's controller on Table II: the set for this run's shape and the feedback, built
    // here (off the loop) when it is not the one in effect; the loop swaps it in with the run.
    std::uint64_t version = 0;
    auto s = rt_.settings(version);
    if (s.controller == experiments::ControllerKind::kPaper && s.paper_table_ii) {
      s.paper_shape = req->trajectory_case() == pb::RunTrajectoryRequest::kStar ? PaperShape::kStar : PaperShape::kLemniscate;
      const auto before = s.paper;
      follow_table_ii(s);
      if (s.paper != before) {
        c->controller = rt_.build_controller(s);
        c->settings = s;
        c->settings_version = version;
      }
    }
    // The lease may have changed hands while this was validated.
    grpc::Status denied_now;
    if (!may_command(ctx, req->lease_id(), Role::kOperator, denied_now)) return r->Finish(denied_now);
    submit(r, std::move(c), resp);
  });
  if (!posted)
    r->Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                           "trajectory: " + std::to_string(kMaxPendingValidations) +
                               " requests are already being validated; retry"));
  return r;
}

}  // namespace hasel::service
