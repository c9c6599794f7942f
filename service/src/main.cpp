// shoulderd: owns the rig (the simulated rig by default) and serves hasel.shoulder.v1.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <spdlog/spdlog.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <spdlog/sinks/stdout_color_sinks.h>

#include <CLI/CLI.hpp>
#include <charconv>
#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>

#include "hasel/common/signals.h"
#include "hasel/common/error.h"
#include "hasel/common/loopback.h"
#include "hasel/drivers/daqmx/daqmx_backend.h"
#include "hasel/rig/rig_config.h"
#include "hasel/service/grpc_service.h"
#include "hasel/service/parse_errors.h"
#include "hasel/service/rig_lock.h"
#include "hasel/version/command_line.h"
#include "hasel/version/version.h"

namespace {
using hasel::is_loopback;

/// The runs directory before anything slow: it must exist (or be creatable) and take a file,
/// else shoulderd stops here with the reason instead of after calibration.
void check_runs_dir(const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw hasel::IoError(hasel::field_message("--runs-dir", dir, "cannot be created: " + ec.message()));
  if (!std::filesystem::is_directory(dir, ec))
    throw hasel::IoError(hasel::field_message("--runs-dir", dir, "is not a directory"));
  const std::string probe = dir + "/.shoulderd-write-test";
  std::FILE* f = std::fopen(probe.c_str(), "w");
  const int err = errno;
  if (f == nullptr || std::fputs("ok\n", f) < 0 || std::fclose(f) != 0)
    throw hasel::IoError(hasel::field_message("--runs-dir", dir, std::string("is not writable: ") + std::strerror(err)));
  std::filesystem::remove(probe, ec);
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
              feedback = "self-sensing", timing_profile;
  std::string tokens, tls_cert, tls_key, tls_client_ca;
  double time_scale = 1.0;
  int loop_cpu = -1;
  bool insecure = false, reflection = false;
  app.add_option("--config", config, "rig configuration (YAML)")->check(CLI::ExistingFile);
  app.add_option("--listen", listen, "HOST:PORT; port 0 picks a free port and prints it");
  app.add_option("--time-scale", time_scale, "simulated rig only: simulated seconds per wall second (1..1000)");
  app.add_option("--loop-cpu", loop_cpu, "pin the real-time loop thread to this CPU (-1: no pinning)")
      ->check(CLI::Range(-1, 1023));
  app.add_option("--timing-profile", timing_profile,
                 "standard (a stock kernel) | strict (a PREEMPT_RT host): overrides the config's safety.timing_profile and its timing keys")
      ->check(CLI::IsMember({"standard", "strict"}));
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
  hasel::add_version_flag(app, "shoulderd");
  // A bad flag exits 2 naming it (docs/SERVICE.md); --help and --version exit 0.
  if (const auto rc = hasel::parse_command_line(app, argc, argv, "shoulderd")) return *rc;

  // Signals are handled by sigwait on the main thread: block them before any thread starts.
  sigset_t sigs = hasel::block_termination_signals();
  // Logs go to stderr (docs/SERVICE.md); stdout carries only the "listening on" line.
  spdlog::set_default_logger(spdlog::stderr_color_mt("shoulderd"));
  hasel::service::install_protobuf_log_handler();  // rate-limited: clients can trigger these
  spdlog::info("shoulderd {}", hasel::version());

  try {
    const auto colon = listen.rfind(':');
    hasel::require(colon != std::string::npos && colon + 1 < listen.size(), "--listen", listen, "expected HOST:PORT");
    const std::string host = listen.substr(0, colon);
    {
      // The port as a whole decimal number in [0, 65535]: gRPC wrapped 99999 to 34463 and took
      // 65536 for "any free port", and shoulderd served there without a word (an outside test).
      const std::string p = listen.substr(colon + 1);
      unsigned long v = 0;
      const auto r = std::from_chars(p.data(), p.data() + p.size(), v);
      hasel::require(r.ec == std::errc() && r.ptr == p.data() + p.size() && v <= 65535, "--listen", listen,
                     "the port must be a whole number in [0, 65535] (0: any free port)");
    }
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
    auto rc = hasel::rig::load_rig_config(config);
    if (!timing_profile.empty()) {
      rc.timing_profile = timing_profile == "strict" ? hasel::safety::TimingProfile::kStrict : hasel::safety::TimingProfile::kStandard;
      hasel::safety::apply_timing_profile(rc.thresholds, rc.timing_profile);
    }
    spdlog::info("timing profile {}: {} missed periods in a row or {} within {} s fault; watchdog {} ms",
                 hasel::safety::to_string(rc.timing_profile), rc.thresholds.deadline_misses_to_fault,
                 rc.thresholds.deadline_misses_in_window, rc.thresholds.deadline_window_s, rc.thresholds.watchdog_stale_s * 1e3);
    hasel::service::RuntimeConfig cfg;
    cfg.protocol = hasel::experiments::protocol_config_from(rc, rc.sim_seed);
    cfg.protocol.software_version = hasel::version();  // GetInfo, meta.json, the estimators' provenance
    cfg.time_scale = time_scale;
    cfg.loop_cpu = loop_cpu;
    cfg.timing_profile = rc.timing_profile;
    cfg.runs_dir = runs_dir;
    cfg.deadman_s = rc.deadman_s;
    cfg.recording_flush_s = rc.recording_flush_s;
    cfg.motion_limits = rc.motion_limits;
    cfg.teleop = rc.teleop;
    cfg.event_history_max_events = rc.event_history_max_events;
    cfg.event_history_max_bytes = rc.event_history_max_bytes;
    cfg.mocap = rc.mocap;
    cfg.sim_plant = rc.sim_plant;
    if (feedback == "mocap") cfg.feedback = hasel::rig::Feedback::kMocap;
    else if (feedback != "self-sensing")
      throw hasel::InvalidArgument(hasel::field_message("--feedback", feedback, "expected mocap or self-sensing"));

    // Before the slow calibration: the runs directory, then the rig's lock.
    check_runs_dir(runs_dir);
    const hasel::service::RigLock rig_lock(rc.lock_file.empty() ? runs_dir + "/rig.lock" : rc.lock_file);
    spdlog::info("rig lock '{}' held", rig_lock.path());
    // The backend: the simulated rig (built by the runtime) or the paper's rig on NI-DAQmx.
    std::unique_ptr<hasel::drivers::RigBackend> backend;
    if (rc.backend == hasel::rig::Backend::kDaqmx) {
      backend = std::make_unique<hasel::drivers::daqmx::DaqmxBackend>(*rc.daqmx);
      spdlog::info("backend daqmx: library '{}'; a nominal start-up model (self-sensing is refused until Calibrate "
                   "has fitted this rig)", rc.daqmx->library);
    } else {
      spdlog::info("backend sim: calibrating the simulated rig in virtual time");
    }
    hasel::service::Runtime runtime(cfg, std::move(backend));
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
    // Let clients ping as often as every 5 s (the Python client pings every 10 s) without calls
    // in flight, so a dead link is noticed before the next command: gRPC's default would answer
    // such pings with GOAWAY after two.
    builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000);
    // gRPC sets SO_REUSEPORT by default: a second shoulderd on the same port would then share it
    // and clients would reach either rig at random. A taken port is refused.
    builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
    // gRPC's default 8 KiB metadata limit answered a longer token by dropping the connection;
    // up to 64 KiB reaches authorize(), which refuses a token over 4 KiB with UNAUTHENTICATED.
    builder.AddChannelArgument(GRPC_ARG_MAX_METADATA_SIZE, 64 * 1024);
    // A request that does not parse: INVALID_ARGUMENT with a message (parse_errors.h).
    {
      std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> interceptors;
      interceptors.push_back(hasel::service::make_parse_error_interceptor_factory());
      builder.experimental().SetInterceptorCreators(std::move(interceptors));
    }
    auto server = builder.BuildAndStart();
    if (!server || port == 0) throw hasel::IoError("cannot listen on " + listen + " (the port is taken, or the address is not local)");
    service.set_health(server->GetHealthCheckService());
    // The bound address (port 0 picks one): the log must say where shoulderd actually listens.
    spdlog::info("serving {}:{} ({}{}, {}), reflection {}", host, port, tls ? "TLS" : "plaintext",
                 tls_client_ca.empty() ? "" : " + client certificates", tokens.empty() ? "no tokens: local operators" : "tokens",
                 reflection ? "on" : "off");
    std::printf("listening on %s:%d\n", host.c_str(), port);
    std::fflush(stdout);

    int sig = 0;
    sigwait(&sigs, &sig);
    spdlog::info("signal {}: ramping down", sig);
    service.stop_work();       // abandons a validation in flight; queued requests answer UNAVAILABLE
    runtime.stop();            // ramps HV down through the loop, then stops it
    service.finish_streams();  // every stream ends with a status
    server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
    return 0;
  } catch (const hasel::Error& e) {
    std::cerr << "shoulderd: " << e.what() << '\n';
    return 2;
  } catch (const std::exception& e) {  // e.g. std::filesystem_error: a clean exit, never an abort
    std::cerr << "shoulderd: " << e.what() << '\n';
    return 2;
  }
}
