// shoulderd: owns the rig (the simulated rig by default) and serves hasel.shoulder.v1.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>

#include "hasel/common/signals.h"
#include "hasel/common/error.h"
#include "hasel/rig/rig_config.h"
#include "hasel/service/grpc_service.h"

namespace {
bool is_loopback(const std::string& host) {
  return host == "127.0.0.1" || host == "localhost" || host == "[::1]" || host.rfind("127.", 0) == 0;
}
/// Server reflection on or off. Linking libgrpc++_reflection registers its plugin for every server
/// at static-initialisation time, so "off" has to take it out again; "on" adds it if it is missing.
class ReflectionOption final : public grpc::ServerBuilderOption {
 public:
  explicit ReflectionOption(bool on) : on_(on) {}
  void UpdateArguments(grpc::ChannelArguments*) override {}
  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>* plugins) override {
    const std::string name = grpc::reflection::ProtoServerReflectionPlugin().name();
    auto it = std::find_if(plugins->begin(), plugins->end(), [&](const auto& p) { return p->name() == name; });
    if (!on_ && it != plugins->end()) plugins->erase(it);
    if (on_ && it == plugins->end()) plugins->push_back(std::make_unique<grpc::reflection::ProtoServerReflectionPlugin>());
  }

 private:
  bool on_;
};

std::string read_file(const std::string& flag, const std::string& path) {
  std::ifstream f(path);
  if (!f) throw hasel::IoError(flag + ": cannot read '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"shoulderd: the hasel-shoulder rig service"};
  std::string config = HASEL_SOURCE_DIR "/config/sim-rig.yaml", listen = "127.0.0.1:50051", runs_dir = "runs",
              feedback = "self-sensing";
  std::string tokens, tls_cert, tls_key, tls_client_ca;
  double time_scale = 1.0;
  int loop_cpu = -1;
  bool insecure = false, reflection = false;
  app.add_option("--config", config, "rig configuration (YAML)")->check(CLI::ExistingFile);
  app.add_option("--listen", listen, "HOST:PORT; port 0 picks a free port and prints it");
  app.add_option("--time-scale", time_scale, "simulated rig only: simulated seconds per wall second (1..1000)");
  app.add_option("--loop-cpu", loop_cpu, "pin the real-time loop thread to this CPU (-1: no pinning)")
      ->check(CLI::Range(-1, 1023));
  app.add_option("--runs-dir", runs_dir, "directory for the safety log and recordings");
  app.add_option("--feedback", feedback, "mocap | self-sensing");
  app.add_option("--tokens", tokens, "bearer tokens and roles (YAML); without it local clients are operators")
      ->check(CLI::ExistingFile);
  app.add_option("--tls-cert", tls_cert, "server certificate chain (PEM): serve TLS")->check(CLI::ExistingFile);
  app.add_option("--tls-key", tls_key, "server private key (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-client-ca", tls_client_ca, "require client certificates signed by this CA (mTLS)")
      ->check(CLI::ExistingFile);
  app.add_flag("--reflection", reflection, "serve gRPC server reflection (off by default)");
  app.add_flag("--insecure", insecure, "allow a non-loopback address without TLS and tokens");
  CLI11_PARSE(app, argc, argv);

  // Signals are handled by sigwait on the main thread: block them before any thread starts.
  sigset_t sigs = hasel::block_termination_signals();

  try {
    const auto colon = listen.rfind(':');
    hasel::require(colon != std::string::npos && colon + 1 < listen.size(), "--listen", listen, "expected HOST:PORT");
    const std::string host = listen.substr(0, colon);
    const bool tls = !tls_cert.empty() || !tls_key.empty();
    if (tls && (tls_cert.empty() || tls_key.empty()))
      throw hasel::InvalidArgument("--tls-cert and --tls-key: give both (got " +
                                   std::string(tls_cert.empty() ? "--tls-key" : "--tls-cert") + " only)");
    if (!tls_client_ca.empty() && !tls)
      throw hasel::InvalidArgument("--tls-client-ca: mTLS needs TLS; give --tls-cert and --tls-key too");
    if (!is_loopback(host) && !(tls && !tokens.empty()) && !insecure)
      throw hasel::InvalidArgument(hasel::field_message(
          "--listen", listen, std::string("a non-loopback address needs TLS (--tls-cert, --tls-key) and tokens (--tokens); "
                              "missing: ") + (tls ? "" : "TLS ") + (tokens.empty() ? "tokens " : "") +
                              "(pass --insecure to bind it anyway)"));
    auto auth = tokens.empty() ? hasel::service::Authenticator{} : hasel::service::Authenticator::from_file(tokens);
    if (!is_loopback(host) && tokens.empty()) spdlog::warn("--insecure: every client on {} is an operator", host);
    const auto rc = hasel::rig::load_rig_config(config);
    hasel::service::RuntimeConfig cfg;
    cfg.protocol = hasel::experiments::protocol_config_from(rc, rc.sim_seed);
    cfg.time_scale = time_scale;
    cfg.loop_cpu = loop_cpu;
    cfg.runs_dir = runs_dir;
    cfg.deadman_s = rc.deadman_s;
    cfg.motion_limits = rc.motion_limits;
    cfg.mocap = rc.mocap;
    if (feedback == "mocap") cfg.feedback = hasel::rig::Feedback::kMocap;
    else if (feedback != "self-sensing")
      throw hasel::InvalidArgument(hasel::field_message("--feedback", feedback, "expected mocap or self-sensing"));

    spdlog::info("calibrating the simulated rig in virtual time");
    hasel::service::Runtime runtime(cfg);
    for (const auto& w : runtime.start()) spdlog::warn("real-time: {}", w);
    hasel::service::ShoulderService service(runtime, std::move(auth));
    service.start_fanout();

    grpc::EnableDefaultHealthCheckService(true);
    std::shared_ptr<grpc::ServerCredentials> creds = grpc::InsecureServerCredentials();
    if (tls) {
      grpc::SslServerCredentialsOptions opts(tls_client_ca.empty()
                                                 ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                                 : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
      opts.pem_key_cert_pairs.push_back({read_file("--tls-key", tls_key), read_file("--tls-cert", tls_cert)});
      if (!tls_client_ca.empty()) opts.pem_root_certs = read_file("--tls-client-ca", tls_client_ca);
      creds = grpc::SslServerCredentials(opts);
    }
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort(listen, creds, &port);
    builder.RegisterService(&service);
    builder.SetOption(std::make_unique<ReflectionOption>(reflection));
    // 100 000 waypoints are ~3.3 MB on the wire; anything larger is refused by gRPC with
    // RESOURCE_EXHAUSTED before it reaches us.
    builder.SetMaxReceiveMessageSize(4 * 1024 * 1024);
    // Notice dead peers: keepalive pings every 10 s, give up after 5 s without an answer.
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 10000);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 5000);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
    auto server = builder.BuildAndStart();
    if (!server || port == 0) throw hasel::IoError("cannot listen on " + listen);
    service.set_health(server->GetHealthCheckService());
    spdlog::info("serving {} ({}{}, {}), reflection {}", listen, tls ? "TLS" : "plaintext",
                 tls_client_ca.empty() ? "" : " + client certificates", tokens.empty() ? "no tokens: local operators" : "tokens",
                 reflection ? "on" : "off");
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
