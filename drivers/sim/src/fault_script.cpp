#include "hasel/drivers/sim/fault_script.h"

#include <array>
#include <cmath>
#include <fstream>
#include <sstream>

#include "hasel/common/channels.h"
#include "hasel/common/error.h"

namespace hasel::drivers::sim {

namespace {
constexpr std::array<std::pair<InjectedFault, std::string_view>, 10> kNames = {{
    {InjectedFault::kNaN, "nan"},
    {InjectedFault::kStuck, "stuck"},
    {InjectedFault::kOpenCircuit, "open"},
    {InjectedFault::kShort, "short"},
    {InjectedFault::kBreakdown, "breakdown"},
    {InjectedFault::kDaqTimeout, "daq_timeout"},
    {InjectedFault::kStaleCounter, "stale_counter"},
    {InjectedFault::kAmplifierFault, "amp_fault"},
    {InjectedFault::kMocapLoss, "mocap_loss"},
    {InjectedFault::kLoopStall, "loop_stall"},
}};

double parse_number(const std::string& tok, const std::string& field) {
  std::size_t used = 0;
  double v = 0;
  try {
    v = std::stod(tok, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  require(used == tok.size() && std::isfinite(v) && v >= 0.0, field, tok, "must be a non-negative number");
  return v;
}
}  // namespace

std::string_view to_string(InjectedFault f) {
  for (const auto& [k, n] : kNames)
    if (k == f) return n;
  return "?";
}

std::optional<InjectedFault> injected_fault_from(std::string_view name) {
  for (const auto& [k, n] : kNames)
    if (n == name) return k;
  return std::nullopt;
}

FaultScript FaultScript::parse(const std::string& text) {
  FaultScript s;
  std::istringstream in(text);
  std::string line;
  int lineno = 0;
  while (std::getline(in, line)) {
    ++lineno;
    if (const auto hash = line.find('#'); hash != std::string::npos) line.resize(hash);
    std::istringstream ls(line);
    std::vector<std::string> tok;
    for (std::string t; ls >> t;) tok.push_back(t);
    if (tok.empty()) continue;
    const std::string where = "fault script line " + std::to_string(lineno);
    require(tok.size() >= 4, where, line, "expected '<tick N|t S> <channel|-> <fault> [for S] [ms MS]'");
    FaultEvent e;
    if (tok[0] == "tick") {
      e.at_tick = static_cast<std::uint64_t>(parse_number(tok[1], where + ": tick"));
    } else if (tok[0] == "t") {
      e.at_s = parse_number(tok[1], where + ": t");
    } else {
      throw InvalidArgument(field_message(where + ": when", tok[0], "expected 'tick' or 't'"));
    }
    if (tok[2] != "-") {
      bool found = false;
      for (std::size_t c = 0; c < kNumChannels; ++c)
        if (tok[2] == kChannelNames[c]) { e.channel = static_cast<int>(c); found = true; }
      require(found, where + ": channel", tok[2], "expected phi1, phi2, theta1, theta2 or -");
    }
    const auto kind = injected_fault_from(tok[3]);
    require(kind.has_value(), where + ": fault", tok[3],
            "unknown (nan, stuck, open, short, breakdown, daq_timeout, stale_counter, amp_fault, mocap_loss, loop_stall)");
    e.kind = *kind;
    const bool per_channel = e.kind == InjectedFault::kNaN || e.kind == InjectedFault::kStuck ||
                             e.kind == InjectedFault::kOpenCircuit || e.kind == InjectedFault::kShort ||
                             e.kind == InjectedFault::kBreakdown || e.kind == InjectedFault::kAmplifierFault;
    require(!per_channel || e.channel >= 0, where + ": channel", tok[2], "this fault needs a channel");
    for (std::size_t i = 4; i < tok.size(); i += 2) {
      require(i + 1 < tok.size(), where, tok[i], "needs a value");
      if (tok[i] == "for") e.duration_s = parse_number(tok[i + 1], where + ": for");
      else if (tok[i] == "ms") e.stall_ms = parse_number(tok[i + 1], where + ": ms");
      else throw InvalidArgument(field_message(where, tok[i], "expected 'for' or 'ms'"));
    }
    s.events.push_back(e);
  }
  return s;
}

FaultScript FaultScript::load(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw IoError("cannot read fault script '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return parse(ss.str());
}

}  // namespace hasel::drivers::sim
