#include "hasel/rig/rig_config.h"

#include <yaml-cpp/yaml.h>

#include <cmath>
#include <cstdio>
#include <set>
#include <string_view>

#include "hasel/common/error.h"

namespace hasel::rig {

namespace {

void only_keys(const YAML::Node& n, const std::string& path, std::initializer_list<std::string_view> allowed) {
  if (!n.IsMap()) throw InvalidArgument(path + ": must be a mapping");
  const std::set<std::string_view> ok(allowed);
  for (const auto& kv : n) {
    const auto key = kv.first.as<std::string>();
    if (!ok.count(key)) throw InvalidArgument(field_message(path + "." + key, "(unknown key)", "not a rig configuration key"));
  }
}

double number(const YAML::Node& n, const std::string& path, double lo, double hi, double fallback) {
  if (!n) return fallback;
  double v = 0;
  try {
    v = n.as<double>();
  } catch (const YAML::Exception&) {
    throw InvalidArgument(field_message(path, n.as<std::string>(""), "must be a number"));
  }
  require(std::isfinite(v) && v >= lo && v <= hi, path, v,
          "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

}  // namespace

RigConfig parse_rig_config(const std::string& text, const std::string& source) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw IoError(source + ": not valid YAML: " + e.what());
  }
  RigConfig c;
  if (!root || root.IsNull()) return c;
  only_keys(root, "", {"rig", "safety", "controller", "sim"});
  if (const auto r = root["rig"]) {
    only_keys(r, "rig", {"l_m_mm", "control_rate_Hz", "tendon_map"});
    c.l_m_mm = number(r["l_m_mm"], "rig.l_m_mm", 10.0, 1000.0, c.l_m_mm);
    c.control_rate_Hz = number(r["control_rate_Hz"], "rig.control_rate_Hz", 50.0, 1000.0, c.control_rate_Hz);
    if (const auto t = r["tendon_map"]) {
      only_keys(t, "rig.tendon_map", {"q_t_mm", "r_t_mm"});
      c.tendon_map.q_t_mm = number(t["q_t_mm"], "rig.tendon_map.q_t_mm", 0.1, 50.0, c.tendon_map.q_t_mm);
      c.tendon_map.r_t_mm = number(t["r_t_mm"], "rig.tendon_map.r_t_mm", 0.1, 50.0, c.tendon_map.r_t_mm);
    }
  }
  if (const auto s = root["safety"]) {
    only_keys(s, "safety", {"discharge_rate_kV_per_s", "channels"});
    c.discharge_rate_kV_per_s = number(s["discharge_rate_kV_per_s"], "safety.discharge_rate_kV_per_s", 0.1, 1000.0,
                                       c.discharge_rate_kV_per_s);
    if (const auto ch = s["channels"]) {
      only_keys(ch, "safety.channels", {"phi1", "phi2", "theta1", "theta2"});
      for (std::size_t i = 0; i < kNumChannels; ++i) {
        const std::string name(kChannelNames[i]);
        const auto n = ch[name];
        if (!n) continue;
        const std::string p = "safety.channels." + name;
        only_keys(n, p, {"limit_kV", "slew_kV_per_s"});
        // The compiled-in ceiling is 5.5 kV: configuration can lower a limit, never raise it.
        c.channels[i].limit_kV = number(n["limit_kV"], p + ".limit_kV", 0.0, 5.5, c.channels[i].limit_kV);
        c.channels[i].slew_kV_per_s = number(n["slew_kV_per_s"], p + ".slew_kV_per_s", 0.1, 1000.0, c.channels[i].slew_kV_per_s);
      }
    }
  }
  if (const auto k = root["controller"]) {
    only_keys(k, "controller", {"ff_pi", "paper"});
    if (const auto f = k["ff_pi"]) {
      only_keys(f, "controller.ff_pi", {"kp_kV_per_mm", "ki_kV_per_mm_s", "lookahead_s"});
      c.ff_pi.kp_kV_per_mm = number(f["kp_kV_per_mm"], "controller.ff_pi.kp_kV_per_mm", 0.0, 20.0, c.ff_pi.kp_kV_per_mm);
      c.ff_pi.ki_kV_per_mm_s = number(f["ki_kV_per_mm_s"], "controller.ff_pi.ki_kV_per_mm_s", 0.0, 200.0, c.ff_pi.ki_kV_per_mm_s);
      c.ff_pi.lookahead_s = number(f["lookahead_s"], "controller.ff_pi.lookahead_s", 0.0, 0.5, c.ff_pi.lookahead_s);
    }
    if (const auto p = k["paper"]) {
      only_keys(p, "controller.paper", {"self_sensing_control_lowpass_tau_s"});
      c.paper_self_sensing_control_lowpass_tau_s =
          number(p["self_sensing_control_lowpass_tau_s"], "controller.paper.self_sensing_control_lowpass_tau_s", 1e-4,
                 1.0, c.paper_self_sensing_control_lowpass_tau_s);
    }
  }
  if (const auto s = root["sim"]) {
    only_keys(s, "sim", {"seed"});
    if (s["seed"]) {
      try {
        c.sim_seed = s["seed"].as<std::uint64_t>();
      } catch (const YAML::Exception&) {
        throw InvalidArgument(field_message("sim.seed", s["seed"].as<std::string>(""), "must be a non-negative integer"));
      }
    }
  }
  return c;
}

RigConfig load_rig_config(const std::string& path) {
  std::string text;
  {
    std::FILE* f = std::fopen(path.c_str(), "rb");
    if (!f) throw IoError("cannot read rig config '" + path + "'");
    char buf[4096];
    std::size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) text.append(buf, n);
    std::fclose(f);
  }
  return parse_rig_config(text, path);
}

}  // namespace hasel::rig
