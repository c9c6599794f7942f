// info, status, watch and faults: the rig as it is, with an observer token.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>

#include "commands.h"
#include "number_option.h"

namespace hasel::cli {

namespace {

using json = nlohmann::ordered_json;

std::string vec(const pb::Vector3& v) {
  char b[64];
  std::snprintf(b, sizeof b, "%7.2f %7.2f %8.2f", v.x_mm(), v.y_mm(), v.z_mm());
  return b;
}

// A safety-log line's fields as text, "-" when absent or of another type: the log may come from an
// older shoulderd or a hand, and JSON writes a NaN value as null. (operator[] on a const json with
// a missing key is undefined behaviour, and value() throws when the key holds another type.)
std::string text_of(const json& j, const char* key) {
  const auto it = j.find(key);
  return it != j.end() && it->is_string() ? it->get<std::string>() : "-";
}

std::string number_of(const json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_number()) return "-";
  char b[32];
  std::snprintf(b, sizeof b, "%g", it->get<double>());
  return b;
}

/// The ticks between two updates of a state stream at rate_hz, as the server decimates
/// (StreamState: every tick at 0 or at the loop rate and above); 0 if the loop rate is unknown.
std::uint64_t ticks_per_update(double loop_rate_hz, double rate_hz) {
  if (!std::isfinite(loop_rate_hz) || loop_rate_hz <= 0) return 0;
  if (rate_hz <= 0 || rate_hz >= loop_rate_hz) return 1;
  // rate_hz is finite (--rate's check), but a tiny one (1e-300) puts the quotient beyond any
  // integer: llround's result is then unspecified. Such a stream shows no second update anyway.
  const double ticks = loop_rate_hz / rate_hz;
  if (!(ticks < 1e18)) return 0;
  return static_cast<std::uint64_t>(std::llround(ticks));
}

}  // namespace

CLI::App* add_info(CLI::App& app) {
  return app.add_subcommand("info", "versions, channels, geometry, rates, estimator, controller");
}

int cmd_info(const Client& c, const Options& o) {
  const auto m = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
  if (o.json) {
    std::cout << to_json(m) << "\n";
    return kFinished;
  }
  std::printf("%s %s, backend %s, time scale %g\n", m.api_version().c_str(), m.software_version().c_str(),
              m.backend().c_str(), m.time_scale());
  std::printf("loop %.0f Hz, sensing %.0f Hz, l_m %.1f mm, dead-man %.3f s\n", m.loop_rate_hz(), m.sensing_rate_hz(),
              m.l_m_mm(), m.deadman_s());
  std::printf("motion limits %.0f mm/s, %.0f mm/s^2; teleop: jerk %.0f mm/s^3, hold after %.2f s without a setpoint\n",
              m.motion_limits().max_speed_mm_per_s(), m.motion_limits().max_accel_mm_per_s2(),
              m.teleop().max_jerk_mm_per_s3(), m.teleop().hold_after_s());
  for (const auto& ch : m.channels())
    std::printf("  %-7s %-12s gain %6.0f V/V  limit %.2f kV  slew %.0f kV/s\n", ch.name().c_str(),
                ch.amplifier().c_str(), ch.amplifier_gain_v_per_v(), ch.limit_kv(), ch.slew_kv_per_s());
  for (const auto& d : m.devices())
    std::printf("  device %-8s %s: %s\n", d.name().c_str(), d.description().c_str(), d.role().c_str());
  std::printf("pacing: %s", m.daq_paced() ? "the DAQ's sample clock" : "the host clock");
  if (m.has_clock_alignment()) {
    const auto& a = m.clock_alignment();
    std::printf("; clocks: skew %lld samples (peak %lld, start gap %lld), %llu slips",
                static_cast<long long>(a.skew_samples()), static_cast<long long>(a.peak_skew_samples()),
                static_cast<long long>(a.start_gap_samples()), static_cast<unsigned long long>(a.slips()));
  }
  std::printf("; %llu device restarts by a reset%s; fault injection %s\n",
              static_cast<unsigned long long>(m.device_recoveries()), m.devices_restarting() ? " (one restarting now)" : "",
              m.fault_injection() ? "available" : "not available");
  std::printf("feedback %s, controller %s, estimator %s, test RMSE %.3f / %.3f deg, calibrated to %.1f deg from rest\n",
              m.feedback().c_str(), m.controller().c_str(),
              m.estimator_fitted() ? "fitted on this rig" : "NOT fitted on this rig (Calibrate)",
              m.estimator_test_rmse_phi_deg(), m.estimator_test_rmse_theta_deg(), m.estimator_covered_cone_deg());
  const auto& mc = m.mocap();
  if (mc.source() == "qtm")
    std::printf("mocap: qtm %s:%u%s, body '%s' over %s, %s; %llu frames, %llu untracked, %llu gaps, %llu lock-step waits%s%s\n",
                mc.host().c_str(), mc.port(), mc.simulated_qtm() ? " (the simulated rig's cameras)" : "",
                mc.body().c_str(), mc.transport().c_str(), mc.connected() ? "connected" : "NOT CONNECTED",
                static_cast<unsigned long long>(mc.frames()), static_cast<unsigned long long>(mc.untracked()),
                static_cast<unsigned long long>(mc.gaps()), static_cast<unsigned long long>(mc.lockstep_waits()),
                mc.last_error().empty() ? "" : "; last error: ", mc.last_error().c_str());
  else
    std::printf("mocap: %s at %.0f Hz\n", mc.source().c_str(), mc.rate_hz());
  const auto& rt = m.realtime();
  std::printf("timing: profile %s (%d missed periods in a row or %d in %g s fault, watchdog %.0f ms); %s%s%s, CPUs %s%s\n",
              rt.timing_profile().c_str(), rt.deadline_misses_to_fault(), rt.deadline_misses_in_window(),
              rt.deadline_window_s(), rt.watchdog_stale_s() * 1e3, rt.preempt_rt() ? "PREEMPT_RT" : "stock kernel",
              rt.sched_fifo() ? ", SCHED_FIFO" : ", no SCHED_FIFO", rt.mlockall() ? ", mlockall" : ", no mlockall",
              rt.cpu_affinity().c_str(), rt.pinned() ? " (pinned)" : "");
  std::printf("loop: %llu ticks, %llu late (%llu periods missed, longest %.1f ms), %llu watchdog trips at rest; "
              "wake-up p99 %.0f us max %.0f us, compute p99 %.0f us max %.0f us\n",
              static_cast<unsigned long long>(rt.ticks()), static_cast<unsigned long long>(rt.late_ticks()),
              static_cast<unsigned long long>(rt.missed_periods()), rt.longest_stall_s() * 1e3,
              static_cast<unsigned long long>(rt.watchdog_trips_at_rest()), rt.wake_jitter_p99_s() * 1e6,
              rt.wake_jitter_max_s() * 1e6, rt.compute_p99_s() * 1e6, rt.compute_max_s() * 1e6);
  std::printf("lease holder: %s\n", m.lease_holder().empty() ? "(none)" : m.lease_holder().c_str());
  return kFinished;
}

