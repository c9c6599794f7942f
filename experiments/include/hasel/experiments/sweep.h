#pragma once
// The paper's tracking protocol on one rig, and over many (issue 13, robustness studies without
// C++): `shoulder-sim paper` runs it once, `shoulder-sim sweep` over seeds and sim.plant
// overrides, on every core.
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_config.h"

namespace hasel::experiments {

struct TrackCombo {
  std::string trajectory;  ///< lemniscate | star
  rig::Feedback feedback = rig::Feedback::kMocap;
  ControllerKind controller = ControllerKind::kFfPi;
  bool operator==(const TrackCombo&) const = default;
};
/// Every combination of the paper's protocol: controller x feedback x trajectory.
std::vector<TrackCombo> paper_combos();

struct ProtocolTracks {
  CalibrationResult cal;            ///< with the paper's model refit on its mocap logs, if it ran
  std::vector<TrackResult> tracks;  ///< one per combo, in order
  double simulated_s = 0.0;
};
/// Calibrates, then runs `combos`. As the paper did ([P] "Experiment Design"), the paper
/// controller's model is refit on the logs of its mocap runs before any self-sensing run of it
/// (those mocap runs happen first, also when `combos` does not list them). `extra_lag_after_s`
/// slows every HASEL after the calibration (`track --extra-lag-ms`).
ProtocolTracks run_protocol_tracks(const ProtocolConfig& cfg, const std::vector<TrackCombo>& combos,
                                   double extra_lag_after_s = 0.0);

/// One point of a sweep: a seed and a set of sim.plant overrides (`label` names them, "" none).
struct SweepPoint {
  std::uint64_t seed = 1;
  rig::SimPlantOverrides overrides;
  std::string label;
};
struct SweepRun {
  SweepPoint point;
  std::vector<TrackResult> tracks;  ///< paper_combos() order
  std::string error;                ///< the run threw (an invalid rig): its message
  std::vector<std::string> calibration_phase_faults;  ///< CalibrationResult::phase_faults
};
/// Runs every point on `jobs` threads (the paper protocol each), calling `progress(done, total)`
/// from the thread that finished one. `base` is the rig config the points modify.
std::vector<SweepRun> run_sweep(const rig::RigConfig& base, const std::vector<SweepPoint>& points, unsigned jobs,
                                const std::function<void(std::size_t, std::size_t)>& progress);

/// One row of a sweep's summary: a combo over every point of one override label.
struct SweepSummaryRow {
  std::string label;
  TrackCombo combo;
  std::size_t runs = 0, faults = 0;
  std::size_t tracked = 0;  ///< runs without a fault: the RMSE figures are over these (NaN: none)
  double mean_rmse_mm = 0.0, p95_rmse_mm = 0.0, max_rmse_mm = 0.0;
  /// Self-sensing rows: this mean over the same controller's and trajectory's mocap mean (the
  /// paper's SS/BM, benchmark = mocap feedback); 0 on mocap rows, or when either has no run
  /// without a fault.
  double ss_over_bm = 0.0;
};
std::vector<SweepSummaryRow> summarize(const std::vector<SweepRun>& runs);

/// "1-20", "1,3,5-7" -> seeds; throws InvalidArgument naming `flag`.
std::vector<std::uint64_t> parse_seed_list(const std::string& text, const std::string& flag);

}  // namespace hasel::experiments
