// shoulderctl: the hasel-shoulder rig from the command line (docs/CLI.md).
//
// Read commands (info, status, watch, stream, faults, runs, config get) need only an observer
// token. Commands that move the rig take the lease for as long as they run, heartbeat it, and
// on leaving (normally, on an error, or on Ctrl-C) cancel, disarm and release it: a shell script
// never leaves the rig energized by accident.
//
// main() builds the app, registers the subcommands (commands.h), parses and runs the one given.
#include <CLI/CLI.hpp>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <mutex>
#include <string>
#include <thread>

#include "commands.h"
#include "hasel/common/signals.h"
#include "hasel/version/command_line.h"
#include "number_option.h"

using namespace hasel::cli;  // this file is the CLI's main()

namespace {

/// Ctrl-C and SIGTERM: a watcher thread cancels the blocking call; commands then clean up.
void watch_termination_signals() {
  sigset_t sigs = hasel::block_termination_signals();
  std::thread([sigs]() mutable {
    int sig = 0;
    sigwait(&sigs, &sig);
    g_interrupted = true;
    std::lock_guard<std::mutex> l(g_ctx_mu);
    if (g_ctx != nullptr) g_ctx->TryCancel();
  }).detach();
}

void add_global_options(CLI::App& app, Options& o) {
  if (const char* t = std::getenv("HASEL_SHOULDER_TOKEN")) o.token = t;
  app.add_option("--target", o.target, "shoulderd's HOST:PORT")->capture_default_str();
  app.add_option("--token", o.token, "bearer token (default: $HASEL_SHOULDER_TOKEN)");
  app.add_option("--tls-ca", o.tls_ca, "TLS: the CA that signed the server's certificate (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-cert", o.tls_cert, "mTLS: client certificate (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-key", o.tls_key, "mTLS: client key (PEM)")->check(CLI::ExistingFile);
  app.add_option("--timeout", o.timeout_s, "seconds per call, in (0, 3600]")
      ->capture_default_str()
      ->check(number_in(kTimeoutRange, "SECONDS"));  // it becomes each call's deadline (Client::prepare)
  app.add_flag("--json", o.json, "machine-readable output (read commands and results)");
}

}  // namespace

int main(int argc, char** argv) {
  watch_termination_signals();

  CLI::App app{"shoulderctl: the hasel-shoulder rig from the command line (docs/CLI.md)"};
  app.require_subcommand(1);
  // The global options (--json, --target, ...) also after the command: `shoulderctl status --json`.
  // Set before the subcommands are added, which inherit it (CLI11).
  app.fallthrough();
  Options o;
  add_global_options(app, o);
  hasel::add_version_flag(app, "shoulderctl");  // exits 0 before the subcommand is required

  // In the order --help lists them.
  WatchOptions watch_o;
  ArmOptions arm_o;
  EStopOptions estop_o;
  ResetOptions reset_o;
  RunOptions run_o;
  CalibrateOptions calibrate_o;
  StreamOptions stream_o;
  FaultsOptions faults_o;
  RunsDownloadOptions runs_download_o;
  ConfigSetOptions config_set_o;
  InjectOptions inject_o;
  JogOptions jog_o;
  auto* info = add_info(app);
  auto* status = add_status(app);
  auto* watch = add_watch(app, watch_o);
  auto* arm_cmd = add_arm(app, arm_o);
  auto* disarm = add_disarm(app);
  auto* estop = add_estop(app, estop_o);
  auto* reset = add_reset(app, reset_o);
  auto* cancel = add_cancel(app);
  auto* run = add_run(app, run_o);
  auto* calibrate = add_calibrate(app, calibrate_o);
  auto* stream = add_stream(app, stream_o);
  auto* faults = add_faults(app, faults_o);
  const auto runs = add_runs(app, runs_download_o);
  const auto config = add_config(app, config_set_o);
  auto* inject = add_inject(app, inject_o);
  auto* jog = add_jog(app, jog_o);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? kOk : kUsage;
  }

  try {
    Client c(o);
    int rc = kFinished;
    if (info->parsed()) rc = cmd_info(c, o);
    else if (status->parsed()) rc = cmd_status(c, o);
    else if (watch->parsed()) rc = cmd_watch(c, o, watch_o);
    else if (arm_cmd->parsed()) rc = cmd_arm(c, arm_o);
    else if (disarm->parsed()) rc = cmd_disarm(c);
    else if (estop->parsed()) rc = cmd_estop(c, estop_o);
    else if (reset->parsed()) rc = cmd_reset(c, reset_o);
    else if (cancel->parsed()) rc = cmd_cancel(c);
    else if (run->parsed()) rc = cmd_run(c, o, run_o);
    else if (calibrate->parsed()) rc = cmd_calibrate(c, o, calibrate_o);
    else if (stream->parsed()) rc = cmd_stream(c, stream_o);
    else if (faults->parsed()) rc = cmd_faults(c, o, faults_o);
    else if (runs.list->parsed()) rc = cmd_runs_list(c, o);
    else if (runs.download->parsed()) rc = cmd_runs_download(c, runs_download_o);
    else if (config.get->parsed()) rc = cmd_config_get(c, o);
    else if (config.set->parsed()) rc = cmd_config_set(c, o, config_set_o);
    else if (inject->parsed()) rc = cmd_inject(c, inject_o);
    else if (jog->parsed()) rc = cmd_jog(c, o, jog_o);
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