CLI::App* add_status(CLI::App& app) { return app.add_subcommand("status", "the newest state"); }

int cmd_status(const Client& c, const Options& o) {
  const auto s = c.state();
  if (o.json) {
    std::cout << to_json(s) << "\n";
  } else {
    std::printf("%s  tick %llu  t %.3f s  fault %s%s%s\n", state_name(s.state()),
                static_cast<unsigned long long>(s.sequence()), s.t_s(), s.latched_fault().c_str(),
                s.latched_fault_channel().empty() ? "" : " on ", s.latched_fault_channel().c_str());
    std::printf("kV %.3f %.3f %.3f %.3f\n", s.commanded_kv(0), s.commanded_kv(1), s.commanded_kv(2), s.commanded_kv(3));
  }
  return kFinished;
}

CLI::App* add_watch(CLI::App& app, WatchOptions& opt) {
  auto* watch = app.add_subcommand("watch", "a live view: state, reference vs estimate vs mocap, kV, faults, timing");
  watch->add_option("--rate", opt.rate, "updates per second of rig time, in [0, 10000] (0: every tick)")
      ->capture_default_str()
      ->check(number_in(kRateRange, "HZ"));
  watch->add_option("--count", opt.count, "stop after this many updates (0: until Ctrl-C)");
  return watch;
}

