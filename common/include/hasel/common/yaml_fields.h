#pragma once
// Reading a configuration's YAML fields with errors that name the key, the value and the reason:
// the one set of helpers for the rig config (rig/) and the DAQmx section (drivers/daqmx). Header
// only: a target that includes it links yaml-cpp itself.
#include <yaml-cpp/yaml.h>

#include <cmath>
#include <cstdio>
#include <initializer_list>
#include <set>
#include <string>
#include <string_view>

#include "hasel/common/error.h"

namespace hasel::yaml_fields {

/// Throws unless `n` is a mapping whose keys are all in `allowed`; `kind` names whose keys they
/// are in the error ("rig configuration", "daqmx").
inline void only_keys(const YAML::Node& n, const std::string& path, std::initializer_list<std::string_view> allowed,
                      std::string_view kind) {
  if (!n.IsMap()) throw InvalidArgument(field_message(path, "(not a mapping)", "must be a mapping"));
  const std::set<std::string_view> ok(allowed);
  for (const auto& kv : n) {
    const auto key = kv.first.as<std::string>();
    if (!ok.count(key))
      throw InvalidArgument(field_message(path + "." + key, "(unknown key)", "not a " + std::string(kind) + " key"));
  }
}

/// A finite number in [lo, hi]; `fallback` when the key is absent.
inline double number(const YAML::Node& n, const std::string& path, double lo, double hi, double fallback) {
  if (!n) return fallback;
  double v = 0;
  try {
    v = n.as<double>();
  } catch (const YAML::Exception&) {
    const std::string what = n.IsNull() ? "(empty)" : n.IsScalar() ? n.as<std::string>() : "(not a scalar)";
    throw InvalidArgument(field_message(path, what, "must be a number"));
  }
  // The bounds as written (%g: "[0, 4]", not std::to_string's "[0.000000, 4.000000]").
  char range[64];
  std::snprintf(range, sizeof range, "must be in [%g, %g]", lo, hi);
  require(std::isfinite(v) && v >= lo && v <= hi, path, v, range);
  return v;
}

/// A non-empty string; `fallback` when the key is absent.
inline std::string text(const YAML::Node& n, const std::string& path, const std::string& fallback) {
  if (!n) return fallback;
  if (!n.IsScalar()) throw InvalidArgument(field_message(path, "(not a scalar)", "must be a string"));
  const auto v = n.as<std::string>();
  require(!v.empty(), path, "\"\"", "must not be empty");
  return v;
}

}  // namespace hasel::yaml_fields
