#pragma once
// One recorded tick's columns: the names and units every writer uses (shoulderd's state.csv,
// shoulder-sim's run files, `shoulderctl stream` and every `--json` tick, the web console's feed).
// docs/DATA.md documents them; clients/python/hasel_shoulder/_schema.py is the Python copy, and
// tests/integration/test_schema.py checks every writer and the doc against it (issue 15).
//
// Names follow the public API's RigState fields (proto/hasel/shoulder/v1/shoulder.proto), flattened:
// a Vector3 `reference` becomes reference_{x,y,z}_mm and a per-channel `commanded_kV` becomes
// commanded_{phi1,phi2,theta1,theta2}_kV. Built outside the loop only (header rows, tests).
#include <string>
#include <string_view>
#include <vector>

#include "hasel/common/channels.h"

namespace hasel::tick_schema {

/// Written into every meta.json (`schema_version`). 1: the column names before issue 15 (ref_x_mm,
/// qr_phi1_mm, cmd_phi1_kV, ...), still read by the Python readers.
inline constexpr int kVersion = 2;

/// The columns every source has, in the order state.csv writes them.
inline std::vector<std::string> core_columns() {
  std::vector<std::string> c{"sequence", "t_s", "state"};
  for (const char* v : {"reference", "estimate", "mocap"})
    for (const char* a : {"x", "y", "z"}) c.push_back(std::string(v) + "_" + a + "_mm");
  for (const char* f : {"estimate_valid", "estimate_in_range", "mocap_valid"}) c.emplace_back(f);
  const auto per_channel = [&](std::string_view group, std::string_view unit) {
    for (auto ch : kChannelNames) c.push_back(std::string(group) + "_" + std::string(ch) + "_" + std::string(unit));
  };
  per_channel("q_ref", "mm");
  per_channel("q_est", "mm");
  per_channel("commanded", "kV");
  per_channel("sensing", "V");
  for (const char* f : {"latched_fault", "latched_fault_channel", "tick_compute_s", "overruns"}) c.emplace_back(f);
  return c;
}

/// What only a simulated run knows, after the core columns in shoulder-sim's files: the true tip,
/// its tendon lengths, and whether the tick is in the measured (scored) period.
inline std::vector<std::string> simulation_columns() {
  std::vector<std::string> c;
  for (const char* a : {"x", "y", "z"}) c.push_back(std::string("truth_") + a + "_mm");
  for (auto ch : kChannelNames) c.push_back("q_truth_" + std::string(ch) + "_mm");
  c.emplace_back("measured");
  return c;
}

/// The CSV header line (with its newline) of these columns.
inline std::string csv_header(const std::vector<std::string>& columns) {
  std::string h;
  for (const auto& n : columns) (h += h.empty() ? "" : ",") += n;
  return h + "\n";
}

}  // namespace hasel::tick_schema
