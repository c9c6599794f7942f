#include "sweep_cli.h"

#include <yaml-cpp/yaml.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <thread>

#include "hasel/common/error.h"
#include "hasel/experiments/sweep.h"
#include "json_out.h"

namespace hasel::experiments {
namespace {

/// --set KEY=V1,V2: each value validated as `sim.plant.KEY` is in a rig file (the same ranges,
/// the same messages), so a sweep can only ask for a plant a config could.
std::vector<std::pair<std::string, rig::SimPlantOverrides>> values_of(const std::string& set) {
  const auto eq = set.find('=');
  if (eq == std::string::npos || eq == 0 || eq + 1 >= set.size())
    throw InvalidArgument(field_message("--set", set, "expected KEY=V1,V2,... with a sim.plant key (docs/SIMULATED_RIG.md)"));
  const auto key = set.substr(0, eq);
  std::vector<std::pair<std::string, rig::SimPlantOverrides>> out;
  std::size_t at = eq + 1;
  while (true) {
    const auto comma = set.find(',', at);
    const auto v = set.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    YAML::Node n;
    n[key] = YAML::Load(v);
    rig::SimPlantOverrides o;
    rig::parse_sim_plant(n, "--set sim.plant", o);
    out.emplace_back(key + "=" + v, o);
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  return out;
}

void progress_bar(std::size_t done, std::size_t total, std::chrono::steady_clock::time_point t0) {
  const double f = static_cast<double>(done) / static_cast<double>(total);
  const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const int width = 30, n = static_cast<int>(std::lround(f * width));
  std::fprintf(stderr, "\r[%s%s] %zu/%zu rigs, %.0f s, about %.0f s left ", std::string(static_cast<std::size_t>(n), '#').c_str(),
               std::string(static_cast<std::size_t>(width - n), '.').c_str(), done, total, el,
               done > 0 ? el / static_cast<double>(done) * static_cast<double>(total - done) : 0.0);
  if (done == total) std::fprintf(stderr, "\n");
  std::fflush(stderr);
}

nlohmann::ordered_json number_or_null(double x) {
  return std::isfinite(x) ? nlohmann::ordered_json(x) : nlohmann::ordered_json(nullptr);
}

}  // namespace

int run_sweep_command(const SweepCliOptions& o) {
  const auto base = rig::load_rig_config(o.config);
  const auto seeds = parse_seed_list(o.seeds, "--seeds");
  // The grid: every combination of the --set values, each with every seed.
  std::vector<std::pair<std::string, rig::SimPlantOverrides>> grid{{"", {}}};
  for (const auto& set : o.sets) {
    std::vector<std::pair<std::string, rig::SimPlantOverrides>> next;
    for (const auto& [label, ov] : grid)
      for (const auto& [l2, o2] : values_of(set)) {
        rig::SimPlantOverrides m = ov;
        rig::merge_overrides(m, o2);
        next.emplace_back(label.empty() ? l2 : label + " " + l2, m);
      }
    grid = std::move(next);
  }
  std::vector<SweepPoint> points;
  for (const auto& [label, ov] : grid)
    for (const auto s : seeds) points.push_back({s, ov, label});
  const unsigned jobs = o.jobs > 0 ? o.jobs : std::max(1u, std::thread::hardware_concurrency());
  std::fprintf(stderr, "sweep: %zu rigs (%zu seeds x %zu plant settings), the paper protocol on each, %u jobs\n",
               points.size(), seeds.size(), grid.size(), jobs);
  const auto t0 = std::chrono::steady_clock::now();
  const auto runs = run_sweep(base, points, jobs, [&](std::size_t d, std::size_t t) {
    if (o.progress) progress_bar(d, t, t0);
  });
  const auto rows = summarize(runs);
  int rc = 0;
  for (const auto& r : runs)
    if (!r.error.empty()) {
      std::fprintf(stderr, "seed %llu %s: %s\n", static_cast<unsigned long long>(r.point.seed), r.point.label.c_str(),
                   r.error.c_str());
      rc = 1;
    }

  nlohmann::ordered_json summary = nlohmann::ordered_json::array();
  for (const auto& r : rows)
    summary.push_back({{"plant", r.label}, {"trajectory", r.combo.trajectory}, {"feedback", to_string(r.combo.feedback)},
                       {"controller", to_string(r.combo.controller)}, {"runs", r.runs}, {"faults", r.faults},
                       {"tracked", r.tracked}, {"mean_rmse_mm", number_or_null(r.mean_rmse_mm)},
                       {"p95_rmse_mm", number_or_null(r.p95_rmse_mm)}, {"max_rmse_mm", number_or_null(r.max_rmse_mm)},
                       {"ss_over_bm", r.ss_over_bm > 0.0 ? nlohmann::ordered_json(r.ss_over_bm) : nlohmann::ordered_json(nullptr)}});
  if (o.json) {
    std::cout << summary.dump(2) << '\n';
  } else {
    std::printf("RMSE of the measured (last) period against the true tip, mm, over %zu seeds (%s); a run that\n"
                "latched a fault counts under faults, not in the RMSE figures\n",
                seeds.size(), o.seeds.c_str());
    std::printf("%-28s %-10s %-12s %-6s %5s %8s %8s %8s %6s %6s\n", "plant", "trajectory", "feedback", "ctrl", "runs",
                "mean", "p95", "max", "SS/BM", "faults");
    for (const auto& r : rows) {
      std::printf("%-28s %-10s %-12s %-6s %5zu %8.3f %8.3f %8.3f ", r.label.empty() ? "(as configured)" : r.label.c_str(),
                  r.combo.trajectory.c_str(), to_string(r.combo.feedback).c_str(), to_string(r.combo.controller).c_str(),
                  r.runs, r.mean_rmse_mm, r.p95_rmse_mm, r.max_rmse_mm);
      if (r.ss_over_bm > 0.0) std::printf("%6.2f ", r.ss_over_bm);
      else std::printf("%6s ", "-");
      std::printf("%6zu\n", r.faults);
    }
  }
  if (!o.json_path.empty()) {
    nlohmann::ordered_json all;
    all["config"] = o.config;
    all["seeds"] = o.seeds;
    all["sets"] = o.sets;
    all["summary"] = summary;
    auto arr = nlohmann::ordered_json::array();
    for (const auto& r : runs) {
      nlohmann::ordered_json x = {{"seed", r.point.seed}, {"plant", r.point.label}};
      if (!r.error.empty()) x["error"] = r.error;
      auto t = nlohmann::ordered_json::array();
      for (const auto& tr : r.tracks) t.push_back(json_out::track_json(tr));
      x["tracking"] = t;
      arr.push_back(x);
    }
    all["runs"] = arr;
    std::ofstream f(o.json_path);
    f << all.dump(2) << '\n';
    if (!f) throw IoError("--json-out: cannot write '" + o.json_path + "'");
  }
  if (!o.csv_path.empty()) {
    std::ofstream f(o.csv_path);
    f << "seed,plant,trajectory,feedback,controller,rmse_mm,estimate_rmse_mm,max_error_mm,fault";
    control::for_each_metric(control::TrackingReport{}, [&](std::string_view n, const control::Rmse&) { f << ',' << n; });
    f << '\n';
    for (const auto& r : runs)
      for (const auto& t : r.tracks) {
        f << r.point.seed << ",\"" << r.point.label << "\"," << t.trajectory << ',' << t.feedback << ',' << t.controller << ','
          << t.rmse_mm << ',' << t.estimate_rmse_mm << ',' << t.max_error_mm << ',' << t.fault;
        control::for_each_metric(t.metrics, [&](std::string_view, const control::Rmse& m) {
          f << ',';
          if (m.known()) f << m.mm;
        });
        f << '\n';
      }
    if (!f) throw IoError("--csv-out: cannot write '" + o.csv_path + "'");
  }
  return rc;
}

}  // namespace hasel::experiments
