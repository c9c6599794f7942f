// shoulderctl: the hasel-shoulder rig from the command line (docs/CLI.md).
//
// Read commands (info, status, watch, stream, faults, runs, config get) need only an observer
// token. Commands that move the rig take the lease for as long as they run, heartbeat it, and
// on leaving (normally, on an error, or on Ctrl-C) cancel, disarm and release it: a shell script
// never leaves the rig energized by accident.
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <charconv>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>
#include <unistd.h>

#include "cli_common.h"
#include "commands.h"
#include "hasel/common/signals.h"
#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

using namespace hasel::cli;  // this file is the CLI's main()
using json = nlohmann::ordered_json;

namespace {

pb::RunSummary find_run(const Client& c, const std::string& id) {
  for (int i = 0; i < 200; ++i) {
    const auto runs = c.call("ListRuns", &pb::Shoulder::Stub::ListRuns, pb::ListRunsRequest());
    for (const auto& r : runs.runs())
      if (r.run_id() == id && r.status() != "running") return r;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  pb::RunSummary r;
  r.set_run_id(id);
  r.set_status("running");
  return r;
}

std::vector<std::pair<std::string, std::vector<double>>> read_csv(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("--file: cannot read '" + path + "'");
  std::string line;
  std::getline(f, line);
  std::vector<std::pair<std::string, std::vector<double>>> cols;
  std::stringstream hs(line);
  for (std::string h; std::getline(hs, h, ',');) {
    while (!h.empty() && (h.back() == '\r' || h.back() == ' ')) h.pop_back();
    cols.push_back({h, {}});
  }
  int row = 1;
  while (std::getline(f, line)) {
    ++row;
    if (line.empty()) continue;
    std::stringstream ls(line);
    std::size_t i = 0;
    for (std::string v; std::getline(ls, v, ','); ++i) {
      if (i >= cols.size()) throw std::runtime_error(path + ":" + std::to_string(row) + ": more values than header columns");
      // The whole cell, a finite decimal: strtod took 'nan', 'inf', '0x10' and '1.5abc'.
      std::string_view cell(v);
      while (!cell.empty() && (cell.front() == ' ' || cell.front() == '\t')) cell.remove_prefix(1);
      while (!cell.empty() && (cell.back() == ' ' || cell.back() == '\t' || cell.back() == '\r')) cell.remove_suffix(1);
      double d = 0.0;
      const auto [end, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), d, std::chars_format::general);
      if (cell.empty() || ec != std::errc() || end != cell.data() + cell.size() || !std::isfinite(d))
        throw std::runtime_error(path + ":" + std::to_string(row) + ": " + cols[i].first + " = '" + v +
                                 "' is not a number (a finite decimal, e.g. 0.25 or -1e-3)");
      cols[i].second.push_back(d);
    }
    if (i != cols.size()) throw std::runtime_error(path + ":" + std::to_string(row) + ": " + std::to_string(i) +
                                                   " values, header has " + std::to_string(cols.size()));
  }
  return cols;
}

}  // namespace

