// qtm-sim: a simulated Qualisys Track Manager RT server (drivers/sim/qtm_server.h) streaming one rigid
// body's scripted motion at 150 Hz.
//   build/bin/qtm-sim --port BASE [--body NAME] [--motion still|circle] [--radius-mm R] [--period-s T]
//                     [--max-version N] [--rate-Hz F] [--nan] [--freeze] [--drop-every N] [--split-bytes]
//                     [--interleave-events] [--error-on-connect] [--close-after-s S]
// It listens on BASE+1 (little-endian) and BASE+2 (big-endian); --port 0 picks a free pair that keeps
// that layout. It prints "listening on HOST:PORT" for the little-endian port (base+1), and serves
// until SIGINT/SIGTERM. Its camera clock runs at --rate-Hz from the start and numbers every frame
// from 1 for every connection alike (docs/MOCAP.md, "The simulated QTM server").
#include <CLI/CLI.hpp>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <numbers>
#include <thread>

#include "hasel/common/signals.h"
#include "hasel/common/error.h"
#include "hasel/drivers/sim/qtm_server.h"
#include "hasel/version/command_line.h"

int main(int argc, char** argv) {
  CLI::App app{"qtm-sim: a simulated Qualisys Track Manager RT server"};
  hasel::drivers::sim::QtmServerConfig cfg;
  std::string motion = "circle";
  double radius_mm = 20.0, period_s = 10.0, close_after_s = 0.0;
  int drop_every = 0;
  bool nan = false, freeze = false, split = false, events = false, error_on_connect = false;
  app.add_option("--port", cfg.base_port, "base port (listens on +1 little-endian, +2 big-endian); 0: free ports");
  app.add_option("--body", cfg.body_name, "the rigid body's name")->check(hasel::non_empty())->capture_default_str();
  app.add_option("--motion", motion, "still | circle")->check(CLI::IsMember({"still", "circle"}))->capture_default_str();
  app.add_option("--radius-mm", radius_mm, "circle radius, in [0, 1000]")->check(hasel::finite_in(0.0, 1000.0))->capture_default_str();
  app.add_option("--period-s", period_s, "circle period, in [0.01, 3600]")->check(hasel::finite_in(0.01, 3600.0))->capture_default_str();
  app.add_option("--max-version", cfg.max_version_minor, "highest protocol 1.N spoken (8..28): 1.8 to 1.N are accepted, others refused")->check(CLI::Range(8, 28))->capture_default_str();
  app.add_option("--rate-Hz", cfg.rate_Hz, "the camera rate")->check(hasel::finite_in(1.0, 10000.0))->capture_default_str();
  app.add_flag("--nan", nan, "send the body as not tracked");
  app.add_flag("--freeze", freeze, "repeat the first frame");
  app.add_option("--drop-every", drop_every, "drop every n-th frame")->check(CLI::NonNegativeNumber);
  app.add_flag("--split-bytes", split, "write every packet one byte at a time");
  app.add_flag("--interleave-events", events, "send Events between replies and frames");
  app.add_flag("--error-on-connect", error_on_connect, "answer a connection with an Error");
  app.add_option("--close-after-s", close_after_s, "close every connection after this many seconds, in [0, 86400] (0: never)")
      ->check(hasel::finite_in(0.0, 86400.0));
  hasel::add_version_flag(app, "qtm-sim");
  if (const auto rc = hasel::parse_command_line(app, argc, argv, "qtm-sim")) return *rc;  // bad flags exit 2

  sigset_t sigs = hasel::block_termination_signals();
  try {
    const bool circle = motion == "circle";
    hasel::drivers::sim::QtmServer server(cfg, [=](double t) {
      hasel::drivers::qtm::Body b;
      b.tracked = true;
      const double a = circle ? 2.0 * std::numbers::pi * t / period_s : 0.0;
      b.position_mm = Eigen::Vector3d(circle ? radius_mm * std::cos(a) : 0.0, circle ? radius_mm * std::sin(a) : 0.0, 1000.0);
      b.rotation << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
      return b;
    });
    auto& f = server.faults();
    f.nan = nan;
    f.freeze = freeze;
    f.drop_every_n = drop_every;
    f.split_bytes = split;
    f.interleave_events = events;
    f.error_on_connect = error_on_connect;
    server.start();
    std::printf("listening on 127.0.0.1:%u\n", static_cast<unsigned>(server.little_endian_port()));
    std::fflush(stdout);
    std::fprintf(stderr, "qtm-sim: base %u, little-endian %u, big-endian %u, body '%s', %s at %.0f Hz\n", server.base_port(),
                 server.little_endian_port(), server.big_endian_port(), cfg.body_name.c_str(), motion.c_str(), cfg.rate_Hz);
    if (close_after_s > 0.0) {
      std::thread([&f, close_after_s] {
        std::this_thread::sleep_for(std::chrono::duration<double>(close_after_s));
        f.close_now = true;
      }).detach();
    }
    int sig = 0;
    sigwait(&sigs, &sig);
    server.stop();
    return 0;
  } catch (const hasel::Error& e) {
    std::fprintf(stderr, "qtm-sim: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {  // e.g. a taken --port (Boost.Asio's bind): exit 2, never an abort
    std::fprintf(stderr, "qtm-sim: %s\n", e.what());
    return 2;
  }
}
