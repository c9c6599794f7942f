// arm, disarm, estop, reset, cancel and calibrate: the lifecycle, each under the lease but
// estop, which any authenticated client may send, lease or not.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <thread>

#include "commands.h"
#include "number_option.h"

namespace hasel::cli {

namespace {

/// disarm and cancel: the rig ends disarmed, or in fault or e-stop when one latched meanwhile
/// (or was latched already: Disarm leaves a latched fault alone). Then it is not disarmed, and
/// the exit code says so, as for a run that ended in a fault.
int disarm_after(const Client& c, bool cancel_first) {
  Lease l(c);
  if (cancel_first) {
    pb::CancelRequest r;
    r.set_lease_id(l.id());
    const auto resp = c.call("Cancel", &pb::Shoulder::Stub::Cancel, r);
    std::printf("%s\n", state_name(resp.state()));
  }
  pb::DisarmRequest r;
  r.set_lease_id(l.id());
  c.call("Disarm", &pb::Shoulder::Stub::Disarm, r);
  const auto s = wait_state(c, {pb::SUPERVISOR_STATE_DISARMED, pb::SUPERVISOR_STATE_FAULT, pb::SUPERVISOR_STATE_ESTOPPED}, 30);
  std::printf("%s\n", state_name(s.state()));
  std::fflush(stdout);
  const bool disarmed = s.state() == pb::SUPERVISOR_STATE_DISARMED;
  if (!disarmed)
    std::fprintf(stderr, "shoulderctl: %s: the rig ended %s, not disarmed (latched %s%s%s); reset it once the cause "
                 "has cleared\n", cancel_first ? "cancel" : "disarm", state_name(s.state()), s.latched_fault().c_str(),
                 s.latched_fault_channel().empty() ? "" : " on ", s.latched_fault_channel().c_str());
  l.release();  // a refused or unanswered release is an error (arm), and its exit code wins
  return disarmed ? kFinished : kRunNotCompleted;
}

}  // namespace

CLI::App* add_arm(CLI::App& app, ArmOptions& opt) {
  auto* arm_cmd = app.add_subcommand("arm", "take the lease, arm and hold until Ctrl-C (or --for), then disarm");
  arm_cmd->add_option("--for", opt.for_s, "seconds to stay armed, in [0, 604800] (0: until Ctrl-C)")
      ->check(number_in(kHoldRange, "SECONDS"));
  return arm_cmd;
}

int cmd_arm(const Client& c, const ArmOptions& opt) {
  Lease l(c);
  arm(c, l);
  std::printf("armed; holding the lease%s\n", opt.for_s > 0 ? "" : " (Ctrl-C disarms and releases)");
  std::fflush(stdout);
  // for_s is finite and in [0, a week] (--for's check): the cast is defined.
  const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(static_cast<long>(opt.for_s * 1000));
  // The rig can leave Armed under us: a latched fault, anyone's e-stop. Holding the lease on for
  // the rest of --for (a week at most) then only kept others from resetting it, and the exit said
  // nothing. Look a few times a second; on a fault or e-stop, say so, release and exit 1.
  pb::RigState left;
  bool gone = false;
  auto next_look = std::chrono::steady_clock::now();
  while (!g_interrupted && (opt.for_s <= 0 || std::chrono::steady_clock::now() < until) && !l.lost()) {
    if (std::chrono::steady_clock::now() >= next_look) {
      left = c.state();
      const auto st = left.state();
      if (st == pb::SUPERVISOR_STATE_FAULT || st == pb::SUPERVISOR_STATE_ESTOPPED || st == pb::SUPERVISOR_STATE_DISARMED) {
        gone = true;
        break;
      }
      next_look = std::chrono::steady_clock::now() + std::chrono::milliseconds(200);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  if (l.lost()) throw RpcFailure{"Heartbeat", grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "the lease was lost")};
  if (gone) {
    std::fprintf(stderr, "shoulderctl: arm: the rig left armed: %s%s%s%s; releasing the lease\n", state_name(left.state()),
                 left.latched_fault() == "none" || left.latched_fault().empty() ? "" : " (latched ",
                 left.latched_fault() == "none" ? "" : left.latched_fault().c_str(),
                 left.latched_fault() == "none" || left.latched_fault().empty() ? "" : ")");
    l.release();
    return kRunNotCompleted;
  }
  std::printf("disarming\n");
  std::fflush(stdout);
  l.release();  // a refusal (a steal since the last beat) or no answer is an error, not "disarming"
  if (g_interrupted) return kInterrupted;
  return kFinished;
}

CLI::App* add_disarm(CLI::App& app) {
  return app.add_subcommand("disarm", "ramp down and disarm (needs the lease to be free)");
}

int cmd_disarm(const Client& c) { return disarm_after(c, false); }

CLI::App* add_estop(CLI::App& app, EStopOptions& opt) {
  auto* estop = app.add_subcommand("estop", "e-stop: any authenticated client, lease or not");
  estop->add_option("--reason", opt.reason, "goes into the log");
  return estop;
}

int cmd_estop(const Client& c, const EStopOptions& opt) {
  pb::EStopRequest r;
  r.set_reason(opt.reason.empty() ? "shoulderctl estop" : opt.reason);
  const auto resp = c.call("EStop", &pb::Shoulder::Stub::EStop, r);
  std::printf("%s: %s\n", state_name(resp.state()), resp.message().c_str());
  return kFinished;
}

CLI::App* add_reset(CLI::App& app, ResetOptions& opt) {
  auto* reset = app.add_subcommand("reset", "reset a latched fault or e-stop once its cause has cleared");
  reset->add_option("--reason", opt.reason, "what was checked")->required();
  return reset;
}

int cmd_reset(const Client& c, const ResetOptions& opt) {
  Lease l(c);
  pb::ResetFaultRequest r;
  r.set_lease_id(l.id());
  r.set_reason(opt.reason);
  const auto resp = c.call("ResetFault", &pb::Shoulder::Stub::ResetFault, r);
  std::printf("%s\n", state_name(resp.state()));
  std::fflush(stdout);
  l.release();
  return kFinished;
}

CLI::App* add_cancel(CLI::App& app) {
  return app.add_subcommand("cancel", "cancel a run (needs the lease to be free: use estop to stop another client)");
}

int cmd_cancel(const Client& c) { return disarm_after(c, true); }

CLI::App* add_calibrate(CLI::App& app, CalibrateOptions& opt) {
  auto* calibrate = app.add_subcommand("calibrate", "calibrate the live rig and load the estimator (progress bar)");
  calibrate->add_option("--duration-s", opt.duration_s, "rig seconds of calibration path")->capture_default_str();
  calibrate->add_option("--seed", opt.seed, "of the random waypoints")->capture_default_str();
  return calibrate;
}

int cmd_calibrate(const Client& c, const Options& o, const CalibrateOptions& opt) {
  Lease l(c);
  arm(c, l);
  grpc::ClientContext ctx;
  c.prepare(ctx, false);
  ActiveCall a(&ctx);
  pb::CalibrateRequest req;
  req.set_lease_id(l.id());
  req.set_duration_s(opt.duration_s);
  req.set_seed(opt.seed);
  auto r = c.stub().Calibrate(&ctx, req);
  pb::CalibrationProgress p, last;
  while (r->Read(&p)) {
    last = p;
    if (!o.json) {
      std::printf("%s%-8s %s %5.1f %%  %llu samples", isatty(1) ? "\r" : "", p.phase().c_str(), bar(p.fraction()).c_str(),
                  100 * p.fraction(), static_cast<unsigned long long>(p.samples()));
      if (!isatty(1)) std::printf("\n");
      std::fflush(stdout);
    }
  }
  const auto st = r->Finish();
  if (g_interrupted) {
    std::printf("\ninterrupted: calibration cancelled, nothing loaded\n");
    return kInterrupted;
  }
  if (o.json) std::cout << to_json(last) << "\n";
  else if (st.ok())
    std::printf("\nloaded: held-out RMSE phi %.3f deg, theta %.3f deg\n", last.test_rmse_phi_deg(), last.test_rmse_theta_deg());
  if (!st.ok()) throw RpcFailure{"Calibrate", st};
  std::fflush(stdout);
  l.release();
  return kFinished;
}

}  // namespace hasel::cli
