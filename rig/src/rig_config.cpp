#include "hasel/rig/rig_config.h"

#include <yaml-cpp/yaml.h>

#include <Eigen/SVD>

#include <cmath>
#include <cstdio>
#include <set>
#include <string_view>

#include "hasel/common/error.h"
#include "hasel/common/yaml_fields.h"

namespace hasel::rig {

namespace {

using yaml_fields::number;
// The shared helpers, with this file's name for whose keys they are.
void only_keys(const YAML::Node& n, const std::string& path, std::initializer_list<std::string_view> allowed) {
  yaml_fields::only_keys(n, path, allowed, "rig configuration");
}
std::string string_at(const YAML::Node& n, const std::string& path, const std::string& fallback) {
  return yaml_fields::text(n, path, fallback);
}

bool boolean(const YAML::Node& n, const std::string& path, bool fallback) {
  if (!n) return fallback;
  try {
    return n.as<bool>();
  } catch (const YAML::Exception&) {
    throw InvalidArgument(field_message(path, n.as<std::string>(""), "must be true or false"));
  }
}

std::uint16_t port(const YAML::Node& n, const std::string& path, double lo, double hi, std::uint16_t fallback) {
  const double v = number(n, path, lo, hi, fallback);
  require(std::floor(v) == v, path, v, "must be a whole number");
  return static_cast<std::uint16_t>(v);
}

Eigen::Vector3d vector3(const YAML::Node& n, const std::string& path, const Eigen::Vector3d& fallback) {
  if (!n) return fallback;
  if (!n.IsSequence() || n.size() != 3) throw InvalidArgument(field_message(path, "(not a list of 3)", "must be [x, y, z]"));
  Eigen::Vector3d v;
  for (std::size_t i = 0; i < 3; ++i)
    v(static_cast<Eigen::Index>(i)) = number(n[i], path + "[" + std::to_string(i) + "]", -1e5, 1e5, 0.0);
  return v;
}

/// A rotation as three rows. Rounded entries (0.7071) are accepted to 1e-3 and re-orthonormalised
/// (the nearest rotation, by SVD); anything further off, or a reflection, is an error.
Eigen::Matrix3d rotation(const YAML::Node& n, const std::string& path, const Eigen::Matrix3d& fallback) {
  if (!n) return fallback;
  if (!n.IsSequence() || n.size() != 3) throw InvalidArgument(field_message(path, "(not 3 rows)", "must be [[r11, r12, r13], [r21, ...], [r31, ...]]"));
  Eigen::Matrix3d R;
  for (std::size_t r = 0; r < 3; ++r) {
    const std::string rp = path + "[" + std::to_string(r) + "]";
    if (!n[r].IsSequence() || n[r].size() != 3) throw InvalidArgument(field_message(rp, "(not a row of 3)", "must be [a, b, c]"));
    for (std::size_t k = 0; k < 3; ++k)
      R(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(k)) = number(n[r][k], rp + "[" + std::to_string(k) + "]", -1.0, 1.0, 0.0);
  }
  const double off = (R.transpose() * R - Eigen::Matrix3d::Identity()).norm();
  require(off <= 1e-3, path, off, "must be a rotation: |R^T R - I| is this, more than 1e-3");
  require(R.determinant() > 0.0, path, R.determinant(), "must be a rotation, not a reflection (det must be +1)");
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  return svd.matrixU() * svd.matrixV().transpose();
}

}  // namespace

std::string to_string(MocapSource s) { return s == MocapSource::kQtm ? "qtm" : "sim"; }

RigConfig parse_rig_config(const std::string& text, const std::string& source) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw IoError(source + ": not valid YAML: " + e.what());
  }
  RigConfig c;
  if (!root || root.IsNull()) return c;
  only_keys(root, "", {"backend", "daqmx", "rig", "safety", "controller", "sim", "service", "mocap", "calibration"});
  if (const auto k = root["calibration"]) {
    only_keys(k, "calibration", {"cone_deg"});
    // Below 10 deg the path's hops have no room; above 45 it would leave the workspace cone.
    c.calibration_cone_deg = number(k["cone_deg"], "calibration.cone_deg", 10.0, 45.0, c.calibration_cone_deg);
  }
  if (const auto b = root["backend"]) {
    const auto name = string_at(b, "backend", "sim");
    if (name == "sim") c.backend = Backend::kSim;
    else if (name == "daqmx") c.backend = Backend::kDaqmx;
    else throw InvalidArgument(field_message("backend", name, "expected sim or daqmx"));
  }
  if (const auto d = root["daqmx"]) {
    require(c.backend == Backend::kDaqmx, "daqmx", "(a section)", "is for backend daqmx; this config's backend is sim");
    c.daqmx = drivers::daqmx::parse_daqmx_config(d);
  }
  require(c.backend != Backend::kDaqmx || c.daqmx.has_value(), "backend", "daqmx",
          "needs a daqmx: section (the library, the lines, the amplifiers; see config/paper-rig-daqmx.yaml)");
  if (const auto r = root["rig"]) {
    only_keys(r, "rig", {"l_m_mm", "control_rate_Hz", "tendon_map", "lock_file", "sensing"});
    if (const auto sn = r["sensing"]) {
      only_keys(sn, "rig.sensing", {"refer_to_nominal_frequency", "circuit_gain"});
      c.refer_to_nominal_frequency =
          boolean(sn["refer_to_nominal_frequency"], "rig.sensing.refer_to_nominal_frequency", c.refer_to_nominal_frequency);
      c.sensing_circuit_gain = number(sn["circuit_gain"], "rig.sensing.circuit_gain", 0.01, 1000.0, c.sensing_circuit_gain);
    }
    c.lock_file = string_at(r["lock_file"], "rig.lock_file", c.lock_file);
    c.l_m_mm = number(r["l_m_mm"], "rig.l_m_mm", 10.0, 1000.0, c.l_m_mm);
    c.control_rate_Hz = number(r["control_rate_Hz"], "rig.control_rate_Hz", 50.0, 1000.0, c.control_rate_Hz);
    if (const auto t = r["tendon_map"]) {
      only_keys(t, "rig.tendon_map", {"q_t_mm", "r_t_mm"});
      c.tendon_map.q_t_mm = number(t["q_t_mm"], "rig.tendon_map.q_t_mm", 0.1, 50.0, c.tendon_map.q_t_mm);
      c.tendon_map.r_t_mm = number(t["r_t_mm"], "rig.tendon_map.r_t_mm", 0.1, 50.0, c.tendon_map.r_t_mm);
    }
  }
  if (const auto s = root["safety"]) {
    only_keys(s, "safety", {"discharge_rate_kV_per_s", "channels", "thresholds", "timing_profile"});
    if (const auto tp = s["timing_profile"]) {
      const auto name = string_at(tp, "safety.timing_profile", "standard");
      if (name == "strict") c.timing_profile = safety::TimingProfile::kStrict;
      else if (name == "standard") c.timing_profile = safety::TimingProfile::kStandard;
      else throw InvalidArgument(field_message("safety.timing_profile", name, "expected standard or strict"));
      safety::apply_timing_profile(c.thresholds, c.timing_profile);  // explicit keys below override
    }
    if (const auto t = s["thresholds"]) {
      auto& th = c.thresholds;
      const std::string p = "safety.thresholds";
      only_keys(t, p, {"deadline_misses_to_fault", "deadline_window_s", "deadline_misses_in_window", "watchdog_stale_s", "daq_failures_to_fault", "daq_stale_ticks",
                       "sensing_open_fraction", "sensing_rail_V", "sensing_short_V", "sensing_persist_ticks",
                       "sensing_model_tolerance_V", "sensing_model_persist_s", "sensing_model_min_kV", "mocap_lost_s",
                       "estimator_range_persist_s", "tracking_error_mm", "tracking_persist_s", "arming_ticks",
                       "oscillation_window_s", "oscillation_swing_mm", "saturation_fraction", "saturation_window_s",
                       "saturation_alternations", "workspace_limit_deg", "workspace_persist_ticks"});
      auto integer = [&](const char* k, int lo, int hi, int& v) {
        // Check the number before the cast: a cast first would load 2.7 as 2.
        const double x = number(t[k], p + "." + k, lo, hi, v);
        require(std::floor(x) == x, p + "." + k, x, "must be a whole number");
        v = static_cast<int>(x);
      };
      integer("deadline_misses_to_fault", 1, 100, th.deadline_misses_to_fault);
      th.watchdog_stale_s = number(t["watchdog_stale_s"], p + ".watchdog_stale_s", 0.002, 1.0, th.watchdog_stale_s);
      th.deadline_window_s = number(t["deadline_window_s"], p + ".deadline_window_s", 0.01, 10.0, th.deadline_window_s);
      integer("deadline_misses_in_window", 1, 200, th.deadline_misses_in_window);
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
      // The limit-cycle checks (the supervisor validates them again against its own bounds).
      th.oscillation_window_s = number(t["oscillation_window_s"], p + ".oscillation_window_s", 0.05, 10.0, th.oscillation_window_s);
      th.oscillation_swing_mm = number(t["oscillation_swing_mm"], p + ".oscillation_swing_mm", 0.1, 500.0, th.oscillation_swing_mm);
      th.saturation_fraction = number(t["saturation_fraction"], p + ".saturation_fraction", 0.51, 1.0, th.saturation_fraction);
      th.saturation_window_s = number(t["saturation_window_s"], p + ".saturation_window_s", 0.05, 10.0, th.saturation_window_s);
      integer("saturation_alternations", 2, 32, th.saturation_alternations);
      th.workspace_limit_deg = number(t["workspace_limit_deg"], p + ".workspace_limit_deg", 45.0, 180.0, th.workspace_limit_deg);
      integer("workspace_persist_ticks", 1, 100, th.workspace_persist_ticks);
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
      only_keys(f, "controller.ff_pi", {"kp_kV_per_mm", "ki_kV_per_mm_s", "lookahead_s", "kd_kV_s_per_mm", "derivative_tau_s", "engage_s"});
      c.ff_pi.kp_kV_per_mm = number(f["kp_kV_per_mm"], "controller.ff_pi.kp_kV_per_mm", 0.0, control::kFfPiMaxKp_kV_per_mm, c.ff_pi.kp_kV_per_mm);
      c.ff_pi.ki_kV_per_mm_s = number(f["ki_kV_per_mm_s"], "controller.ff_pi.ki_kV_per_mm_s", 0.0, control::kFfPiMaxKi_kV_per_mm_s, c.ff_pi.ki_kV_per_mm_s);
      c.ff_pi.lookahead_s = number(f["lookahead_s"], "controller.ff_pi.lookahead_s", 0.0, 0.5, c.ff_pi.lookahead_s);
      c.ff_pi.kd_kV_s_per_mm = number(f["kd_kV_s_per_mm"], "controller.ff_pi.kd_kV_s_per_mm", 0.0, control::kFfPiMaxKd_kV_s_per_mm, c.ff_pi.kd_kV_s_per_mm);
      c.ff_pi.derivative_tau_s = number(f["derivative_tau_s"], "controller.ff_pi.derivative_tau_s", 0.0, 1.0, c.ff_pi.derivative_tau_s);
      c.ff_pi.engage_s = number(f["engage_s"], "controller.ff_pi.engage_s", 0.0, 5.0, c.ff_pi.engage_s);
    }
    if (const auto p = k["paper"]) {
      only_keys(p, "controller.paper", {"self_sensing_control_lowpass_tau_s"});
      c.paper_self_sensing_control_lowpass_tau_s =
          number(p["self_sensing_control_lowpass_tau_s"], "controller.paper.self_sensing_control_lowpass_tau_s", 1e-4,
                 1.0, c.paper_self_sensing_control_lowpass_tau_s);
    }
  }
  if (const auto s = root["service"]) {
    only_keys(s, "service", {"deadman_s", "recording_flush_s", "motion_limits", "event_history", "teleop"});
    if (const auto t = s["teleop"]) {
      const std::string p = "service.teleop";
      only_keys(t, p, {"hold_after_s", "max_jerk_mm_per_s3"});
      c.teleop.hold_after_s = number(t["hold_after_s"], p + ".hold_after_s", 0.02, 10.0, c.teleop.hold_after_s);
      c.teleop.max_jerk_mm_per_s3 =
          number(t["max_jerk_mm_per_s3"], p + ".max_jerk_mm_per_s3", 100.0, 1e7, c.teleop.max_jerk_mm_per_s3);
    }
    c.deadman_s = number(s["deadman_s"], "service.deadman_s", 0.02, 60.0, c.deadman_s);
    c.recording_flush_s =
        number(s["recording_flush_s"], "service.recording_flush_s", 0.01, 10.0, c.recording_flush_s);
    if (const auto h = s["event_history"]) {
      const std::string p = "service.event_history";
      only_keys(h, p, {"max_events", "max_bytes"});
      const double n = number(h["max_events"], p + ".max_events", 10, 1e6, static_cast<double>(c.event_history_max_events));
      require(std::floor(n) == n, p + ".max_events", n, "must be a whole number");
      const double b = number(h["max_bytes"], p + ".max_bytes", 64 * 1024, 1024.0 * 1024 * 1024,
                              static_cast<double>(c.event_history_max_bytes));
      require(std::floor(b) == b, p + ".max_bytes", b, "must be a whole number");
      c.event_history_max_events = static_cast<std::size_t>(n);
      c.event_history_max_bytes = static_cast<std::size_t>(b);
    }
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
  if (const auto m = root["mocap"]) {
    only_keys(m, "mocap", {"source", "qtm", "simulated_qtm"});
    auto& mc = c.mocap;
    const auto src = string_at(m["source"], "mocap.source", "sim");
    if (src == "qtm") mc.source = MocapSource::kQtm;
    else if (src != "sim") throw InvalidArgument(field_message("mocap.source", src, "expected sim or qtm"));
    auto& q = mc.qtm;
    if (const auto s = m["simulated_qtm"]) {
      only_keys(s, "mocap.simulated_qtm", {"enabled", "R_MR", "p_MR_mm"});
      mc.simulated_qtm = boolean(s["enabled"], "mocap.simulated_qtm.enabled", true);
      mc.sim_R_MR = rotation(s["R_MR"], "mocap.simulated_qtm.R_MR", mc.sim_R_MR);
      mc.sim_p_MR_mm = vector3(s["p_MR_mm"], "mocap.simulated_qtm.p_MR_mm", mc.sim_p_MR_mm);
    }
    if (const auto k = m["qtm"]) {
      const std::string p = "mocap.qtm";
      only_keys(k, p, {"host", "base_port", "big_endian", "body", "rate_Hz", "all_frames", "transport", "udp_port", "R_RM",
                       "p_RM_mm"});
      q.host = string_at(k["host"], p + ".host", q.host);
      // Port 0 asks the in-process simulated QTM for free ports; a real QTM has a fixed base port.
      q.base_port = port(k["base_port"], p + ".base_port", mc.simulated_qtm ? 0 : 1, 65533, q.base_port);
      q.big_endian = boolean(k["big_endian"], p + ".big_endian", q.big_endian);
      q.body = string_at(k["body"], p + ".body", q.body);
      q.rate_Hz = number(k["rate_Hz"], p + ".rate_Hz", 1.0, 1000.0, q.rate_Hz);
      q.all_frames = boolean(k["all_frames"], p + ".all_frames", q.all_frames);
      const auto transport = string_at(k["transport"], p + ".transport", "tcp");
      if (transport != "tcp" && transport != "udp")
        throw InvalidArgument(field_message(p + ".transport", transport, "expected tcp or udp"));
      q.udp = transport == "udp";
      q.udp_port = port(k["udp_port"], p + ".udp_port", 0, 65535, q.udp_port);
      q.R_RM = rotation(k["R_RM"], p + ".R_RM", q.R_RM);
      q.p_RM_mm = vector3(k["p_RM_mm"], p + ".p_RM_mm", q.p_RM_mm);
    }
    if (mc.simulated_qtm) {
      require(mc.source == MocapSource::kQtm, "mocap.simulated_qtm.enabled", "true", "needs mocap.source: qtm");
      require(q.host == "127.0.0.1" || q.host == "localhost", "mocap.qtm.host", q.host,
              "the simulated QTM listens on 127.0.0.1 only");
    }
  }
  if (const auto s = root["sim"]) {
    only_keys(s, "sim", {"seed", "plant"});
    if (s["plant"]) parse_sim_plant(s["plant"], "sim.plant", c.sim_plant);
    if (s["seed"]) {
      try {
        c.sim_seed = s["seed"].as<std::uint64_t>();
      } catch (const YAML::Exception&) {
        throw InvalidArgument(field_message("sim.seed", s["seed"].as<std::string>(""), "must be a non-negative integer"));
      }
    }
  }
  require(!(c.backend == Backend::kDaqmx && c.sim_plant.any()), "sim.plant", "(overrides)",
          "overrides the simulated rig's plant; backend daqmx drives a real rig");
  if (c.daqmx) {
    // One set of limits: the supervisor's (safety.channels) and the backend's must agree, and the
    // loop's rate is the DAQ's block rate.
    const auto& d = *c.daqmx;
    require(std::abs(d.loop_rate_Hz - c.control_rate_Hz) < 1e-9, "daqmx.loop_rate_Hz", d.loop_rate_Hz,
            "must equal rig.control_rate_Hz (" + std::to_string(c.control_rate_Hz) + "): one DAQ block per tick");
    for (std::size_t i = 0; i < kNumChannels; ++i) {
      const std::string name(kChannelNames[i]);
      require(std::abs(d.channel[i].limit_kV - c.channels[i].limit_kV) < 1e-9, "daqmx.channels." + name + ".limit_kV",
              d.channel[i].limit_kV, "must equal safety.channels." + name + ".limit_kV (" + std::to_string(c.channels[i].limit_kV) + ")");
      require(std::abs(d.channel[i].slew_kV_per_s - c.channels[i].slew_kV_per_s) < 1e-9,
              "daqmx.channels." + name + ".slew_kV_per_s", d.channel[i].slew_kV_per_s,
              "must equal safety.channels." + name + ".slew_kV_per_s (" + std::to_string(c.channels[i].slew_kV_per_s) + ")");
    }
    require(c.mocap.source != MocapSource::kQtm || !c.mocap.simulated_qtm, "mocap.simulated_qtm.enabled", "true",
            "serves the simulated rig's cameras; backend daqmx needs a real QTM");
    // mocap.source defaults to sim: the simulated rig's cameras, which see a simulated arm. On the
    // real rig they see nothing, and arming on mocap latched mocap_lost with no word of why.
    require(c.mocap.source == MocapSource::kQtm, "mocap.source", "sim",
            "the simulated cameras see the simulated rig, not this one; backend daqmx needs mocap.source: qtm "
            "with the lab's QTM (docs/MOCAP.md; qtm-probe --rest-pose gives the frame transform)");
  }
  return c;
}

