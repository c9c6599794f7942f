#include "hasel/drivers/daqmx/daqmx_config.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <regex>
#include <set>
#include <string_view>

#include "hasel/common/error.h"
#include "hasel/common/yaml_fields.h"

namespace hasel::drivers::daqmx {

namespace {

using yaml_fields::number;
// The shared helpers, with this file's name for whose keys they are.
void only_keys(const YAML::Node& n, const std::string& path, std::initializer_list<std::string_view> allowed) {
  yaml_fields::only_keys(n, path, allowed, "daqmx");
}
std::string text(const YAML::Node& n, const std::string& path, const std::string& fallback) {
  return yaml_fields::text(n, path, fallback);
}

bool level(const YAML::Node& n, const std::string& path, bool fallback) {
  if (!n) return fallback;
  const auto v = text(n, path, "");
  if (v == "high") return true;
  if (v == "low") return false;
  throw InvalidArgument(field_message(path, v, "must be high or low"));
}

LineConfig line(const YAML::Node& n, const std::string& path, const char* level_key, const LineConfig& fallback) {
  if (!n) return fallback;
  only_keys(n, path, {"line", level_key});
  return {text(n["line"], path + ".line", fallback.line), level(n[level_key], path + "." + level_key, fallback.active_high)};
}

void physical_name(const std::string& v, const std::string& path, std::string_view kind) {
  const auto slash = v.find('/', v.front() == '/' ? 1 : 0);
  require(slash != std::string::npos && slash + 1 < v.size(), path, v,
          "must be a physical channel DEVICE/" + std::string(kind) + " (e.g. myDAQ1/" + std::string(kind) + ")");
  require(v.find(':') == std::string::npos && v.find(',') == std::string::npos, path, v,
          "must name one line, not a range or a list");
}

/// A digital line as DAQmx names it, DEVICE/portN/lineM: an AI or AO name, a typo in "port" or a
/// missing port reached DAQmxCreateDIChan and failed there, or (on a lenient driver) read a line
/// that nothing is wired to.
void digital_line(const std::string& v, const std::string& path) {
  const auto tail = v.substr(v.find('/', v.front() == '/' ? 1 : 0) + 1);
  static const std::regex kLine(R"(port[0-9]+/line[0-9]+)");
  const bool ok = std::regex_match(tail, kLine);
  require(ok, path, v, "must be a digital line DEVICE/portN/lineM (e.g. myDAQ1/port0/line0)");
}

}  // namespace

std::string device_of(const std::string& physical_channel) {
  const std::size_t start = !physical_channel.empty() && physical_channel.front() == '/' ? 1 : 0;
  const auto slash = physical_channel.find('/', start);
  return physical_channel.substr(start, slash == std::string::npos ? std::string::npos : slash - start);
}

std::size_t DaqmxConfig::block_size() const {
  return static_cast<std::size_t>(std::lround(sample_rate_Hz / loop_rate_Hz));
}

std::vector<std::string> DaqmxConfig::ai_devices() const {
  std::vector<std::string> d;
  for (const auto& c : channel)
    if (std::find(d.begin(), d.end(), device_of(c.ai)) == d.end()) d.push_back(device_of(c.ai));
  return d;
}

std::vector<std::string> DaqmxConfig::ao_devices() const {
  std::vector<std::string> d;
  for (const auto& c : channel)
    if (std::find(d.begin(), d.end(), device_of(c.ao)) == d.end()) d.push_back(device_of(c.ao));
  return d;
}

DaqmxConfig paper_rig_daqmx_defaults() {
  // [P] "Experimental Setup": H_phi1 on a Trek 20/20C (2000 V/V), one Trek 610E and two PolyK
  // PK-HVA10005 (1000 V/V). The paper does not say which of phi2/theta1/theta2 has the 610E; we
  // follow the simulated rig (phi2). Ceilings and slews as drivers/sim's paper_defaults().
  DaqmxConfig c;
  const std::array<AmplifierInfo, kNumChannels> amps = {{{"Trek 20/20C", 2000.0, 20.0, 300.0, 10.0},
                                                         {"Trek 610E", 1000.0, 10.0, 300.0, 10.0},
                                                         {"PolyK PK-HVA10005", 1000.0, 10.0, 300.0, 10.0},
                                                         {"PolyK PK-HVA10005", 1000.0, 10.0, 300.0, 10.0}}};
  const std::array<const char*, kNumChannels> dev = {"myDAQ1", "myDAQ1", "myDAQ2", "myDAQ2"};
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const std::string n = std::to_string(i % 2);
    c.channel[i] = {std::string(dev[i]) + "/ai" + n, std::string(dev[i]) + "/ao" + n, amps[i], 5.5, 100.0};
  }
  return c;
}

