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
#include "hasel/common/signals.h"
#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

using namespace hasel::cli;  // this file is the CLI's main()
using json = nlohmann::ordered_json;

namespace {

std::string vec(const pb::Vector3& v) {
  char b[64];
  std::snprintf(b, sizeof b, "%7.2f %7.2f %8.2f", v.x_mm(), v.y_mm(), v.z_mm());
  return b;
}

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

  auto* info = app.add_subcommand("info", "versions, channels, geometry, rates, estimator, controller");
  auto* status = app.add_subcommand("status", "the newest state");
  auto* watch = app.add_subcommand("watch", "a live view: state, reference vs estimate vs mocap, kV, faults, timing");
  double watch_rate = 10;
  int watch_count = 0;
  watch->add_option("--rate", watch_rate, "updates per second of rig time")->capture_default_str();
  watch->add_option("--count", watch_count, "stop after this many updates (0: until Ctrl-C)");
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

  auto* stream = app.add_subcommand("stream", "write the state stream to CSV");
  std::string csv_path;
  double stream_s = 10, stream_hz = 0;
  stream->add_option("--csv", csv_path, "output file")->required();
  stream->add_option("--duration", stream_s, "rig seconds")->capture_default_str();
  stream->add_option("--rate", stream_hz, "rows per rig second (0: every tick)")->capture_default_str();

  auto* faults = app.add_subcommand("faults", "the safety log (newest last)");
  std::uint32_t max_entries = 20;
  bool black_box = false;
  faults->add_option("--max", max_entries, "entries")->capture_default_str();
  faults->add_flag("--black-box", black_box, "include the black box of each fault");

