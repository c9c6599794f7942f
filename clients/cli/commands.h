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

}  // namespace hasel::cli
