#pragma once
// shoulderctl's subcommands (docs/CLI.md). Each has its options in a struct, an add_<name> that
// registers the subcommand and returns it, and a cmd_<name> that runs it once parsed. A command
// returns an exit code, or kFinished when it ran to its end. Read commands need only an observer
// token; a command that moves the rig holds a Lease while it runs, so leaving it, however it
// leaves, cancels, disarms and releases.
#include <cstdint>
#include <optional>
#include <string>

#include "cli_common.h"

namespace CLI {
class App;
}

namespace hasel::cli {

// commands_read.cpp: the rig as it is.
CLI::App* add_info(CLI::App& app);
int cmd_info(const Client& c, const Options& o);
CLI::App* add_status(CLI::App& app);
int cmd_status(const Client& c, const Options& o);

struct WatchOptions {
  double rate = 10;
  int count = 0;
};
CLI::App* add_watch(CLI::App& app, WatchOptions& opt);
int cmd_watch(const Client& c, const Options& o, const WatchOptions& opt);

struct FaultsOptions {
  std::uint32_t max_entries = 20;
  bool black_box = false;
};
CLI::App* add_faults(CLI::App& app, FaultsOptions& opt);
int cmd_faults(const Client& c, const Options& o, const FaultsOptions& opt);

// commands_runs.cpp: recordings, the server's and a fresh one.
struct StreamOptions {
  std::string csv_path;
  double duration_s = 10, rate_hz = 0;
};
CLI::App* add_stream(CLI::App& app, StreamOptions& opt);
int cmd_stream(const Client& c, const StreamOptions& opt);

struct RunsDownloadOptions {
  std::string run_id, file = "state.csv", out_path;
};
struct RunsCommands {
  CLI::App* list;
  CLI::App* download;
};
/// "runs", which needs one of "runs list" and "runs download".
RunsCommands add_runs(CLI::App& app, RunsDownloadOptions& opt);
int cmd_runs_list(const Client& c, const Options& o);
int cmd_runs_download(const Client& c, const RunsDownloadOptions& opt);

// commands_motion.cpp: the lifecycle (and e-stop, which needs no lease).
struct ArmOptions {
  double for_s = 0;
};
CLI::App* add_arm(CLI::App& app, ArmOptions& opt);
int cmd_arm(const Client& c, const ArmOptions& opt);
CLI::App* add_disarm(CLI::App& app);
int cmd_disarm(const Client& c);

struct EStopOptions {
  std::string reason;
};
CLI::App* add_estop(CLI::App& app, EStopOptions& opt);
int cmd_estop(const Client& c, const EStopOptions& opt);

struct ResetOptions {
  std::string reason;
};
CLI::App* add_reset(CLI::App& app, ResetOptions& opt);
int cmd_reset(const Client& c, const ResetOptions& opt);
CLI::App* add_cancel(CLI::App& app);
int cmd_cancel(const Client& c);

struct CalibrateOptions {
  double duration_s = 120;
  std::uint64_t seed = 1;
};
CLI::App* add_calibrate(CLI::App& app, CalibrateOptions& opt);
int cmd_calibrate(const Client& c, const Options& o, const CalibrateOptions& opt);

// commands_run.cpp: a trajectory.
struct RunOptions {
  std::string shape, file;
  double period_s = 0, half_width_mm = 0, half_height_mm = 0, outer_mm = 0, inner_mm = 0, radius_mm = 0, phi_rad = 0,
         theta_rad = 0, duration_s = 0;
  int repeats = 0;
  bool wait = false;
};
CLI::App* add_run(CLI::App& app, RunOptions& opt);
int cmd_run(const Client& c, const Options& o, const RunOptions& opt);

// commands_jog.cpp: live setpoints from the keyboard (Teleop).
struct JogOptions {
  double step_deg = 1.0, rate_hz = 50.0, max_deg = 40.0;
};
CLI::App* add_jog(CLI::App& app, JogOptions& opt);
int cmd_jog(const Client& c, const Options& o, const JogOptions& opt);

// commands_config.cpp: the feedback, the controller and its gains; the simulated rig's faults.
struct ConfigSetOptions {
  std::string feedback, controller;
  std::optional<double> kp, ki, lookahead, kd;
};
struct ConfigCommands {
  CLI::App* get;
  CLI::App* set;
};
/// "config", which needs one of "config get" and "config set".
ConfigCommands add_config(CLI::App& app, ConfigSetOptions& opt);
int cmd_config_get(const Client& c, const Options& o);
int cmd_config_set(const Client& c, const Options& o, const ConfigSetOptions& opt);

struct InjectOptions {
  std::string script;
  bool clear = false;
};
CLI::App* add_inject(CLI::App& app, InjectOptions& opt);
int cmd_inject(const Client& c, const InjectOptions& opt);

}  // namespace hasel::cli
