#pragma once
// shoulder-sim's JSON of an estimator and of a tracking run: one writer for `paper`, `track` and
// `sweep`.
#include <nlohmann/json.hpp>

#include <string>
#include <string_view>

#include "hasel/experiments/protocol.h"

namespace hasel::experiments::json_out {

inline nlohmann::ordered_json model_json(const estimation::PolynomialModel& m) {
  const auto& mt = m.metrics();
  return {{"front_end", m.provenance().front_end},
          {"test_rmse_deg", {{"phi", mt.test_rmse_phi_deg}, {"theta", mt.test_rmse_theta_deg}}},
          {"train_rmse_deg", {{"phi", mt.train_rmse_phi_deg}, {"theta", mt.train_rmse_theta_deg}}},
          {"r2", mt.r2},
          {"train_samples", mt.train_samples},
          {"test_samples", mt.test_samples},
          {"covered_cone_deg", mt.covered_cone_deg}};
}

inline nlohmann::ordered_json track_json(const TrackResult& r) {
  nlohmann::ordered_json j = {{"trajectory", r.trajectory}, {"feedback", r.feedback}, {"controller", r.controller},
                              {"rmse_mm", r.rmse_mm}, {"estimate_rmse_mm", r.estimate_rmse_mm},
                              {"max_error_mm", r.max_error_mm}};
  if (r.paper_rmse_mm > 0) j["paper_rmse_mm"] = r.paper_rmse_mm;
  // Every named figure, as shoulderd's meta.json has them (null: not known on this run).
  nlohmann::ordered_json m;
  control::for_each_metric(r.metrics, [&](std::string_view name, const control::Rmse& x) {
    m[std::string(name)] = x.known() ? nlohmann::ordered_json(x.mm) : nlohmann::ordered_json(nullptr);
  });
  j["metrics"] = m;
  auto known = [](const control::Rmse& x) { return x.known() ? nlohmann::ordered_json(x.mm) : nlohmann::ordered_json(nullptr); };
  auto bands = nlohmann::ordered_json::array();
  for (const auto& b : r.cone_bands)
    bands.push_back({{"from_deg", b.from_deg}, {"to_deg", b.to_deg},
                     {"reference_vs_truth_mm", known(b.reference_vs_truth)},
                     {"estimate_vs_truth_mm", known(b.estimate_vs_truth)},
                     {"reference_vs_mocap_mm", known(b.reference_vs_mocap)},
                     {"samples", b.reference_vs_truth.samples}});
  j["cone_bands"] = bands;
  j["max_reference_deg"] = r.max_reference_deg;
  if (!r.csv_path.empty()) j["csv"] = r.csv_path;
  j["fault"] = r.fault;
  j["peak_window_swing_mm"] = r.peak_window_swing_mm;
  j["peak_alternations"] = r.peak_alternations;
  return j;
}

}  // namespace hasel::experiments::json_out