  auto* runs = app.add_subcommand("runs", "recorded runs");
  runs->require_subcommand(1);
  auto* runs_list = runs->add_subcommand("list", "list the recorded runs");
  auto* runs_dl = runs->add_subcommand("download", "download one file of a run");
  std::string run_id, run_file = "state.csv", out_path;
  runs_dl->add_option("run_id", run_id, "from 'runs list'")->required();
  runs_dl->add_option("--file", run_file, "state.csv | meta.json")->capture_default_str();
  runs_dl->add_option("--out", out_path, "output path (default: <run_id>-<file>)");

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
    if (info->parsed()) {
      const auto m = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
      if (o.json) {
        std::cout << to_json(m) << "\n";
      } else {
        std::printf("%s %s, backend %s, time scale %g\n", m.api_version().c_str(), m.software_version().c_str(),
                    m.backend().c_str(), m.time_scale());
        std::printf("loop %.0f Hz, sensing %.0f Hz, l_m %.1f mm, dead-man %.3f s\n", m.loop_rate_hz(), m.sensing_rate_hz(),
                    m.l_m_mm(), m.deadman_s());
        for (const auto& ch : m.channels())
          std::printf("  %-7s %-12s gain %6.0f V/V  limit %.2f kV  slew %.0f kV/s\n", ch.name().c_str(),
                      ch.amplifier().c_str(), ch.amplifier_gain_v_per_v(), ch.limit_kv(), ch.slew_kv_per_s());
        std::printf("feedback %s, controller %s, estimator test RMSE %.3f / %.3f deg\n", m.feedback().c_str(),
                    m.controller().c_str(), m.estimator_test_rmse_phi_deg(), m.estimator_test_rmse_theta_deg());
        const auto& mc = m.mocap();
        if (mc.source() == "qtm")
          std::printf("mocap: qtm %s:%u%s, body '%s' over %s, %s; %llu frames, %llu untracked, %llu gaps, %llu lock-step waits%s%s\n",
                      mc.host().c_str(), mc.port(), mc.simulated_qtm() ? " (the simulated rig's cameras)" : "",
                      mc.body().c_str(), mc.transport().c_str(), mc.connected() ? "connected" : "NOT CONNECTED",
                      static_cast<unsigned long long>(mc.frames()), static_cast<unsigned long long>(mc.untracked()),
                      static_cast<unsigned long long>(mc.gaps()), static_cast<unsigned long long>(mc.lockstep_waits()),
                      mc.last_error().empty() ? "" : "; last error: ", mc.last_error().c_str());
        else
          std::printf("mocap: %s at %.0f Hz\n", mc.source().c_str(), mc.rate_hz());
        const auto& rt = m.realtime();
        std::printf("timing: profile %s (%d missed periods in a row or %d in %g s fault, watchdog %.0f ms); %s%s%s, CPUs %s%s\n",
                    rt.timing_profile().c_str(), rt.deadline_misses_to_fault(), rt.deadline_misses_in_window(),
                    rt.deadline_window_s(), rt.watchdog_stale_s() * 1e3, rt.preempt_rt() ? "PREEMPT_RT" : "stock kernel",
                    rt.sched_fifo() ? ", SCHED_FIFO" : ", no SCHED_FIFO", rt.mlockall() ? ", mlockall" : ", no mlockall",
                    rt.cpu_affinity().c_str(), rt.pinned() ? " (pinned)" : "");
        std::printf("loop: %llu ticks, %llu late (%llu periods missed, longest %.1f ms), %llu watchdog trips at rest; "
                    "wake-up p99 %.0f us max %.0f us, compute p99 %.0f us max %.0f us\n",
                    static_cast<unsigned long long>(rt.ticks()), static_cast<unsigned long long>(rt.late_ticks()),
                    static_cast<unsigned long long>(rt.missed_periods()), rt.longest_stall_s() * 1e3,
                    static_cast<unsigned long long>(rt.watchdog_trips_at_rest()), rt.wake_jitter_p99_s() * 1e6,
                    rt.wake_jitter_max_s() * 1e6, rt.compute_p99_s() * 1e6, rt.compute_max_s() * 1e6);
        std::printf("lease holder: %s\n", m.lease_holder().empty() ? "(none)" : m.lease_holder().c_str());
      }
    } else if (status->parsed()) {
      const auto s = c.state();
      if (o.json) {
        std::cout << to_json(s) << "\n";
      } else {
        std::printf("%s  tick %llu  t %.3f s  fault %s%s%s\n", state_name(s.state()),
                    static_cast<unsigned long long>(s.sequence()), s.t_s(), s.latched_fault().c_str(),
                    s.latched_fault_channel().empty() ? "" : " on ", s.latched_fault_channel().c_str());
        std::printf("kV %.3f %.3f %.3f %.3f\n", s.commanded_kv(0), s.commanded_kv(1), s.commanded_kv(2), s.commanded_kv(3));
      }
    } else if (watch->parsed()) {
      grpc::ClientContext ctx;
      c.prepare(ctx, false);
      ActiveCall a(&ctx);
      pb::StreamStateRequest req;
      req.set_rate_hz(watch_rate);
      auto r = c.stub().StreamState(&ctx, req);
      pb::RigState s;
      int n = 0;
      const bool tty = isatty(1) != 0;
      std::uint64_t last = 0, gaps = 0;
      while (r->Read(&s)) {
        if (last != 0 && s.sequence() - last > static_cast<std::uint64_t>(std::llround(200.0 / std::max(1.0, watch_rate))) + 1) ++gaps;
        last = s.sequence();
        if (o.json) {
          std::string line;
          (void)google::protobuf::util::MessageToJsonString(s, &line);
          std::cout << line << "\n" << std::flush;
        } else {
          if (tty) std::printf("\x1b[H\x1b[2J");
          std::printf("%-9s tick %-9llu t %10.3f s   fault %s %s\n", state_name(s.state()),
                      static_cast<unsigned long long>(s.sequence()), s.t_s(), s.latched_fault().c_str(),
                      s.latched_fault_channel().c_str());
          std::printf("reference %s mm\nestimate  %s mm %s\nmocap     %s mm %s\n", vec(s.reference()).c_str(),
                      vec(s.estimate()).c_str(), s.estimate_in_range() ? "" : "(out of range)", vec(s.mocap()).c_str(),
                      s.mocap_valid() ? "" : "(no frame)");
          std::printf("kV        phi1 %5.2f  phi2 %5.2f  theta1 %5.2f  theta2 %5.2f\n", s.commanded_kv(0), s.commanded_kv(1),
                      s.commanded_kv(2), s.commanded_kv(3));
          std::printf("sensing V phi1 %5.3f  phi2 %5.3f  theta1 %5.3f  theta2 %5.3f\n", s.sensing_v(0), s.sensing_v(1),
                      s.sensing_v(2), s.sensing_v(3));
          std::printf("tick compute %.0f us, overruns %llu, dropped updates %llu\n", s.tick_compute_s() * 1e6,
                      static_cast<unsigned long long>(s.overruns()), static_cast<unsigned long long>(gaps));
          std::fflush(stdout);
        }
        if (watch_count > 0 && ++n >= watch_count) {
          ctx.TryCancel();
          break;
        }
      }
      const auto st = r->Finish();
      if (g_interrupted) return kInterrupted;
      if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) throw RpcFailure{"StreamState", st};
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
      std::ofstream f(csv_path);
      if (!f) throw std::runtime_error("--csv: cannot write '" + csv_path + "'");
      f << "sequence,t_s,state,ref_x_mm,ref_y_mm,ref_z_mm,est_x_mm,est_y_mm,est_z_mm,mocap_x_mm,mocap_y_mm,mocap_z_mm,"
           "cmd_phi1_kV,cmd_phi2_kV,cmd_theta1_kV,cmd_theta2_kV,sense_phi1_V,sense_phi2_V,sense_theta1_V,sense_theta2_V,fault\n";
      grpc::ClientContext ctx;
      c.prepare(ctx, false);
      ActiveCall a(&ctx);
      pb::StreamStateRequest req;
      req.set_rate_hz(stream_hz);
      auto r = c.stub().StreamState(&ctx, req);
      pb::RigState s;
      double t0 = -1;
      std::size_t rows = 0;
      while (r->Read(&s)) {
        if (t0 < 0) t0 = s.t_s();
        if (s.t_s() - t0 >= stream_s) {
          ctx.TryCancel();
          break;
        }
        char line[512];
        std::snprintf(line, sizeof line, "%llu,%.4f,%s,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%s\n",
                      static_cast<unsigned long long>(s.sequence()), s.t_s(), state_name(s.state()), s.reference().x_mm(),
                      s.reference().y_mm(), s.reference().z_mm(), s.estimate().x_mm(), s.estimate().y_mm(),
                      s.estimate().z_mm(), s.mocap().x_mm(), s.mocap().y_mm(), s.mocap().z_mm(), s.commanded_kv(0),
                      s.commanded_kv(1), s.commanded_kv(2), s.commanded_kv(3), s.sensing_v(0), s.sensing_v(1),
                      s.sensing_v(2), s.sensing_v(3), s.latched_fault().c_str());
        f << line;
        ++rows;
      }
      r->Finish();
      std::printf("%zu rows to %s\n", rows, csv_path.c_str());
      if (g_interrupted) return kInterrupted;
    } else if (faults->parsed()) {
      pb::GetFaultLogRequest req;
      req.set_max_entries(max_entries);
      req.set_include_black_box(black_box);
      const auto m = c.call("GetFaultLog", &pb::Shoulder::Stub::GetFaultLog, req);
      if (o.json) {
        json arr = json::array();
        for (const auto& l : m.json_lines()) arr.push_back(json::parse(l, nullptr, false));
        std::cout << json{{"total_entries", m.total_entries()}, {"entries", arr}}.dump(2) << "\n";
      } else {
        for (const auto& l : m.json_lines()) {
          const auto j = json::parse(l, nullptr, false);
          if (j.is_discarded()) continue;
          const std::string kind = j.value("kind", "");
          if (kind == "fault")
            std::printf("fault   %-18s %-7s value %g threshold %g (%s)\n", j.value("code", "").c_str(),
                        j["channel"].is_string() ? j["channel"].get<std::string>().c_str() : "-", j.value("value", 0.0),
                        j.value("threshold", 0.0), j.value("response", "").c_str());
          else
            std::printf("%-7s %s%s%s %s\n", kind.c_str(), j.value("from", "").c_str(), j.contains("to") ? " -> " : "",
                        j.value("to", "").c_str(), j.value("text", "").c_str());
        }
        std::printf("(%zu of %llu entries)\n", static_cast<std::size_t>(m.json_lines_size()),
                    static_cast<unsigned long long>(m.total_entries()));
      }
    } else if (runs_list->parsed()) {
      const auto m = c.call("ListRuns", &pb::Shoulder::Stub::ListRuns, pb::ListRunsRequest());
      if (o.json) {
        std::cout << to_json(m) << "\n";
      } else {
        for (const auto& r : m.runs())
          std::printf("%-22s %-14s %9llu B  RMSE %7.3f mm  %s\n", r.run_id().c_str(), r.status().c_str(),
                      static_cast<unsigned long long>(r.state_csv_bytes()), r.rmse_mm(), r.trajectory().substr(0, 60).c_str());
      }
    } else if (runs_dl->parsed()) {
      const std::string path = out_path.empty() ? run_id + "-" + run_file : out_path;
      grpc::ClientContext ctx;
      c.prepare(ctx, false);
      ActiveCall a(&ctx);
      pb::DownloadRunRequest req;
      req.set_run_id(run_id);
      req.set_file(run_file);
      auto r = c.stub().DownloadRun(&ctx, req);
      std::ofstream f(path, std::ios::binary);
      if (!f) throw std::runtime_error("--out: cannot write '" + path + "'");
      pb::FileChunk ch;
      std::uint64_t n = 0;
      while (r->Read(&ch)) {
        f.write(ch.data().data(), static_cast<std::streamsize>(ch.data().size()));
        n += ch.data().size();
      }
      const auto st = r->Finish();
      if (!st.ok()) {
        f.close();
        std::remove(path.c_str());
        throw RpcFailure{"DownloadRun", st};
      }
      std::printf("%llu bytes to %s\n", static_cast<unsigned long long>(n), path.c_str());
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
