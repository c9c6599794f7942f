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
/// the same messages), so a sweep can only ask for a plant a config could. A value may be a list
/// of four in brackets (per actuator): commas inside brackets do not split values.
std::vector<std::pair<std::string, rig::SimPlantOverrides>> values_of(const std::string& set) {
  const auto eq = set.find('=');
  if (eq == std::string::npos || eq == 0 || eq + 1 >= set.size())
    throw InvalidArgument(field_message("--set", set, "expected KEY=V1,V2,... with a sim.plant key (docs/SIMULATED_RIG.md)"));
  const auto key = set.substr(0, eq);
  std::vector<std::string> values;
  int depth = 0;
  std::string cur;
  for (std::size_t i = eq + 1; i < set.size(); ++i) {
    const char ch = set[i];
    depth += ch == '[' ? 1 : ch == ']' ? -1 : 0;
    if (ch == ',' && depth == 0) {
      values.push_back(cur);
      cur.clear();
    } else {
      cur += ch;
    }
  }
  values.push_back(cur);
  std::vector<std::pair<std::string, rig::SimPlantOverrides>> out;
  for (const auto& v : values) {
    for (const auto& [seen, ignored] : out)
      if (seen == key + "=" + v) throw InvalidArgument(field_message("--set " + key, v, "is given twice"));
    YAML::Node n;
    try {
      n[key] = YAML::Load(v);
    } catch (const YAML::Exception& e) {  // "[0.01,0", "{", "*a": a clean error, never an abort
      throw InvalidArgument(field_message("--set sim.plant." + key, v, std::string("is not a value (") + e.msg + ")"));
    }
    rig::SimPlantOverrides o;
    rig::parse_sim_plant(n, "--set sim.plant", o);
    out.emplace_back(key + "=" + v, o);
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
  for (std::size_t i = 0; i < o.sets.size(); ++i)
    for (std::size_t k = 0; k < i; ++k)
      if (o.sets[i].substr(0, o.sets[i].find('=')) == o.sets[k].substr(0, o.sets[k].find('=')))
        throw InvalidArgument(field_message("--set", o.sets[i], "sets a key an earlier --set sets (give its values in one --set)"));
  // The output files before the sweep: a path that cannot be written is found in a second, not
  // after the whole sweep (and one bad path never costs the other file).
  std::ofstream json_file, csv_file;
  const auto open_out = [](std::ofstream& f, const std::string& path, const char* flag) {
    if (path.empty()) return;
    f.open(path);
    if (!f) throw IoError(std::string(flag) + ": cannot write '" + path + "'");
  };
  open_out(json_file, o.json_path, "--json-out");
  open_out(csv_file, o.csv_path, "--csv-out");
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
      if (!r.calibration_phase_faults.empty()) x["calibration_phase_faults"] = r.calibration_phase_faults;
      auto t = nlohmann::ordered_json::array();
      for (const auto& tr : r.tracks) t.push_back(json_out::track_json(tr));
      x["tracking"] = t;
      arr.push_back(x);
    }
    all["runs"] = arr;
    auto& f = json_file;
    f << all.dump(2) << '\n';
    if (!f) throw IoError("--json-out: cannot write '" + o.json_path + "'");
  }
  if (!o.csv_path.empty()) {
    auto& f = csv_file;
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
