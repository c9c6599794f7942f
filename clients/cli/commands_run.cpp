// run: one trajectory (a shape, or waypoints from a CSV), led in from the current pose, under the
// lease; it arms first if needed and holds the lease until the run ends.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "commands.h"
#include "number_option.h"

namespace hasel::cli {

namespace {

using json = nlohmann::ordered_json;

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

/// The request for the trajectory on the command line, all but the lease.
pb::RunTrajectoryRequest trajectory_request(const RunOptions& opt) {
  pb::RunTrajectoryRequest req;
  req.set_repeats(opt.repeats);
  if (opt.shape == "lemniscate") {
    auto* m = req.mutable_lemniscate();
    m->set_period_s(opt.period_s);
    m->set_half_width_mm(opt.half_width_mm);
    m->set_half_height_mm(opt.half_height_mm);
  } else if (opt.shape == "star") {
    auto* m = req.mutable_star();
    m->set_period_s(opt.period_s);
    m->set_outer_radius_mm(opt.outer_mm);
    m->set_inner_radius_mm(opt.inner_mm);
  } else if (opt.shape == "circle") {
    req.mutable_circle()->set_period_s(opt.period_s);
    req.mutable_circle()->set_radius_mm(opt.radius_mm);
  } else if (opt.shape == "hold") {
    req.mutable_hold()->set_phi_rad(opt.phi_rad);
    req.mutable_hold()->set_theta_rad(opt.theta_rad);
    req.mutable_hold()->set_duration_s(opt.duration_s);
  } else if (opt.shape == "goto") {
    req.mutable_go_to()->set_phi_rad(opt.phi_rad);
    req.mutable_go_to()->set_theta_rad(opt.theta_rad);
    req.mutable_go_to()->set_duration_s(opt.duration_s);
  } else {
    if (opt.file.empty()) throw std::runtime_error("run waypoints: --file FILE.csv is required");
    const auto cols = read_csv(opt.file);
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
      throw std::runtime_error(opt.file + ": the header must be t_s,phi_rad,theta_rad or t_s,x_mm,y_mm,z_mm");
    }
  }
  return req;
}

}  // namespace

CLI::App* add_run(CLI::App& app, RunOptions& opt) {
  auto* run = app.add_subcommand("run", "run a trajectory, led in from the current pose; arms first if needed");
  run->add_option("trajectory", opt.shape, "lemniscate | star | circle | hold | goto | waypoints")
      ->required()
      ->check(CLI::IsMember({"lemniscate", "star", "circle", "hold", "goto", "waypoints"}));
  run->add_option("--period-s", opt.period_s, "lemniscate, star, circle")->check(number_as_written("seconds", "SECONDS"));
  run->add_option("--half-width-mm", opt.half_width_mm, "lemniscate")->check(number_as_written("mm", "MM"));
  run->add_option("--half-height-mm", opt.half_height_mm, "lemniscate")->check(number_as_written("mm", "MM"));
  run->add_option("--outer-radius-mm", opt.outer_mm, "star")->check(number_as_written("mm", "MM"));
  run->add_option("--inner-radius-mm", opt.inner_mm, "star")->check(number_as_written("mm", "MM"));
  run->add_option("--radius-mm", opt.radius_mm, "circle")->check(number_as_written("mm", "MM"));
  run->add_option("--phi-rad", opt.phi_rad, "hold, goto")->check(number_as_written("radians", "RAD"));
  run->add_option("--theta-rad", opt.theta_rad, "hold, goto")->check(number_as_written("radians", "RAD"));
  run->add_option("--duration-s", opt.duration_s, "hold, goto")->check(number_as_written("seconds", "SECONDS"));
  run->add_option("--file", opt.file, "waypoints: CSV with t_s,phi_rad,theta_rad or t_s,x_mm,y_mm,z_mm");
  run->add_option("--repeats", opt.repeats, "run the shape this many times back to back");
  run->add_flag("--wait", opt.wait, "show progress; end with the run's RMSE and recording");
  return run;
}

int cmd_run(const Client& c, const Options& o, const RunOptions& opt) {
  pb::RunTrajectoryRequest req = trajectory_request(opt);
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
  if (!o.json) std::printf("running %s: run %s, %.1f s (lead-in %.1f s)\n", opt.shape.c_str(), resp.run_id().c_str(),
                           resp.duration_s(), resp.lead_in_s());
  std::fflush(stdout);
  // Hold the lease until the run ends (it ends with us otherwise); --wait shows progress.
  double t0 = -1;
  for (;;) {
    const auto s = c.state();
    if (t0 < 0) t0 = s.t_s();
    if (s.state() != pb::SUPERVISOR_STATE_RUNNING && s.t_s() - t0 > 0.05) break;
    if (g_interrupted) {
      // On stderr: with --json, stdout holds one JSON document or nothing (an outside test).
      std::fprintf(stderr, "\ninterrupted: cancelling the run, disarming, releasing the lease\n");
      return kInterrupted;  // ~Lease cancels, disarms and releases
    }
    if (opt.wait && !o.json && isatty(1)) {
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
  } else if (opt.wait) {
    std::printf("\n%s: RMSE %.3f mm against mocap (estimate %.3f mm); recording %s/state.csv\n", r.status().c_str(),
                r.rmse_mm(), r.estimate_rmse_mm(), r.run_id().c_str());
  } else {
    std::printf("%s\n", r.status().c_str());
  }
  std::fflush(stdout);
  l.release();  // the run has ended: this ramps down; a refused or unanswered release is an error (arm)
  return r.status() == "completed" ? kOk : kRunNotCompleted;
}

}  // namespace hasel::cli
