#include "hasel/rig/sim_plant_config.h"

#include <yaml-cpp/yaml.h>

#include <set>

#include "hasel/common/error.h"
#include "hasel/common/yaml_fields.h"

namespace hasel::rig {
namespace {

// Hard ranges: what the plant model can represent without breaking (a zero lag would be a step;
// a negative noise is no noise). The plausible ranges, narrower, are in docs/SIMULATED_RIG.md.
struct Range {
  const char* key;
  double lo, hi;
};

double scalar(const YAML::Node& n, const std::string& path, const Range& r) {
  return yaml_fields::number(n, path, r.lo, r.hi, 0.0);
}

/// One number for all four actuators, or a list of four (phi1, phi2, theta1, theta2).
PerChannel per_channel(const YAML::Node& n, const std::string& path, const Range& r) {
  PerChannel v{};
  if (n.IsSequence()) {
    if (n.size() != kNumChannels)
      throw InvalidArgument(field_message(path, "(a list of " + std::to_string(n.size()) + ")",
                                          "must be one number, or a list of 4 (phi1, phi2, theta1, theta2)"));
    for (std::size_t i = 0; i < kNumChannels; ++i)
      v[i] = yaml_fields::number(n[i], path + "[" + std::to_string(i) + "]", r.lo, r.hi, 0.0);
    return v;
  }
  v.fill(yaml_fields::number(n, path, r.lo, r.hi, 0.0));
  return v;
}

}  // namespace


void merge_overrides(SimPlantOverrides& into, const SimPlantOverrides& from) {
  for_each_override_key([&](const char*, auto member) {
    if (from.*member) into.*member = from.*member;
  });
}

bool SimPlantOverrides::any() const {
  bool set = false;
  for_each_override_key([&](const char*, auto member) { set = set || (this->*member).has_value(); });
  return set;
}

void parse_sim_plant(const YAML::Node& n, const std::string& path, SimPlantOverrides& out) {
  using D = std::optional<double> SimPlantOverrides::*;
  using P = std::optional<PerChannel> SimPlantOverrides::*;
  struct ScalarKey {
    Range r;
    D field;
  };
  struct ChannelKey {
    Range r;
    P field;
  };
  static const ScalarKey scalars[] = {
      {{"sensing_noise_scale", 0.0, 20.0}, &SimPlantOverrides::sensing_noise_scale},
      {{"excitation_drift", 0.0, 0.05}, &SimPlantOverrides::excitation_drift},
      {{"generator_detune_fraction", -0.02, 0.02}, &SimPlantOverrides::generator_detune_fraction},
      {{"generator_drift_fraction", 0.0, 0.02}, &SimPlantOverrides::generator_drift_fraction},
      {{"joint_damping_scale", 0.05, 20.0}, &SimPlantOverrides::joint_damping_scale},
      {{"mocap_noise_scale", 0.0, 50.0}, &SimPlantOverrides::mocap_noise_scale},
      {{"mocap_drop_probability", 0.0, 0.5}, &SimPlantOverrides::mocap_drop_probability},
      {{"mocap_latency_s", 0.0, 0.1}, &SimPlantOverrides::mocap_latency_s},
  };
  static const ChannelKey channels[] = {
      {{"q_free_scale", 0.5, 1.5}, &SimPlantOverrides::q_free_scale},
      {{"F_block_scale", 0.3, 3.0}, &SimPlantOverrides::F_block_scale},
      {{"hydraulic_tau_s", 0.001, 0.2}, &SimPlantOverrides::hydraulic_tau_s},
      {{"extra_lag_s", 0.0, 0.2}, &SimPlantOverrides::extra_lag_s},
      {{"slack_scale", 0.0, 4.0}, &SimPlantOverrides::slack_scale},
  };
  if (n.IsNull()) return;  // `plant:` with nothing under it: no override
  if (!n.IsMap()) throw InvalidArgument(field_message(path, "(not a mapping)", "must be a mapping of plant overrides"));
  std::set<std::string> seen;
  for (const auto& kv : n) {
    const auto key = kv.first.as<std::string>();
    const std::string p = path + "." + key;
    if (!seen.insert(key).second) throw InvalidArgument(field_message(p, "(twice)", "is given twice"));
    bool known = false;
    for (const auto& s : scalars)
      if (key == s.r.key) {
        out.*(s.field) = scalar(kv.second, p, s.r);
        known = true;
      }
    for (const auto& c : channels)
      if (key == c.r.key) {
        out.*(c.field) = per_channel(kv.second, p, c.r);
        known = true;
      }
    if (!known) throw InvalidArgument(field_message(p, "(unknown key)", "not a sim.plant override (docs/SIMULATED_RIG.md)"));
  }
}

}  // namespace hasel::rig
