// The event history: what happened (the safety log's entries, typed, and the service's own), in
// order, bounded by a count and a byte budget whatever the clients send. Any thread appends; the
// fan-out thread reads it for StreamEvents.
#include <chrono>

#include <nlohmann/json.hpp>

#include "hasel/service/request_limits.h"
#include "hasel/service/runtime.h"

namespace hasel::service {

namespace {
double wall_time_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}
}  // namespace

std::string_view to_string(EventKind k) {
  switch (k) {
    case EventKind::kState: return "state";
    case EventKind::kFault: return "fault";
    case EventKind::kReset: return "reset";
    case EventKind::kLimits: return "limits";
    case EventKind::kRefused: return "refused";
    case EventKind::kLease: return "lease";
    case EventKind::kCalibration: return "calibration";
    case EventKind::kEStop: return "estop";
    case EventKind::kInject: return "inject";
    case EventKind::kMocap: return "mocap";
    case EventKind::kRecording: return "recording";
    case EventKind::kRecovery: return "recovery";
    case EventKind::kTeleop: return "teleop";
  }
  return "unknown";
}

EventKind event_kind(safety::LoggedEntry::Kind k) {
  using L = safety::LoggedEntry::Kind;
  switch (k) {
    case L::kState: return EventKind::kState;
    case L::kFault: return EventKind::kFault;
    case L::kReset: return EventKind::kReset;
    case L::kLimits: return EventKind::kLimits;
    case L::kRefused: return EventKind::kRefused;
  }
  return EventKind::kState;
}

void Runtime::post_event(EventKind kind, const std::string& raw_text) {
  const std::string text = sanitize(raw_text, kMaxEventTextBytes);
  nlohmann::ordered_json j;
  j["kind"] = to_string(kind);
  j["wall_time_s"] = wall_time_s();
  j["text"] = text;
  EventRecord e;
  e.kind = kind;
  e.wall_time_s = j["wall_time_s"];
  e.text = text;
  e.json = j.dump();
  append_event(std::move(e));
}

std::size_t EventRecord::bytes() const {
  return sizeof(EventRecord) + text.capacity() + json.capacity();
}

void Runtime::append_event(EventRecord e) {
  e.text.shrink_to_fit();
  e.json.shrink_to_fit();
  std::lock_guard<std::mutex> lock(ev_mu_);
  e.sequence = ++ev_seq_;
  ev_bytes_ += e.bytes();
  events_.push_back(std::move(e));
  // Bounded by configuration, whatever the clients send: a count and a byte budget.
  while (events_.size() > 1 && (events_.size() > cfg_.event_history_max_events || ev_bytes_ > cfg_.event_history_max_bytes)) {
    ev_bytes_ -= events_.front().bytes();
    events_.pop_front();
  }
}

std::vector<EventRecord> Runtime::events_after(std::uint64_t after, std::size_t max) const {
  std::vector<EventRecord> out;
  std::lock_guard<std::mutex> lock(ev_mu_);
  for (const auto& e : events_) {
    if (e.sequence <= after) continue;
    out.push_back(e);
    if (out.size() >= max) break;
  }
  return out;
}

std::uint64_t Runtime::last_event_sequence() const {
  std::lock_guard<std::mutex> lock(ev_mu_);
  return ev_seq_;
}

void Runtime::on_logged(const safety::LoggedEntry& le) {
  // Typed from the log, never parsed back from its line.
  EventRecord e;
  e.json = le.json;
  e.kind = event_kind(le.kind);
  e.wall_time_s = le.wall_time_s;
  if (le.kind == safety::LoggedEntry::Kind::kState || le.kind == safety::LoggedEntry::Kind::kReset) {
    e.from = le.from;
    e.to = le.to;
  }
  if (le.channel >= 0 && le.channel < static_cast<int>(kNumChannels)) e.channel = le.channel;
  if (le.kind == safety::LoggedEntry::Kind::kFault) {
    e.fault = le.code;
    e.text = std::string(safety::to_string(le.code)) + (le.immediate ? " (immediate)" : " (ramp)");
    // A hardware backend's driver error is behind the fault: name it here, where the operator
    // reads the fault (before, DAQmx's text showed only in a reset's recovery event).
    if (backend_->needs_recovery())
      if (const auto why = backend_->last_error(); !why.empty()) e.text += "; driver: " + why;
  } else {
    e.text = le.text;
  }
  e.text = sanitize(e.text, kMaxEventTextBytes);  // a reset's reason, a channel name: client text
  append_event(std::move(e));
}

}  // namespace hasel::service
