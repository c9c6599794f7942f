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
  only_keys(root, "", {"rig", "safety", "controller", "sim", "service"});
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
    only_keys(s, "safety", {"discharge_rate_kV_per_s", "channels", "thresholds"});
    if (const auto t = s["thresholds"]) {
      auto& th = c.thresholds;
      const std::string p = "safety.thresholds";
      only_keys(t, p, {"deadline_misses_to_fault", "watchdog_stale_s", "daq_failures_to_fault", "daq_stale_ticks",
                       "sensing_open_fraction", "sensing_rail_V", "sensing_short_V", "sensing_persist_ticks",
                       "sensing_model_tolerance_V", "sensing_model_persist_s", "sensing_model_min_kV", "mocap_lost_s",
                       "estimator_range_persist_s", "tracking_error_mm", "tracking_persist_s", "arming_ticks"});
      auto integer = [&](const char* k, int lo, int hi, int& v) {
        v = static_cast<int>(number(t[k], p + "." + k, lo, hi, v));
        require(std::floor(v) == v, p + "." + k, v, "must be a whole number");
      };
      integer("deadline_misses_to_fault", 1, 100, th.deadline_misses_to_fault);
      th.watchdog_stale_s = number(t["watchdog_stale_s"], p + ".watchdog_stale_s", 0.002, 1.0, th.watchdog_stale_s);
      integer("daq_failures_to_fault", 1, 100, th.daq_failures_to_fault);
      integer("daq_stale_ticks", 1, 100, th.daq_stale_ticks);
      th.sensing_open_fraction = number(t["sensing_open_fraction"], p + ".sensing_open_fraction", 0.51, 0.999, th.sensing_open_fraction);
      th.sensing_rail_V = number(t["sensing_rail_V"], p + ".sensing_rail_V", 0.5, 10.0, th.sensing_rail_V);
      th.sensing_short_V = number(t["sensing_short_V"], p + ".sensing_short_V", 0.0, 5.0, th.sensing_short_V);
      integer("sensing_persist_ticks", 1, 1000, th.sensing_persist_ticks);
      th.sensing_model_tolerance_V = number(t["sensing_model_tolerance_V"], p + ".sensing_model_tolerance_V", 0.05, 10.0, th.sensing_model_tolerance_V);
      th.sensing_model_persist_s = number(t["sensing_model_persist_s"], p + ".sensing_model_persist_s", 0.005, 10.0, th.sensing_model_persist_s);
      th.sensing_model_min_kV = number(t["sensing_model_min_kV"], p + ".sensing_model_min_kV", 0.0, 5.5, th.sensing_model_min_kV);
      th.mocap_lost_s = number(t["mocap_lost_s"], p + ".mocap_lost_s", 0.005, 10.0, th.mocap_lost_s);
      th.estimator_range_persist_s = number(t["estimator_range_persist_s"], p + ".estimator_range_persist_s", 0.005, 60.0, th.estimator_range_persist_s);
      th.tracking_error_mm = number(t["tracking_error_mm"], p + ".tracking_error_mm", 0.1, 500.0, th.tracking_error_mm);
      th.tracking_persist_s = number(t["tracking_persist_s"], p + ".tracking_persist_s", 0.005, 60.0, th.tracking_persist_s);
      integer("arming_ticks", 1, 10000, th.arming_ticks);
    }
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
  if (const auto s = root["service"]) {
    only_keys(s, "service", {"deadman_s", "motion_limits"});
    c.deadman_s = number(s["deadman_s"], "service.deadman_s", 0.02, 60.0, c.deadman_s);
    if (const auto m = s["motion_limits"]) {
      const std::string p = "service.motion_limits";
      only_keys(m, p, {"max_speed_mm_per_s", "max_accel_mm_per_s2", "accel_window_s", "max_points",
                       "sphere_tolerance_mm", "max_duration_s"});
      auto& ml = c.motion_limits;
      ml.max_speed_mm_per_s = number(m["max_speed_mm_per_s"], p + ".max_speed_mm_per_s", 0.1, 2000.0, ml.max_speed_mm_per_s);
      ml.max_accel_mm_per_s2 = number(m["max_accel_mm_per_s2"], p + ".max_accel_mm_per_s2", 0.1, 1e5, ml.max_accel_mm_per_s2);
      ml.accel_window_s = number(m["accel_window_s"], p + ".accel_window_s", 0.01, 1.0, ml.accel_window_s);
      const double pts = number(m["max_points"], p + ".max_points", 2, 1e6, static_cast<double>(ml.max_points));
      require(std::floor(pts) == pts, p + ".max_points", pts, "must be a whole number");
      ml.max_points = static_cast<std::size_t>(pts);
      ml.sphere_tolerance_mm = number(m["sphere_tolerance_mm"], p + ".sphere_tolerance_mm", 0.01, 50.0, ml.sphere_tolerance_mm);
      ml.max_duration_s = number(m["max_duration_s"], p + ".max_duration_s", 1.0, 86400.0, ml.max_duration_s);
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
