#include "metrics.h"

#include <sstream>

#include "tick_batch.h"

namespace hasel::web {
namespace {

std::string label_value(const std::string& v) {  // the text format's escaping
  std::string o;
  for (char c : v) {
    if (c == '\\' || c == '"')
      o += '\\', o += c;
    else if (c == '\n')
      o += "\\n";
    else
      o += c;
  }
  return o;
}

struct Writer {
  std::ostringstream o;
  void metric(const char* name, const char* type, const char* help, double v, const std::string& labels = "") {
    o << "# HELP " << name << ' ' << help << "\n# TYPE " << name << ' ' << type << '\n';
    sample(name, v, labels);
  }
  void head(const char* name, const char* type, const char* help) {
    o << "# HELP " << name << ' ' << help << "\n# TYPE " << name << ' ' << type << '\n';
  }
  void sample(const char* name, double v, const std::string& labels = "") {
    o << name;
    if (!labels.empty()) o << '{' << labels << '}';
    o << ' ' << v << '\n';
  }
};

}  // namespace

constexpr const char* kUpHelp = "1 when shoulderd answered GetInfo for this scrape";

std::string metrics_refused(const grpc::Status& st) {
  Writer w;
  w.o << "# GetInfo: " << code_name(st.error_code()) << ": " << st.error_message() << '\n';
  w.metric("hasel_up", "gauge", kUpHelp, 0);
  return w.o.str();
}

std::string metrics_text(const pb::RigInfo& info, const Feed::Stats& feed, std::size_t viewers) {
  Writer w;
  w.o.precision(9);
  w.metric("hasel_up", "gauge", kUpHelp, 1);
  w.metric("hasel_web_viewers", "gauge", "browsers receiving the live feed from this gateway", double(viewers));
  w.metric("hasel_web_feed_linked", "gauge", "1 while the gateway's StreamState is delivering", feed.state_linked ? 1 : 0);
  w.metric("hasel_web_ticks_relayed_total", "counter", "ticks the gateway relayed to its browsers", double(feed.ticks));
  w.metric("hasel_web_batches_total", "counter", "feed batches encoded (each sent to every browser)", double(feed.batches));
  w.head("hasel_supervisor_state", "gauge", "1 for the supervisor's state in the newest relayed tick");
  for (int s = 1; s <= 7; ++s)
    w.sample("hasel_supervisor_state", feed.state == s ? 1 : 0, std::string("state=\"") + state_name(s) + '"');
  w.metric("hasel_latched_fault", "gauge", "1 with the latched fault's code in the newest relayed tick",
           feed.latched_fault.empty() || feed.latched_fault == "none" ? 0 : 1,
           "code=\"" + label_value(feed.latched_fault.empty() ? "none" : feed.latched_fault) + '"');
  w.head("hasel_faults_total", "counter", "fault events by code in shoulderd's event history (its last 1000 events)");
  for (const auto& [code, n] : feed.faults) w.sample("hasel_faults_total", double(n), "code=\"" + label_value(code) + '"');
  const auto& rt = info.realtime();
  w.metric("hasel_loop_rate_hz", "gauge", "the control loop's rate", info.loop_rate_hz());
  w.metric("hasel_loop_ticks_total", "counter", "ticks since shoulderd started", double(rt.ticks()));
  w.metric("hasel_loop_overruns_total", "counter", "ticks that finished past their deadline", double(rt.late_ticks()));
  w.metric("hasel_loop_missed_periods_total", "counter", "loop periods the late ticks ran past", double(rt.missed_periods()));
  w.metric("hasel_loop_wake_jitter_p99_seconds", "gauge", "the loop thread's wake-up lateness, p99", rt.wake_jitter_p99_s());
  w.metric("hasel_loop_compute_p99_seconds", "gauge", "one tick's compute time, p99", rt.compute_p99_s());
  w.metric("hasel_loop_longest_stall_seconds", "gauge", "the longest single overrun past a deadline", rt.longest_stall_s());
  const auto& m = info.mocap();
  const std::string src = "source=\"" + label_value(m.source()) + '"';
  w.metric("hasel_mocap_connected", "gauge", "1 while the motion-capture link streams (always 1 for the simulated cameras)",
           m.source() == "sim" || m.connected() ? 1 : 0, src);
  w.metric("hasel_mocap_frames_total", "counter", "motion-capture frames received", double(m.frames()), src);
  w.metric("hasel_mocap_gaps_total", "counter", "skipped motion-capture frame numbers", double(m.gaps()), src);
  w.metric("hasel_mocap_untracked_total", "counter", "frames with the body not tracked", double(m.untracked()), src);
  w.metric("hasel_mocap_protocol_errors_total", "counter", "mocap connections reset for an error", double(m.protocol_errors()), src);
  w.metric("hasel_lease_held", "gauge", "1 while a client holds the lease, labelled with its name",
           info.lease_holder().empty() ? 0 : 1, "holder=\"" + label_value(info.lease_holder()) + '"');
  return w.o.str();
}

}  // namespace hasel::web
