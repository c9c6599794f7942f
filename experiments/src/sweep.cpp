#include "hasel/experiments/sweep.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <map>
#include <mutex>
#include <thread>

#include "hasel/common/error.h"

namespace hasel::experiments {

std::vector<TrackCombo> paper_combos() {
  std::vector<TrackCombo> out;
  for (auto c : {ControllerKind::kPaper, ControllerKind::kFfPi})
    for (auto f : {rig::Feedback::kMocap, rig::Feedback::kSelfSensing})
      for (const char* t : {"lemniscate", "star"}) out.push_back({t, f, c});
  return out;
}

ProtocolTracks run_protocol_tracks(const ProtocolConfig& cfg_in, const std::vector<TrackCombo>& combos,
                                   double extra_lag_after_s) {
  ProtocolTracks out;
  auto cfg = cfg_in;
  out.cal = run_calibration(cfg);
  out.simulated_s += out.cal.simulated_s;
  // A perturbed plant (docs/SIMULATED_RIG.md): the HASELs got slower after the calibration.
  if (extra_lag_after_s > 0.0)
    for (auto& h : cfg.rig.hasel) h.extra_lag_s = extra_lag_after_s;
  std::vector<TrackResult> done(combos.size());
  std::vector<bool> ran(combos.size(), false);
  std::uint64_t stream = kFirstTrackStream;  // each run's noise: the same streams as before this was shared
  const auto is_paper_ss = [](const TrackCombo& c) {
    return c.controller == ControllerKind::kPaper && c.feedback == rig::Feedback::kSelfSensing;
  };
  if (std::any_of(combos.begin(), combos.end(), is_paper_ss)) {
    // The paper fitted its model on its mocap-feedback logs before the self-sensing runs.
    const std::array<const char*, 2> names{"lemniscate", "star"};
    std::array<std::ptrdiff_t, 2> at{};
    std::array<bool, 2> asked{};
    for (std::size_t i = 0; i < 2; ++i) {
      const TrackCombo mocap{names[i], rig::Feedback::kMocap, ControllerKind::kPaper};
      at[i] = std::find(combos.begin(), combos.end(), mocap) - combos.begin();
      asked[i] = at[i] != static_cast<std::ptrdiff_t>(combos.size());  // not asked for: no run files
    }
    auto pm = run_paper_mocap_runs(cfg, out.cal, asked);
    stream += 2;
    for (std::size_t i = 0; i < 2; ++i) {
      out.simulated_s += pm.runs[i].simulated_s;
      if (!asked[i]) continue;
      const auto k = static_cast<std::size_t>(at[i]);
      done[k] = std::move(pm.runs[i]);
      ran[k] = true;
    }
    refit_paper_model(out.cal, pm.logs, cfg);
  }
  for (std::size_t k = 0; k < combos.size(); ++k) {
    if (ran[k]) continue;
    const auto& c = combos[k];
    done[k] = run_track(cfg, out.cal, c.trajectory, c.feedback, c.controller, stream++);
    out.simulated_s += done[k].simulated_s;
  }
  out.tracks = std::move(done);
  return out;
}

std::vector<SweepRun> run_sweep(const rig::RigConfig& base, const std::vector<SweepPoint>& points, unsigned jobs,
                                const std::function<void(std::size_t, std::size_t)>& progress) {
  std::vector<SweepRun> runs(points.size());
  std::atomic<std::size_t> next{0}, finished{0};
  std::mutex progress_mu;
  const auto worker = [&] {
    for (std::size_t i; (i = next.fetch_add(1)) < points.size();) {
      auto& run = runs[i];
      run.point = points[i];
      try {
        auto rc = base;
        rig::merge_overrides(rc.sim_plant, points[i].overrides);
        auto cfg = protocol_config_from(rc, points[i].seed);
        cfg.out_dir.clear();  // a sweep writes its table, not a CSV per run
        auto t = run_protocol_tracks(cfg, paper_combos());
        run.tracks = std::move(t.tracks);
        run.calibration_phase_faults = std::move(t.cal.phase_faults);
      } catch (const std::exception& e) {  // one bad point never ends the sweep
        run.error = e.what();
      }
      const auto n = finished.fetch_add(1) + 1;
      if (progress) {
        std::lock_guard<std::mutex> lock(progress_mu);
        progress(n, points.size());
      }
    }
  };
  std::vector<std::thread> pool;
  const unsigned n = std::max(1u, std::min<unsigned>(jobs, static_cast<unsigned>(points.size())));
  for (unsigned k = 0; k < n; ++k) pool.emplace_back(worker);
  for (auto& t : pool) t.join();
  return runs;
}

std::vector<SweepSummaryRow> summarize(const std::vector<SweepRun>& runs) {
  const auto combos = paper_combos();
  std::vector<std::string> labels;
  for (const auto& r : runs)
    if (std::find(labels.begin(), labels.end(), r.point.label) == labels.end()) labels.push_back(r.point.label);
  std::vector<SweepSummaryRow> rows;
  for (const auto& label : labels) {
    const std::size_t first = rows.size();
    for (std::size_t k = 0; k < combos.size(); ++k) {
      SweepSummaryRow row;
      row.label = label;
      row.combo = combos[k];
      std::vector<double> v;
      for (const auto& r : runs) {
        if (r.point.label != label) continue;
        ++row.runs;
        if (!r.error.empty() || k >= r.tracks.size()) {
          ++row.faults;  // a run that could not be made counts against the combo
          continue;
        }
        const auto& t = r.tracks[k];
        // A run that latched a fault tracked nothing after it (the arm ramps down): it counts as
        // a fault, not as a tracking figure.
        if (t.fault != "none") ++row.faults;
        else if (std::isfinite(t.rmse_mm)) v.push_back(t.rmse_mm);
      }
      row.tracked = v.size();
      if (v.empty()) {
        row.mean_rmse_mm = row.p95_rmse_mm = row.max_rmse_mm = std::numeric_limits<double>::quiet_NaN();
      } else {
        std::sort(v.begin(), v.end());
        double sum = 0.0;
        for (double x : v) sum += x;
        row.mean_rmse_mm = sum / static_cast<double>(v.size());
        // Nearest rank: the smallest value with at least 95 % of the runs at or below it.
        const auto rank = static_cast<std::size_t>(std::ceil(0.95 * static_cast<double>(v.size())));
        row.p95_rmse_mm = v[std::max<std::size_t>(rank, 1) - 1];
        row.max_rmse_mm = v.back();
      }
      rows.push_back(row);
    }
    for (std::size_t k = first; k < rows.size(); ++k) {
      auto& row = rows[k];
      if (row.combo.feedback != rig::Feedback::kSelfSensing) continue;
      for (std::size_t m = first; m < rows.size(); ++m)
        if (rows[m].combo.feedback == rig::Feedback::kMocap && rows[m].combo.controller == row.combo.controller &&
            rows[m].combo.trajectory == row.combo.trajectory && rows[m].tracked > 0 && row.tracked > 0)
          row.ss_over_bm = row.mean_rmse_mm / rows[m].mean_rmse_mm;
    }
  }
  return rows;
}

std::vector<std::uint64_t> parse_seed_list(const std::string& text, const std::string& flag) {
  std::vector<std::uint64_t> out;
  std::size_t at = 0;
  const auto bad = [&](const std::string& why) { return InvalidArgument(field_message(flag, text, why)); };
  while (at <= text.size()) {
    const auto comma = text.find(',', at);
    const auto part = text.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    const auto dash = part.find('-');
    try {
      std::size_t used = 0;
      const std::uint64_t lo = std::stoull(part.substr(0, dash), &used);
      if (used != part.substr(0, dash).size()) throw bad("expected seeds like 1-20 or 1,3,5-7");
      std::uint64_t hi = lo;
      if (dash != std::string::npos) {
        const auto tail = part.substr(dash + 1);
        hi = std::stoull(tail, &used);
        if (used != tail.size()) throw bad("expected seeds like 1-20 or 1,3,5-7");
      }
      if (hi < lo) throw bad("a range must go up (" + part + ")");
      if (hi - lo > 10000 || out.size() + (hi - lo) > 10000) throw bad("at most 10000 seeds");
      for (std::uint64_t s = lo; s <= hi; ++s) out.push_back(s);
    } catch (const std::logic_error&) {  // stoull: not a number, or out of range
      throw bad("expected seeds like 1-20 or 1,3,5-7");
    }
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  if (out.empty()) throw bad("no seeds");
  // A seed given twice would run one rig twice and count it twice in the summary.
  auto sorted = out;
  std::sort(sorted.begin(), sorted.end());
  if (const auto d = std::adjacent_find(sorted.begin(), sorted.end()); d != sorted.end())
    throw bad("seed " + std::to_string(*d) + " is given twice");
  return out;
}

}  // namespace hasel::experiments