void validate(const DaqmxConfig& cfg) {
  const double block = cfg.sample_rate_Hz / cfg.loop_rate_Hz;
  require(std::abs(block - std::round(block)) < 1e-9 && block >= 1.0, "daqmx.loop_rate_Hz", cfg.loop_rate_Hz,
          "the sample rate (" + std::to_string(cfg.sample_rate_Hz) + " Hz) must be a whole multiple of it");
  // Each line's kind first, for every channel, so that an AO line given as an AI (or the reverse)
  // is named where it was written. Regression (an outside test): it surfaced as "already used by
  // another channel", naming another channel's key.
  static const std::regex kAi("ai[0-9]+"), kAo("ao[0-9]+");
  const auto terminal = [](const std::string& v) { return v.substr(v.find('/', v.front() == '/' ? 1 : 0) + 1); };
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const auto& ch = cfg.channel[i];
    const std::string p = "daqmx.channels." + std::string(kChannelNames[i]);
    const auto ai = terminal(ch.ai), ao = terminal(ch.ao);
    require(std::regex_match(ai, kAi), p + ".ai", ch.ai,
            std::regex_match(ai, kAo) ? "is an analog output line; the sensing circuit is read on an AI line (DEVICE/aiN)"
                                      : "must be an analog input line DEVICE/aiN (e.g. myDAQ1/ai0)");
    require(std::regex_match(ao, kAo), p + ".ao", ch.ao,
            std::regex_match(ao, kAi) ? "is an analog input line; the amplifier is driven from an AO line (DEVICE/aoN)"
                                      : "must be an analog output line DEVICE/aoN (e.g. myDAQ1/ao0)");
  }
  std::set<std::string> lines;
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const auto& ch = cfg.channel[i];
    const std::string p = "daqmx.channels." + std::string(kChannelNames[i]);
    require(lines.insert(ch.ai).second, p + ".ai", ch.ai, "is already used by another channel");
    require(lines.insert(ch.ao).second, p + ".ao", ch.ao, "is already used by another channel");
    const auto& a = ch.amplifier;
    // The amplifier's input can reach gain x range; the channel's limit must lie within it, or the
    // supervisor's clamp would ask for volts the AO cannot give (and the channel never reach it).
    const double reach_kV = a.gain_V_per_V * a.input_range_V * 1e-3;
    require(reach_kV >= ch.limit_kV, p + ".amplifier.gain_V_per_V", a.gain_V_per_V,
            "with ao_range_V = " + std::to_string(a.input_range_V) + " V the amplifier reaches " +
                std::to_string(reach_kV) + " kV, below the channel's limit_kV = " + std::to_string(ch.limit_kV));
    require(ch.limit_kV <= a.output_ceiling_kV, p + ".limit_kV", ch.limit_kV,
            "above the amplifier's own output_ceiling_kV = " + std::to_string(a.output_ceiling_kV));
    require(ch.slew_kV_per_s <= a.slew_rate_kV_per_s, p + ".slew_kV_per_s", ch.slew_kV_per_s,
            "faster than the amplifier's own slew_kV_per_s = " + std::to_string(a.slew_rate_kV_per_s));
  }
  require(cfg.slip_skew_samples >= 1, "daqmx.slip_skew_samples", cfg.slip_skew_samples,
          "must be at least 1 (a slip moves the blocks by one sample)");
  require(cfg.slip_skew_samples < cfg.max_skew_samples, "daqmx.slip_skew_samples", cfg.slip_skew_samples,
          "must be below daqmx.max_skew_samples = " + std::to_string(cfg.max_skew_samples) +
              " (the skew the slips hold must not be a fault)");
  require(cfg.interlock.line != cfg.hv_enable.line, "daqmx.hv_enable.line", cfg.hv_enable.line,
          "is the interlock's line too");
  for (const auto* l : {&cfg.interlock, &cfg.hv_enable})
    require(!lines.count(l->line), l == &cfg.interlock ? "daqmx.interlock.line" : "daqmx.hv_enable.line", l->line,
            "is an analog channel's line too");
}

