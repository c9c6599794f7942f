// shoulder-sim: the paper's experiment on the simulated rig, in virtual time.
//   shoulder-sim table1 | open-loop | calibrate | track --trajectory T --feedback F --controller C | paper
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <stdexcept>
#include <nlohmann/json.hpp>

#include "hasel/common/error.h"
#include "hasel/common/tick_schema.h"
#include "hasel/experiments/protocol.h"
#include "hasel/experiments/sweep.h"
#include "hasel/version/command_line.h"
#include "json_out.h"
#include "sweep_cli.h"

using hasel::experiments::ControllerKind;
using hasel::rig::Feedback;
namespace ex = hasel::experiments;

namespace {

using ex::json_out::model_json;
using ex::json_out::track_json;

struct Options {
  std::string config = HASEL_SOURCE_DIR "/config/sim-rig.yaml";
  bool seed_given = false;
  std::uint64_t seed = 1;
  bool json = false;
  bool no_timing = false;
  bool no_plots = false;
  std::string out = "runs";
  std::string trajectory = "lemniscate", feedback = "self-sensing", controller = "ff-pi";
  std::string script;
  double extra_lag_ms = 0.0;
  // The excitation generator (issue 12, section 3; docs/SIMULATED_RIG.md): the whole run,
  // calibration included, sees the same rig.
  bool no_excitation_reference = false;
  double detune_fraction = 0.0;
  double drift_fraction = 0.0;
  double drift_period_s = 60.0;
  bool refer_to_nominal_frequency = false;
  // The calibration's coverage (docs/EXPERIMENTS.md, "Calibration coverage"): 0 keeps the default.
  double calibration_cone_deg = 0.0;
  int calibration_hops = -1;
};

nlohmann::ordered_json table1_json(const std::vector<ex::Table1Result>& t) {
  auto a = nlohmann::ordered_json::array();
  for (const auto& r : t)
    a.push_back({{"actuator", r.actuator}, {"load_g", r.load_g}, {"strain", r.strain},
                 {"displacement_mm", r.displacement_mm}, {"paper_displacement_mm", r.paper_displacement_mm},
                 {"error_pct", r.error_pct}});
  return a;
}

Feedback parse_feedback(const std::string& s) {
  if (s == "mocap") return Feedback::kMocap;
  if (s == "self-sensing") return Feedback::kSelfSensing;
  throw hasel::InvalidArgument(hasel::field_message("--feedback", s, "expected 'mocap' or 'self-sensing'"));
}
ControllerKind parse_controller(const std::string& s) {
  if (s == "paper") return ControllerKind::kPaper;
  if (s == "ff-pi") return ControllerKind::kFfPi;
  throw hasel::InvalidArgument(hasel::field_message("--controller", s, "expected 'paper' or 'ff-pi'"));
}

// The run file's meta beside it (`lemniscate-mocap-paper.json` for `...paper.csv`), as shoulderd's
// meta.json is beside its state.csv: hasel_shoulder.load_run reads both (docs/DATA.md).
void write_run_meta(const ex::TrackResult& r, std::uint64_t seed) {
  nlohmann::ordered_json j = {{"schema_version", hasel::tick_schema::kVersion},
                              {"software_version", std::string(hasel::version())},
                              {"source", "shoulder-sim"}, {"seed", seed}};
  j.update(track_json(r));
  j["fault"] = r.fault;
  const std::string path = r.csv_path.substr(0, r.csv_path.size() - 4) + ".json";
  std::ofstream f(path);
  f << j.dump(2) << '\n';
  if (!f) throw hasel::IoError("cannot write run file '" + path + "'");
}

// The figure through the Python package's plot (hasel-plot; docs/DATA.md), with its stubs from this
// build tree (bin/../python).
void plot(const std::string& csv) {
  const std::string png = csv.substr(0, csv.size() - 4) + ".png";
  std::error_code ec;
  const auto build = std::filesystem::read_symlink("/proc/self/exe", ec).parent_path().parent_path();
  const std::string cmd = "PYTHONPATH='" HASEL_SOURCE_DIR "/clients/python:" + build.string() +
                          "/python' /usr/bin/python3 -m hasel_shoulder.cli plot '" + csv + "' -o '" + png + "' > /dev/null 2>&1";
  if (std::system(cmd.c_str()) != 0) std::cerr << "warning: could not plot " << csv << " (matplotlib missing?)\n";
}

void print_table1(const std::vector<ex::Table1Result>& t) {
  std::printf("Table I (5 kV step)   load   sim mm   paper mm   error\n");
  for (const auto& r : t)
    std::printf("  %-10s        %4.0f g  %7.3f  %8.2f   %+5.2f %%\n", r.actuator.c_str(), r.load_g, r.displacement_mm,
                r.paper_displacement_mm, r.error_pct);
}

/// CLI11's Range lets NaN through (every comparison with it is false): an outside test ran
/// `--calibration-cone-deg nan` as the default. The number must be finite and in [lo, hi].
CLI::Validator finite_in(double lo, double hi) {
  auto g = [](double x) {
    char b[32];
    std::snprintf(b, sizeof b, "%g", x);
    return std::string(b);
  };
  const std::string range = "[" + g(lo) + ", " + g(hi) + "]";
  return CLI::Validator(
      [lo, hi, range](std::string& s) -> std::string {
        double v = 0.0;
        try {
          std::size_t used = 0;
          v = std::stod(s, &used);
          if (used != s.size()) return "'" + s + "' is not a number";
        } catch (const std::exception&) {
          return "'" + s + "' is not a number";
        }
        if (!std::isfinite(v) || v < lo || v > hi)
          return s + " must be a finite number in " + range;
        return "";
      },
      "FINITE in " + range);
}

int run(const std::string& cmd, const Options& o) {
  const auto rc = hasel::rig::load_rig_config(o.config);
  const std::uint64_t seed = o.seed_given ? o.seed : rc.sim_seed;
  auto cfg = ex::protocol_config_from(rc, seed);
  cfg.software_version = hasel::version();  // the fitted estimators' provenance
  cfg.out_dir = (cmd == "track" || cmd == "paper") ? o.out : "";
  auto& sensing = cfg.rig.sensing;
  sensing.excitation_reference_sampled = !o.no_excitation_reference;
  sensing.generator_detune_fraction = o.detune_fraction;
  sensing.generator_drift_fraction = o.drift_fraction;
  sensing.generator_drift_period_s = o.drift_period_s;
  // The flag, or the config's rig.sensing.refer_to_nominal_frequency (protocol_config_from set it).
  if (o.refer_to_nominal_frequency) {
    cfg.lockin.refer_to_frequency_Hz = sensing.excitation_frequency_Hz;
    cfg.lockin.circuit_gain = sensing.ina_gain;
  }
  const bool refer = cfg.lockin.refer_to_frequency_Hz > 0.0;
  if (o.calibration_cone_deg > 0.0) cfg.calibration = ex::CalibrationCoverage::of(o.calibration_cone_deg);
  if (o.calibration_hops >= 0) cfg.calibration.hops = o.calibration_hops;
  nlohmann::ordered_json j;
  j["seed"] = seed;
  if (o.calibration_cone_deg > 0.0 || o.calibration_hops >= 0)
    j["calibration"] = {{"cone_deg", cfg.calibration.cone_deg}, {"hops_cone_deg", cfg.calibration.hops_cone_deg},
                        {"hops", cfg.calibration.hops}};
  // Only when asked for, so the default run's JSON stays byte-identical.
  if (o.no_excitation_reference || o.detune_fraction != 0.0 || o.drift_fraction != 0.0 || refer)
    j["excitation"] = {{"reference_sampled", !o.no_excitation_reference},
                       {"refer_to_nominal_frequency", refer},
                       {"detune_fraction", o.detune_fraction},
                       {"drift_fraction", o.drift_fraction},
                       {"drift_period_s", o.drift_period_s}};
  double sim_s = 0.0;
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<ex::TrackResult> tracks;

  if (cmd == "table1" || cmd == "paper") {
    const auto t = ex::run_table1(cfg);
    j["table1"] = table1_json(t);
    if (!o.json) print_table1(t);
  }
  if (cmd == "open-loop" || cmd == "paper") {
    const auto r = ex::run_open_loop(cfg);
    sim_s += r.simulated_s;
    j["open_loop_range_deg"] = {{"phi", r.phi_peak_to_peak_deg}, {"theta", r.theta_peak_to_peak_deg}};
    if (!o.json) std::printf("Open-loop range (5.5 kV, 3 Hz): phi %.1f deg, theta %.1f deg peak to peak\n",
                             r.phi_peak_to_peak_deg, r.theta_peak_to_peak_deg);
  }
  if (cmd == "calibrate" || cmd == "track" || cmd == "paper") {
    std::vector<ex::TrackCombo> combos;
    if (cmd == "track") combos.push_back({o.trajectory, parse_feedback(o.feedback), parse_controller(o.controller)});
    if (cmd == "paper") combos = ex::paper_combos();
    auto run = ex::run_protocol_tracks(cfg, combos, o.extra_lag_ms * 1e-3);
    sim_s += run.simulated_s;
    const auto& cal = run.cal;
    j["estimator"] = model_json(cal.lockin_model);
    if (!cal.phase_faults.empty()) {  // only then, so that a clean run's JSON stays as it was
      j["calibration_phase_faults"] = cal.phase_faults;
      if (!o.json)
        for (const auto& f : cal.phase_faults) std::printf("Calibration phase %s\n", f.c_str());
    }
    if (!o.json)
      std::printf("Estimator (calibration only, chunked 80/20 split): lock-in test RMSE phi %.3f theta %.3f deg, "
                  "R2 %.5f\n",
                  cal.lockin_model.metrics().test_rmse_phi_deg, cal.lockin_model.metrics().test_rmse_theta_deg,
                  cal.lockin_model.metrics().r2);
    if (!o.out.empty() && cmd == "calibrate") {
      std::filesystem::create_directories(o.out);
      cal.lockin_model.save(o.out + "/estimator-lock-in.json");
      cal.paper_model.save(o.out + "/estimator-paper.json");
    }
    j["estimator_paper"] = model_json(cal.paper_model);
    auto arr = nlohmann::ordered_json::array();
    for (auto& t : run.tracks) {
      arr.push_back(track_json(t));
      tracks.push_back(std::move(t));
    }
    if (!arr.empty()) j["tracking"] = arr;
  }
  if (cmd == "fault") {
    const auto script = hasel::drivers::sim::FaultScript::load(o.script);
    const auto cal = ex::run_calibration(cfg);
    auto c2 = cfg;
    c2.out_dir = o.out;
    const auto r = ex::run_fault_script(c2, cal, script, parse_feedback(o.feedback));
    j["fault"] = {{"script", o.script}, {"code", r.fault},
                  {"channel", r.channel >= 0 ? nlohmann::ordered_json(std::string(hasel::kChannelNames[static_cast<std::size_t>(r.channel)]))
                                             : nlohmann::ordered_json(nullptr)},
                  {"response", r.response}, {"injected_s", r.injected_s}, {"detected_s", r.detected_s},
                  {"detection_ticks", r.detection_ticks}, {"zero_commanded_ticks", r.zero_commanded_ticks},
                  {"hv_below_60V_s", r.hv_below_60V_s}, {"watchdog_trip_ms", r.watchdog_trip_ms},
                  {"safety_log", r.log_path}};
    if (!o.json)
      std::printf("%s: latched %s%s%s (%s) %d ticks after injection; 0 kV commanded %d ticks after detection; "
                  "HV below 60 V %.3f s after detection%s\n",
                  o.script.c_str(), r.fault.c_str(), r.channel >= 0 ? " on " : "",
                  r.channel >= 0 ? std::string(hasel::kChannelNames[static_cast<std::size_t>(r.channel)]).c_str() : "",
                  r.response.c_str(), r.detection_ticks, r.zero_commanded_ticks, r.hv_below_60V_s,
                  r.watchdog_trip_ms >= 0 ? (", watchdog tripped at " + std::to_string(r.watchdog_trip_ms) + " ms").c_str() : "");
    if (r.fault == "none") {
      if (o.json) std::cout << j.dump(2) << '\n';
      std::cerr << "shoulder-sim: the script caused no fault\n";
      return 3;
    }
  }
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!o.no_timing) {
    j["simulated_s"] = sim_s;
    j["wall_s"] = wall_s;
    j["realtime_factor"] = wall_s > 0 ? sim_s / wall_s : 0.0;
  }
  if (o.json) {
    std::cout << j.dump(2) << '\n';
  } else {
    if (!tracks.empty()) {
      std::printf("\nTracking RMSE, task space (mm)   simulated  paper reported\n");
      for (const auto& r : tracks) {
        std::printf("  %-10s %-12s %-6s %8.3f", r.trajectory.c_str(), r.feedback.c_str(), r.controller.c_str(), r.rmse_mm);
        if (r.paper_rmse_mm > 0) std::printf("  %8.3f", r.paper_rmse_mm);
        if (r.fault != "none") std::printf("  fault %s at %.2f s", r.fault.c_str(), r.fault_t_s);
        std::printf("\n");
      }
      for (const auto& r : tracks) {
        if (r.trajectory != "spiral") continue;
        std::printf("\nBy angle from rest (reference up to %.1f deg): RMSE vs the true tip, mm\n", r.max_reference_deg);
        std::printf("  band        reference  estimate   ticks\n");
        for (const auto& b : r.cone_bands)
          std::printf("  %4.0f-%-4.0f  %9.3f %9.3f %7zu\n", b.from_deg, b.to_deg, b.reference_vs_truth.mm,
                      b.estimate_vs_truth.mm, b.reference_vs_truth.samples);
      }
    }
    if (!o.no_timing && sim_s > 0)
      std::printf("\nSimulated %.1f s in %.2f s wall: realtime factor %.0f\n", sim_s, wall_s, sim_s / wall_s);
  }
  for (const auto& r : tracks)
    if (!r.csv_path.empty()) write_run_meta(r, cfg.rig.seed);
  if (!o.no_plots)
    for (const auto& r : tracks)
      if (!r.csv_path.empty()) plot(r.csv_path);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"shoulder-sim: the paper's experiment on the simulated rig, in virtual time"};
  app.require_subcommand(1, 1);
  app.fallthrough();
  Options o;
  app.add_option("--config", o.config, "rig configuration (YAML)")->check(CLI::ExistingFile);
  auto* seed_opt = app.add_option("--seed", o.seed, "seed of the simulated rig and its noise (overrides sim.seed)")
                       ->check(CLI::Validator(
                           [](std::string& v) -> std::string {
                             // Digits that fit 64 bits: CLI11 alone took -1 and 2^64 as 2^64 - 1 (an outside test).
                             if (v.empty() || v.find_first_not_of("0123456789") != std::string::npos)
                               return "--seed = " + v + ": must be a non-negative integer";
                             try {
                               (void)std::stoull(v);
                             } catch (const std::out_of_range&) {
                               return "--seed = " + v + ": must be below 2^64";
                             }
                             return {};
                           },
                           "UINT"));
  app.add_flag("--json", o.json, "print one JSON object instead of tables");
  app.add_flag("--no-timing", o.no_timing, "leave out wall-clock figures (the JSON is then byte-identical per seed)");
  app.add_flag("--no-plots", o.no_plots, "do not render PNG figures");
  app.add_option("--out", o.out, "directory for run files (CSV, PNG, estimator JSON)");
  app.add_flag("--no-excitation-reference", o.no_excitation_reference,
               "the DAQ is not told the excitation (the paper's rig): the lock-in tracks the carrier");
  app.add_option("--detune", o.detune_fraction, "the generator runs at nominal x (1 + this), e.g. 0.005")
      ->check(finite_in(-0.05, 0.05));
  app.add_option("--drift", o.drift_fraction, "slow sinusoidal frequency drift of the generator, amplitude as a fraction")
      ->check(finite_in(-0.05, 0.05));
  app.add_option("--drift-period-s", o.drift_period_s, "period of that drift, s")->check(finite_in(0.1, 1e6));
  app.add_flag("--refer-to-nominal-frequency", o.refer_to_nominal_frequency,
               "the lock-in refers each amplitude to the nominal carrier frequency through eq. 1");
  app.add_option("--calibration-cone-deg", o.calibration_cone_deg,
                 "how far from rest the calibration path goes, deg (default 45: the whole workspace cone)")
      ->check(finite_in(10.0, 45.0));
  app.add_option("--calibration-hops", o.calibration_hops,
                 "random hops, 4 s apart, in the calibration's phase D (default 80)")
      ->check(CLI::Range(0, 1000));
  app.add_subcommand("table1", "Table I on the simulated single-HASEL test rig");
  app.add_subcommand("open-loop", "open-loop range test: 5.5 kV, 3 Hz, antiphase pair");
  app.add_subcommand("calibrate", "record the calibration sequence and fit the estimators");
  auto* track = app.add_subcommand("track", "calibrate, then track one trajectory");
  track->add_option("--trajectory", o.trajectory, "lemniscate | star | spiral (to the cone's edge; its error by 5 deg band)");
  track->add_option("--feedback", o.feedback, "mocap | self-sensing");
  track->add_option("--controller", o.controller, "paper | ff-pi");
  track->add_option("--extra-lag-ms", o.extra_lag_ms,
                    "perturb the plant: a second hydraulic lag of this many ms in every HASEL (0: the paper's plant)")
      ->check(finite_in(0.0, 1000.0));
  app.add_subcommand("paper", "the whole protocol");
  ex::SweepCliOptions sw;
  auto* sweep = app.add_subcommand("sweep", "the paper protocol over seeds and sim.plant overrides, on every core");
  sweep->add_option("--seeds", sw.seeds, "seeds of the simulated rigs, e.g. 1-20 or 1,3,5-7");
  sweep->add_option("--set", sw.sets,
                    "KEY=V1,V2,...: a sim.plant override's values (docs/SIMULATED_RIG.md); several --set make a grid");
  sweep->add_option("--jobs", sw.jobs, "parallel runs (0: every core)")->check(CLI::Range(0u, 256u));
  sweep->add_option("--json-out", sw.json_path, "write the summary and every run as JSON here");
  sweep->add_option("--csv-out", sw.csv_path, "write one CSV row per run here");
  bool no_progress = false;
  sweep->add_flag("--no-progress", no_progress, "no progress bar on stderr");
  auto* fault = app.add_subcommand("fault", "inject a fault script into a running rig and measure the response");
  fault->add_option("--script", o.script, "fault script (see drivers/sim/fault_script.h)")->required()->check(CLI::ExistingFile);
  fault->add_option("--feedback", o.feedback, "mocap | self-sensing");
  hasel::add_version_flag(app, "shoulder-sim");
  CLI11_PARSE(app, argc, argv);
  o.seed_given = seed_opt->count() > 0;
  try {
    if (app.get_subcommands().front() == sweep) {
      sw.config = o.config;
      sw.json = o.json;
      sw.progress = !no_progress;
      return ex::run_sweep_command(sw);
    }
    return run(app.get_subcommands().front()->get_name(), o);
  } catch (const hasel::Error& e) {
    std::cerr << "shoulder-sim: " << e.what() << '\n';
    return 2;
  }
}