int cmd_watch(const Client& c, const Options& o, const WatchOptions& opt) {
  // The loop rate is the server's (rig.control_rate_Hz): the sequence is a tick count. Only the
  // text view shows dropped updates (--json prints the sequence).
  const std::uint64_t every =
      o.json ? 0
             : ticks_per_update(c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest()).loop_rate_hz(),
                                opt.rate);
  grpc::ClientContext ctx;
  c.prepare(ctx, false);
  ActiveCall a(&ctx);
  pb::StreamStateRequest req;
  req.set_rate_hz(opt.rate);
  auto r = c.stub().StreamState(&ctx, req);
  pb::RigState s;
  int n = 0;
  const bool tty = isatty(1) != 0;
  std::uint64_t last = 0, dropped = 0;
  while (r->Read(&s)) {
    // A slow client loses its oldest pending updates: k update periods since the last one is
    // k - 1 lost. Rounded down: the server sends the first tick at or after each period's end.
    if (last != 0 && every != 0 && s.sequence() > last) {
      const std::uint64_t periods = (s.sequence() - last) / every;
      if (periods > 1) dropped += periods - 1;
    }
    last = s.sequence();
    if (o.json) {
      // One line per tick, docs/DATA.md's names (as `status --json` and state.csv).
      std::cout << tick_json(s).dump() << "\n" << std::flush;
    } else {
      if (tty) std::printf("\x1b[H\x1b[2J");
      std::printf("%-9s tick %-9llu t %10.3f s   fault %s %s\n", state_name(s.state()),
                  static_cast<unsigned long long>(s.sequence()), s.t_s(), s.latched_fault().c_str(),
                  s.latched_fault_channel().c_str());
      std::printf("reference %s mm\nestimate  %s mm %s\nmocap     %s mm %s\n", vec(s.reference()).c_str(),
                  vec(s.estimate()).c_str(), s.estimate_in_range() ? "" : "(out of range)", vec(s.mocap()).c_str(),
                  s.mocap_valid() ? "" : "(no frame)");
      std::printf("kV        phi1 %5.2f  phi2 %5.2f  theta1 %5.2f  theta2 %5.2f\n", s.commanded_kv(0), s.commanded_kv(1),
                  s.commanded_kv(2), s.commanded_kv(3));
      std::printf("sensing V phi1 %5.3f  phi2 %5.3f  theta1 %5.3f  theta2 %5.3f\n", s.sensing_v(0), s.sensing_v(1),
                  s.sensing_v(2), s.sensing_v(3));
      std::printf("tick compute %.0f us, overruns %llu, dropped updates %s\n", s.tick_compute_s() * 1e6,
                  static_cast<unsigned long long>(s.overruns()),
                  every != 0 ? std::to_string(dropped).c_str() : "unknown (no loop rate)");
      std::fflush(stdout);
    }
    if (opt.count > 0 && ++n >= opt.count) {
      ctx.TryCancel();
      break;
    }
  }
  const auto st = r->Finish();
  if (g_interrupted) return kInterrupted;
  if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) throw RpcFailure{"StreamState", st};
  return kFinished;
}

CLI::App* add_faults(CLI::App& app, FaultsOptions& opt) {
  auto* faults = app.add_subcommand("faults", "the safety log (newest last)");
  faults->add_option("--max", opt.max_entries, "entries")->capture_default_str();
  faults->add_flag("--black-box", opt.black_box, "include the black box of each fault");
  return faults;
}

int cmd_faults(const Client& c, const Options& o, const FaultsOptions& opt) {
  pb::GetFaultLogRequest req;
  req.set_max_entries(opt.max_entries);
  req.set_include_black_box(opt.black_box);
  const auto m = c.call("GetFaultLog", &pb::Shoulder::Stub::GetFaultLog, req);
  if (o.json) {
    // A line that is not JSON (torn by a kill mid-write) parses as "discarded", which dump()
    // writes as <discarded>: the output would not be JSON. It is left out and counted on stderr.
    json arr = json::array();
    std::size_t skipped = 0;
    for (const auto& l : m.json_lines()) {
      auto j = json::parse(l, nullptr, false);
      if (j.is_discarded()) ++skipped;
      else arr.push_back(std::move(j));
    }
    std::cout << json{{"total_entries", m.total_entries()}, {"entries", arr}}.dump(2) << "\n";
    if (skipped != 0) {
      std::cout.flush();
      std::fprintf(stderr, "shoulderctl: faults: skipped %zu safety-log line%s that %s not JSON (torn by a kill?)\n",
                   skipped, skipped == 1 ? "" : "s", skipped == 1 ? "is" : "are");
    }
    return kFinished;
  }
  for (const auto& l : m.json_lines()) {
    const auto j = json::parse(l, nullptr, false);
    if (!j.is_object()) continue;  // a torn last line (after a kill), or not an entry at all
    const std::string kind = text_of(j, "kind");
    if (kind == "fault")
      std::printf("fault   %-18s %-7s value %s threshold %s (%s)\n", text_of(j, "code").c_str(),
                  text_of(j, "channel").c_str(), number_of(j, "value").c_str(), number_of(j, "threshold").c_str(),
                  text_of(j, "response").c_str());
    else
      std::printf("%-7s %s%s%s %s\n", kind.c_str(), j.contains("from") ? text_of(j, "from").c_str() : "",
                  j.contains("to") ? " -> " : "", j.contains("to") ? text_of(j, "to").c_str() : "",
                  j.contains("text") ? text_of(j, "text").c_str() : "");
  }
  std::printf("(%zu of %llu entries)\n", static_cast<std::size_t>(m.json_lines_size()),
              static_cast<unsigned long long>(m.total_entries()));
  return kFinished;
}

}  // namespace hasel::cli