DaqmxConfig parse_daqmx_config(const YAML::Node& n) {
  DaqmxConfig c = paper_rig_daqmx_defaults();
  const std::string p = "daqmx";
  only_keys(n, p, {"library", "sample_rate_Hz", "loop_rate_Hz", "ai_range_V", "read_margin_s", "input_buffer_s",
                   "max_skew_samples", "slip_skew_samples", "excitation", "interlock", "hv_enable", "channels"});
  c.library = text(n["library"], p + ".library", c.library);
  c.sample_rate_Hz = number(n["sample_rate_Hz"], p + ".sample_rate_Hz", 1000.0, 200000.0, c.sample_rate_Hz);
  c.loop_rate_Hz = number(n["loop_rate_Hz"], p + ".loop_rate_Hz", 10.0, 2000.0, c.loop_rate_Hz);
  c.ai_range_V = number(n["ai_range_V"], p + ".ai_range_V", 0.1, 10.0, c.ai_range_V);
  c.read_margin_s = number(n["read_margin_s"], p + ".read_margin_s", 0.0, 1.0, c.read_margin_s);
  c.input_buffer_s = number(n["input_buffer_s"], p + ".input_buffer_s", 0.05, 60.0, c.input_buffer_s);
  const double skew = number(n["max_skew_samples"], p + ".max_skew_samples", 0.0, 1e6, static_cast<double>(c.max_skew_samples));
  require(std::floor(skew) == skew, p + ".max_skew_samples", skew, "must be a whole number");
  c.max_skew_samples = static_cast<long>(skew);
  const double slip = number(n["slip_skew_samples"], p + ".slip_skew_samples", 1.0, 1e6, static_cast<double>(c.slip_skew_samples));
  require(std::floor(slip) == slip, p + ".slip_skew_samples", slip, "must be a whole number");
  c.slip_skew_samples = static_cast<long>(slip);
  if (const auto e = n["excitation"]) {
    only_keys(e, p + ".excitation", {"frequency_Hz", "amplitude_V"});
    c.excitation_frequency_Hz = number(e["frequency_Hz"], p + ".excitation.frequency_Hz", 1.0, 50000.0, c.excitation_frequency_Hz);
    c.excitation_amplitude_V = number(e["amplitude_V"], p + ".excitation.amplitude_V", 0.0, 20.0, c.excitation_amplitude_V);
  }
  c.interlock = line(n["interlock"], p + ".interlock", "closed_level", c.interlock);
  c.hv_enable = line(n["hv_enable"], p + ".hv_enable", "on_level", c.hv_enable);
  physical_name(c.interlock.line, p + ".interlock.line", "port0/line0");
  physical_name(c.hv_enable.line, p + ".hv_enable.line", "port0/line1");
  digital_line(c.interlock.line, p + ".interlock.line");
  digital_line(c.hv_enable.line, p + ".hv_enable.line");

  const auto chans = n["channels"];
  if (!chans) throw InvalidArgument(field_message(p + ".channels", "(missing)", "every channel's lines and amplifier are needed"));
  only_keys(chans, p + ".channels", {"phi1", "phi2", "theta1", "theta2"});
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const std::string cp = p + ".channels." + std::string(kChannelNames[i]);
    const auto cn = chans[std::string(kChannelNames[i])];
    if (!cn) throw InvalidArgument(field_message(cp, "(missing)", "every channel needs its lines and amplifier"));
    only_keys(cn, cp, {"ai", "ao", "amplifier", "ao_range_V", "limit_kV", "slew_kV_per_s"});
    auto& ch = c.channel[i];
    if (!cn["ai"]) throw InvalidArgument(field_message(cp + ".ai", "(missing)", "the sensing circuit's AI line is needed"));
    if (!cn["ao"]) throw InvalidArgument(field_message(cp + ".ao", "(missing)", "the amplifier's AO line is needed"));
    ch.ai = text(cn["ai"], cp + ".ai", "");
    ch.ao = text(cn["ao"], cp + ".ao", "");
    physical_name(ch.ai, cp + ".ai", "ai0");
    physical_name(ch.ao, cp + ".ao", "ao0");
    const auto an = cn["amplifier"];
    if (!an) throw InvalidArgument(field_message(cp + ".amplifier", "(missing)", "the amplifier's model and gain are needed"));
    only_keys(an, cp + ".amplifier", {"model", "gain_V_per_V", "output_ceiling_kV", "slew_kV_per_s"});
    if (!an["gain_V_per_V"]) throw InvalidArgument(field_message(cp + ".amplifier.gain_V_per_V", "(missing)", "the amplifier's gain is needed"));
    ch.amplifier.model = text(an["model"], cp + ".amplifier.model", ch.amplifier.model);
    ch.amplifier.gain_V_per_V = number(an["gain_V_per_V"], cp + ".amplifier.gain_V_per_V", 1.0, 1e5, 0.0);
    ch.amplifier.output_ceiling_kV = number(an["output_ceiling_kV"], cp + ".amplifier.output_ceiling_kV", 0.1, 100.0, ch.amplifier.output_ceiling_kV);
    ch.amplifier.slew_rate_kV_per_s = number(an["slew_kV_per_s"], cp + ".amplifier.slew_kV_per_s", 0.1, 1e5, ch.amplifier.slew_rate_kV_per_s);
    ch.amplifier.input_range_V = number(cn["ao_range_V"], cp + ".ao_range_V", 0.1, 10.0, ch.amplifier.input_range_V);
    ch.limit_kV = number(cn["limit_kV"], cp + ".limit_kV", 0.0, 100.0, ch.limit_kV);
    ch.slew_kV_per_s = number(cn["slew_kV_per_s"], cp + ".slew_kV_per_s", 0.1, 1e5, ch.slew_kV_per_s);
  }
  validate(c);
  return c;
}

DaqmxConfig parse_daqmx_config_text(const std::string& yaml_text) {
  YAML::Node root;
  try {
    root = YAML::Load(yaml_text);
  } catch (const YAML::Exception& e) {
    throw InvalidArgument(std::string("daqmx: not valid YAML: ") + e.what());
  }
  if (!root || !root.IsMap() || !root["daqmx"])
    throw InvalidArgument(field_message("daqmx", "(missing)", "the daqmx backend needs a daqmx: section"));
  return parse_daqmx_config(root["daqmx"]);
}

}  // namespace hasel::drivers::daqmx