int main(int argc, char** argv) {
  // Ctrl-C and SIGTERM: a watcher thread cancels the blocking call; commands then clean up.
  sigset_t sigs = hasel::block_termination_signals();
  std::thread([sigs]() mutable {
    int sig = 0;
    sigwait(&sigs, &sig);
    g_interrupted = true;
    std::lock_guard<std::mutex> l(g_ctx_mu);
    if (g_ctx != nullptr) g_ctx->TryCancel();
  }).detach();

  CLI::App app{"shoulderctl: the hasel-shoulder rig from the command line (docs/CLI.md)"};
  app.require_subcommand(1);
  Options o;
  if (const char* t = std::getenv("HASEL_SHOULDER_TOKEN")) o.token = t;
  app.add_option("--target", o.target, "shoulderd's HOST:PORT")->capture_default_str();
  app.add_option("--token", o.token, "bearer token (default: $HASEL_SHOULDER_TOKEN)");
  app.add_option("--tls-ca", o.tls_ca, "TLS: the CA that signed the server's certificate (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-cert", o.tls_cert, "mTLS: client certificate (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-key", o.tls_key, "mTLS: client key (PEM)")->check(CLI::ExistingFile);
  app.add_option("--timeout", o.timeout_s, "seconds per call")->capture_default_str();
  app.add_flag("--json", o.json, "machine-readable output (read commands and results)");

  WatchOptions watch_o;
  auto* info = add_info(app);
  auto* status = add_status(app);
  auto* watch = add_watch(app, watch_o);
  auto* arm_cmd = app.add_subcommand("arm", "take the lease, arm and hold until Ctrl-C (or --for), then disarm");
  double arm_for = 0;
  arm_cmd->add_option("--for", arm_for, "seconds to stay armed (0: until Ctrl-C)");
  auto* disarm = app.add_subcommand("disarm", "ramp down and disarm (needs the lease to be free)");
  auto* estop = app.add_subcommand("estop", "e-stop: any authenticated client, lease or not");
  std::string reason;
  estop->add_option("--reason", reason, "goes into the log");
  auto* reset = app.add_subcommand("reset", "reset a latched fault or e-stop once its cause has cleared");
  reset->add_option("--reason", reason, "what was checked")->required();
  auto* cancel = app.add_subcommand("cancel", "cancel a run (needs the lease to be free: use estop to stop another client)");

  auto* run = app.add_subcommand("run", "run a trajectory, led in from the current pose; arms first if needed");
  std::string shape, file;
  double period_s = 0, half_width_mm = 0, half_height_mm = 0, outer_mm = 0, inner_mm = 0, radius_mm = 0, phi = 0,
         theta = 0, duration_s = 0;
  int repeats = 0;
  bool wait = false;
  run->add_option("trajectory", shape, "lemniscate | star | circle | hold | goto | waypoints")
      ->required()
      ->check(CLI::IsMember({"lemniscate", "star", "circle", "hold", "goto", "waypoints"}));
  run->add_option("--period-s", period_s, "lemniscate, star, circle");
  run->add_option("--half-width-mm", half_width_mm, "lemniscate");
  run->add_option("--half-height-mm", half_height_mm, "lemniscate");
  run->add_option("--outer-radius-mm", outer_mm, "star");
  run->add_option("--inner-radius-mm", inner_mm, "star");
  run->add_option("--radius-mm", radius_mm, "circle");
  run->add_option("--phi-rad", phi, "hold, goto");
  run->add_option("--theta-rad", theta, "hold, goto");
  run->add_option("--duration-s", duration_s, "hold, goto");
  run->add_option("--file", file, "waypoints: CSV with t_s,phi_rad,theta_rad or t_s,x_mm,y_mm,z_mm");
  run->add_option("--repeats", repeats, "run the shape this many times back to back");
  run->add_flag("--wait", wait, "show progress; end with the run's RMSE and recording");

  auto* calibrate = app.add_subcommand("calibrate", "calibrate the live rig and load the estimator (progress bar)");
  double cal_s = 120;
  std::uint64_t seed = 1;
  calibrate->add_option("--duration-s", cal_s, "rig seconds of calibration path")->capture_default_str();
  calibrate->add_option("--seed", seed, "of the random waypoints")->capture_default_str();

  StreamOptions stream_o;
  FaultsOptions faults_o;
  RunsDownloadOptions runs_download_o;
  auto* stream = add_stream(app, stream_o);
  auto* faults = add_faults(app, faults_o);
  const auto runs = add_runs(app, runs_download_o);

  auto* config = app.add_subcommand("config", "feedback, controller and gains");
  config->require_subcommand(1);
  auto* config_get = config->add_subcommand("get", "what is in effect");
  auto* config_set = config->add_subcommand("set", "change them (only while not running)");
  std::string feedback, controller;
  std::optional<double> kp, ki, lookahead;
  config_set->add_option("--feedback", feedback, "mocap | self-sensing")->check(CLI::IsMember({"mocap", "self-sensing"}));
  config_set->add_option("--controller", controller, "paper | ff-pi")->check(CLI::IsMember({"paper", "ff-pi"}));
  config_set->add_option("--kp", kp, "ff-pi kp, kV/mm");
  config_set->add_option("--ki", ki, "ff-pi ki, kV/(mm s)");
  config_set->add_option("--lookahead", lookahead, "ff-pi lookahead, s");

  auto* inject = app.add_subcommand("inject", "simulated rig: inject faults (config/faults format, t from now)");
  std::string script;
  bool clear = false;
  inject->add_option("--script", script, "e.g. 't 0.2 theta1 open'");
  inject->add_flag("--clear", clear, "clear active injected faults first");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? kOk : kUsage;
  }

  try {
    Client c(o);
    int rc = kFinished;
    if (info->parsed()) {
      rc = cmd_info(c, o);
    } else if (status->parsed()) {
      rc = cmd_status(c, o);
    } else if (watch->parsed()) {
      rc = cmd_watch(c, o, watch_o);
    } else if (estop->parsed()) {
      pb::EStopRequest r;
      r.set_reason(reason.empty() ? "shoulderctl estop" : reason);
      const auto resp = c.call("EStop", &pb::Shoulder::Stub::EStop, r);
      std::printf("%s: %s\n", state_name(resp.state()), resp.message().c_str());
    } else if (arm_cmd->parsed()) {
      Lease l(c);
      arm(c, l);
      std::printf("armed; holding the lease%s\n", arm_for > 0 ? "" : " (Ctrl-C disarms and releases)");
      std::fflush(stdout);
      const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(static_cast<long>(arm_for * 1000));
      while (!g_interrupted && (arm_for <= 0 || std::chrono::steady_clock::now() < until) && !l.lost())
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      if (l.lost()) throw RpcFailure{"Heartbeat", grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "the lease was lost")};
      std::printf("disarming\n");
      if (g_interrupted) return kInterrupted;
    } else if (disarm->parsed() || cancel->parsed()) {
      Lease l(c);
      if (cancel->parsed()) {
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
    } else if (reset->parsed()) {
      Lease l(c);
      pb::ResetFaultRequest r;
      r.set_lease_id(l.id());
      r.set_reason(reason);
      const auto resp = c.call("ResetFault", &pb::Shoulder::Stub::ResetFault, r);
      std::printf("%s\n", state_name(resp.state()));
    } else if (inject->parsed()) {
      Lease l(c);
      pb::InjectFaultRequest r;
      r.set_lease_id(l.id());
      r.set_script(script);
      r.set_clear(clear);
      const auto resp = c.call("InjectFault", &pb::Shoulder::Stub::InjectFault, r);
      std::printf("%s: injected\n", state_name(resp.state()));
    } else if (run->parsed()) {
      pb::RunTrajectoryRequest req;
      req.set_repeats(repeats);
      if (shape == "lemniscate") {
        auto* m = req.mutable_lemniscate();
        m->set_period_s(period_s);
        m->set_half_width_mm(half_width_mm);
        m->set_half_height_mm(half_height_mm);
      } else if (shape == "star") {
        auto* m = req.mutable_star();
        m->set_period_s(period_s);
        m->set_outer_radius_mm(outer_mm);
        m->set_inner_radius_mm(inner_mm);
      } else if (shape == "circle") {
        req.mutable_circle()->set_period_s(period_s);
        req.mutable_circle()->set_radius_mm(radius_mm);
      } else if (shape == "hold") {
        req.mutable_hold()->set_phi_rad(phi);
        req.mutable_hold()->set_theta_rad(theta);
        req.mutable_hold()->set_duration_s(duration_s);
      } else if (shape == "goto") {
        req.mutable_go_to()->set_phi_rad(phi);
        req.mutable_go_to()->set_theta_rad(theta);
        req.mutable_go_to()->set_duration_s(duration_s);
      } else {
        if (file.empty()) throw std::runtime_error("run waypoints: --file FILE.csv is required");
        const auto cols = read_csv(file);
        auto col = [&](const std::string& name) -> const std::vector<double>* {
          for (const auto& [h, v] : cols)
            if (h == name) return &v;
          return nullptr;
        };
        auto* w = req.mutable_waypoints();
        if (col("t_s") && col("phi_rad") && col("theta_rad")) {
          for (std::size_t i = 0; i < col("t_s")->size(); ++i) {
            auto* p = w->add_joint();
            p->set_t_s((*col("t_s"))[i]);
            p->set_phi_rad((*col("phi_rad"))[i]);
            p->set_theta_rad((*col("theta_rad"))[i]);
          }
        } else if (col("t_s") && col("x_mm") && col("y_mm") && col("z_mm")) {
          for (std::size_t i = 0; i < col("t_s")->size(); ++i) {
            auto* p = w->add_task();
            p->set_t_s((*col("t_s"))[i]);
            p->set_x_mm((*col("x_mm"))[i]);
            p->set_y_mm((*col("y_mm"))[i]);
            p->set_z_mm((*col("z_mm"))[i]);
          }
        } else {
          throw std::runtime_error(file + ": the header must be t_s,phi_rad,theta_rad or t_s,x_mm,y_mm,z_mm");
        }
      }
      Lease l(c);
      req.set_lease_id(l.id());
      // Validate before energizing: while disarmed the server checks the request and answers
      // FAILED_PRECONDITION only if it is otherwise fine; bad input fails here, never armed.
      pb::CommandResponse resp;
      try {
        resp = c.call("RunTrajectory", &pb::Shoulder::Stub::RunTrajectory, req);
      } catch (const RpcFailure& f) {
        if (f.status.error_code() != grpc::StatusCode::FAILED_PRECONDITION) throw;
        arm(c, l);
        resp = c.call("RunTrajectory", &pb::Shoulder::Stub::RunTrajectory, req);
      }
      if (!o.json) std::printf("running %s: run %s, %.1f s (lead-in %.1f s)\n", shape.c_str(), resp.run_id().c_str(),
                               resp.duration_s(), resp.lead_in_s());
      std::fflush(stdout);
      // Hold the lease until the run ends (it ends with us otherwise); --wait shows progress.
      double t0 = -1;
      for (;;) {
        const auto s = c.state();
        if (t0 < 0) t0 = s.t_s();
        if (s.state() != pb::SUPERVISOR_STATE_RUNNING && s.t_s() - t0 > 0.05) break;
        if (g_interrupted) {
          std::printf("\ninterrupted: cancelling the run, disarming, releasing the lease\n");
          return kInterrupted;  // ~Lease cancels, disarms and releases
        }
        if (wait && !o.json && isatty(1)) {
          const double f = resp.duration_s() > 0 ? (s.t_s() - t0) / resp.duration_s() : 1.0;
          std::printf("\r%s %5.1f %%  t %6.2f s", bar(f).c_str(), 100 * std::min(1.0, f), s.t_s() - t0);
          std::fflush(stdout);
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
      const auto r = find_run(c, resp.run_id());
      if (o.json) {
        std::cout << json{{"run_id", r.run_id()}, {"status", r.status()}, {"rmse_mm", r.rmse_mm()},
                          {"estimate_rmse_mm", r.estimate_rmse_mm()}, {"lead_in_s", resp.lead_in_s()},
                          {"duration_s", resp.duration_s()}, {"recording", r.run_id() + "/state.csv"}}
                         .dump(2)
                  << "\n";
      } else if (wait) {
        std::printf("\n%s: RMSE %.3f mm against mocap (estimate %.3f mm); recording %s/state.csv\n", r.status().c_str(),
                    r.rmse_mm(), r.estimate_rmse_mm(), r.run_id().c_str());
      } else {
        std::printf("%s\n", r.status().c_str());
      }
      return r.status() == "completed" ? kOk : kRunNotCompleted;
    } else if (calibrate->parsed()) {
      Lease l(c);
      arm(c, l);
      grpc::ClientContext ctx;
      c.prepare(ctx, false);
      ActiveCall a(&ctx);
      pb::CalibrateRequest req;
      req.set_lease_id(l.id());
      req.set_duration_s(cal_s);
      req.set_seed(seed);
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
    } else if (stream->parsed()) {
      rc = cmd_stream(c, stream_o);
    } else if (faults->parsed()) {
      rc = cmd_faults(c, o, faults_o);
    } else if (runs.list->parsed()) {
      rc = cmd_runs_list(c, o);
    } else if (runs.download->parsed()) {
      rc = cmd_runs_download(c, runs_download_o);
    } else if (config_get->parsed()) {
      const auto m = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
      json j{{"feedback", m.feedback()}, {"controller", m.controller()},
             {"ff_pi", {{"kp_kV_per_mm", m.ff_pi_gains().kp_kv_per_mm()}, {"ki_kV_per_mm_s", m.ff_pi_gains().ki_kv_per_mm_s()},
                        {"lookahead_s", m.ff_pi_gains().lookahead_s()}}}};
      json paper = json::array();
      for (const auto& g : m.paper_gains().channel())
        paper.push_back({{"kp_V_per_mm", g.kp_v_per_mm()}, {"ki_V_per_mm_tick", g.ki_v_per_mm_tick()},
                         {"kd_V_tick_per_mm", g.kd_v_tick_per_mm()}});
      j["paper"] = paper;
      if (o.json) std::cout << j.dump(2) << "\n";
      else
        std::printf("feedback %s\ncontroller %s\nff-pi kp %g kV/mm, ki %g kV/(mm s), lookahead %g s\n", m.feedback().c_str(),
                    m.controller().c_str(), m.ff_pi_gains().kp_kv_per_mm(), m.ff_pi_gains().ki_kv_per_mm_s(),
                    m.ff_pi_gains().lookahead_s());
    } else if (config_set->parsed()) {
      const auto info_now = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
      Lease l(c);
      pb::ConfigureRequest req;
      req.set_lease_id(l.id());
      if (feedback == "mocap") req.set_feedback(pb::FEEDBACK_MOCAP);
      if (feedback == "self-sensing") req.set_feedback(pb::FEEDBACK_SELF_SENSING);
      if (controller == "paper") req.set_controller(pb::CONTROLLER_PAPER);
      if (controller == "ff-pi") req.set_controller(pb::CONTROLLER_FF_PI);
      if (kp || ki || lookahead) {
        auto* g = req.mutable_ff_pi_gains();
        g->set_kp_kv_per_mm(kp.value_or(info_now.ff_pi_gains().kp_kv_per_mm()));
        g->set_ki_kv_per_mm_s(ki.value_or(info_now.ff_pi_gains().ki_kv_per_mm_s()));
        g->set_lookahead_s(lookahead.value_or(info_now.ff_pi_gains().lookahead_s()));
      }
      const auto r = c.call("Configure", &pb::Shoulder::Stub::Configure, req);
      if (o.json) std::cout << to_json(r) << "\n";
      else
        std::printf("feedback %s, controller %s, ff-pi kp %g ki %g lookahead %g\n",
                    r.feedback() == pb::FEEDBACK_MOCAP ? "mocap" : "self-sensing",
                    r.controller() == pb::CONTROLLER_PAPER ? "paper" : "ff-pi", r.ff_pi_gains().kp_kv_per_mm(),
                    r.ff_pi_gains().ki_kv_per_mm_s(), r.ff_pi_gains().lookahead_s());
    }
    if (rc != kFinished) return rc;
    return g_interrupted ? kInterrupted : kOk;
  } catch (const RpcFailure& f) {
    if (g_interrupted && f.status.error_code() == grpc::StatusCode::CANCELLED) {
      std::fprintf(stderr, "shoulderctl: interrupted\n");
      return kInterrupted;
    }
    std::fprintf(stderr, "shoulderctl: %s: %s: %s\n", f.method.c_str(), code_name(f.status.error_code()),
                 f.status.error_message().c_str());
    return exit_for(f.status.error_code());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "shoulderctl: %s\n", e.what());
    return kUsage;
  }
}
