#include "hasel/rig/sim_plant_config.h"

#include <yaml-cpp/yaml.h>

#include <set>
#include <type_traits>

#include "hasel/common/error.h"
#include "hasel/common/yaml_fields.h"

namespace hasel::rig {
namespace {

/// One number for all four actuators, or a list of four (phi1, phi2, theta1, theta2).
PerChannel per_channel(const YAML::Node& n, const std::string& path, double lo, double hi) {
  PerChannel v{};
  if (n.IsSequence()) {
    if (n.size() != kNumChannels)
      throw InvalidArgument(field_message(path, "(a list of " + std::to_string(n.size()) + ")",
                                          "must be one number, or a list of 4 (phi1, phi2, theta1, theta2)"));
    for (std::size_t i = 0; i < kNumChannels; ++i)
      v[i] = yaml_fields::number(n[i], path + "[" + std::to_string(i) + "]", lo, hi, 0.0);
    return v;
  }
  v.fill(yaml_fields::number(n, path, lo, hi, 0.0));
  return v;
}

}  // namespace

void merge_overrides(SimPlantOverrides& into, const SimPlantOverrides& from) {
  for_each_override_key([&](const char*, auto member, double, double) {
    if (from.*member) into.*member = from.*member;
  });
}

bool SimPlantOverrides::any() const {
  bool set = false;
  for_each_override_key([&](const char*, auto member, double, double) { set = set || (this->*member).has_value(); });
  return set;
}

void parse_sim_plant(const YAML::Node& n, const std::string& path, SimPlantOverrides& out) {
  if (n.IsNull()) return;  // `plant:` with nothing under it: no override
  if (!n.IsMap()) throw InvalidArgument(field_message(path, "(not a mapping)", "must be a mapping of plant overrides"));
  std::set<std::string> seen;
  for (const auto& kv : n) {
    const auto key = kv.first.as<std::string>();
    const std::string p = path + "." + key;
    if (!seen.insert(key).second) throw InvalidArgument(field_message(p, "(twice)", "is given twice"));
    bool known = false;
    for_each_override_key([&](const char* k, auto member, double lo, double hi) {
      if (key != k) return;
      known = true;
      if constexpr (std::is_same_v<typename std::decay_t<decltype(out.*member)>::value_type, double>)
        out.*member = yaml_fields::number(kv.second, p, lo, hi, 0.0);
      else
        out.*member = per_channel(kv.second, p, lo, hi);
    });
    if (!known) throw InvalidArgument(field_message(p, "(unknown key)", "not a sim.plant override (docs/SIMULATED_RIG.md)"));
  }
}

}  // namespace hasel::rig
