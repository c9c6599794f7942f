// shoulderd: owns the rig (the simulated rig by default) and serves hasel.shoulder.v1.
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <csignal>
#include <cstdio>
#include <iostream>

#include "hasel/common/error.h"
#include "hasel/rig/rig_config.h"
#include "hasel/service/grpc_service.h"

namespace {
bool is_loopback(const std::string& host) {
  return host == "127.0.0.1" || host == "localhost" || host == "[::1]" || host.rfind("127.", 0) == 0;
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"shoulderd: the hasel-shoulder rig service"};
  std::string config = HASEL_SOURCE_DIR "/config/sim-rig.yaml", listen = "127.0.0.1:50051", runs_dir = "runs",
              feedback = "self-sensing";
  double time_scale = 1.0;
  bool insecure = false;
  app.add_option("--config", config, "rig configuration (YAML)")->check(CLI::ExistingFile);
  app.add_option("--listen", listen, "HOST:PORT; port 0 picks a free port and prints it");
  app.add_option("--time-scale", time_scale, "simulated rig only: simulated seconds per wall second (1..1000)");
  app.add_option("--runs-dir", runs_dir, "directory for the safety log and recordings");
  app.add_option("--feedback", feedback, "mocap | self-sensing");
  app.add_flag("--insecure", insecure, "allow a non-loopback address without TLS and tokens");
  CLI11_PARSE(app, argc, argv);

  // Signals are handled by sigwait on the main thread: block them before any thread starts.
  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGINT);
  sigaddset(&sigs, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);

  try {
    const auto colon = listen.rfind(':');
    hasel::require(colon != std::string::npos && colon + 1 < listen.size(), "--listen", listen, "expected HOST:PORT");
    const std::string host = listen.substr(0, colon);
    if (!is_loopback(host) && !insecure)
      throw hasel::InvalidArgument(hasel::field_message(
          "--listen", listen, "a non-loopback address needs TLS and tokens, which this build does not serve yet; "
                              "pass --insecure to bind it anyway"));
    const auto rc = hasel::rig::load_rig_config(config);
    hasel::service::RuntimeConfig cfg;
    cfg.protocol = hasel::experiments::protocol_config_from(rc, rc.sim_seed);
    cfg.time_scale = time_scale;
    cfg.runs_dir = runs_dir;
    if (feedback == "mocap") cfg.feedback = hasel::rig::Feedback::kMocap;
    else if (feedback != "self-sensing")
      throw hasel::InvalidArgument(hasel::field_message("--feedback", feedback, "expected mocap or self-sensing"));

    spdlog::info("calibrating the simulated rig in virtual time");
    hasel::service::Runtime runtime(cfg);
    for (const auto& w : runtime.start()) spdlog::warn("real-time: {}", w);
    hasel::service::ShoulderService service(runtime);
    service.start_fanout();

    grpc::EnableDefaultHealthCheckService(true);
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort(listen, grpc::InsecureServerCredentials(), &port);
    builder.RegisterService(&service);
    builder.SetMaxReceiveMessageSize(4 * 1024 * 1024);
    // Notice dead peers: keepalive pings every 10 s, give up after 5 s without an answer.
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 10000);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 5000);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
    auto server = builder.BuildAndStart();
    if (!server || port == 0) throw hasel::IoError("cannot listen on " + listen);
    service.set_health(server->GetHealthCheckService());
    std::printf("listening on %s:%d\n", host.c_str(), port);
    std::fflush(stdout);

    int sig = 0;
    sigwait(&sigs, &sig);
    spdlog::info("signal {}: ramping down", sig);
    runtime.stop();            // ramps HV down through the loop, then stops it
    service.finish_streams();  // every stream ends with a status
    server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
    return 0;
  } catch (const hasel::Error& e) {
    std::cerr << "shoulderd: " << e.what() << '\n';
    return 2;
  }
}