std::string_view to_string(Backend b) { return b == Backend::kDaqmx ? "daqmx" : "sim"; }

namespace {

std::string read_text(const std::string& path) {
  std::string text;
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) throw IoError("cannot read rig config '" + path + "'");
  char buf[4096];
  std::size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) text.append(buf, n);
  std::fclose(f);
  return text;
}

/// `over` on top of `base`: mappings merge key by key, anything else replaces.
YAML::Node merged(const YAML::Node& base, const YAML::Node& over) {
  if (!base || !base.IsMap() || !over.IsMap()) return YAML::Clone(over);
  YAML::Node out = YAML::Clone(base);
  for (const auto& kv : over) {
    const auto key = kv.first.as<std::string>();
    out[key] = out[key] ? merged(out[key], kv.second) : YAML::Clone(kv.second);
  }
  return out;
}

/// A profile names the file it builds on with `extends:` (relative to itself), and changes only
/// what differs: config/sim-rig-qtm.yaml is config/sim-rig.yaml with QTM mocap.
YAML::Node load_node(const std::string& path, int depth) {
  YAML::Node n;
  try {
    n = YAML::Load(read_text(path));
  } catch (const YAML::Exception& e) {
    throw IoError(path + ": not valid YAML: " + e.what());
  }
  if (!n || !n.IsMap() || !n["extends"]) return n;
  require(depth < 4, path + ": extends", n["extends"].as<std::string>(""), "profiles nest at most 4 deep");
  const auto base_name = n["extends"].as<std::string>("");
  require(!base_name.empty(), path + ": extends", "\"\"", "must name a file");
  const auto slash = path.rfind('/');
  const std::string base_path = base_name[0] == '/' || slash == std::string::npos ? base_name : path.substr(0, slash + 1) + base_name;
  n.remove("extends");
  return merged(load_node(base_path, depth + 1), n);
}

}  // namespace

RigConfig load_rig_config(const std::string& path) {
  const auto node = load_node(path, 0);
  if (!node || node.IsNull()) return RigConfig{};
  YAML::Emitter e;
  e << node;
  return parse_rig_config(e.c_str(), path);
}

}  // namespace hasel::rig
