#pragma once
// The paper's experimental protocol on the simulated rig, in virtual time ([P] "Results and
// Discussion"): Table I, the open-loop range test, calibration, then every trajectory x feedback x
// controller combination.
#include <array>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "hasel/control/controller.h"
#include "hasel/control/inverse_model.h"
#include "hasel/control/tracking_metrics.h"
#include "hasel/control/trajectory.h"
#include "hasel/drivers/sim/fault_script.h"
#include "hasel/drivers/sim/sim_params.h"
#include "hasel/estimation/front_end.h"
#include "hasel/estimation/polynomial_model.h"
#include "hasel/rig/rig_config.h"
#include "hasel/safety/sensing_expectation.h"
#include "hasel/rig/rig_loop.h"

namespace hasel::experiments {

/// How far and how long the estimator's calibration path goes (issue 13; docs/EXPERIMENTS.md,
/// "Calibration coverage"): phase D of run_calibration and the live calibration's path, a spiral
/// out to `cone_deg` and hops spread over that cone.
struct CalibrationCoverage {
  /// The angle from rest the path reaches: the whole workspace cone (control::kWorkspaceConeRad)
  /// by default. Before issue 13 it was about 28 deg, and estimator_range latched at 37.8 deg.
  double cone_deg = 45.0;
  /// The hops' cone, just inside the edge the spiral has already been to (the spline through
  /// them overshoots; the paths pull a hop in where it would leave the cone).
  double hops_cone_deg = 45.0 - kHopsInside_deg;
  int hops = 80;  ///< phase D's hops, 4 s apart (run_calibration; the live path fits its duration)
  static constexpr double kHopsInside_deg = 1.0;
  /// The coverage for a cone: its spiral to the edge, its hops kHopsInside_deg inside.
  static CalibrationCoverage of(double cone_deg) {
    CalibrationCoverage c;
    c.cone_deg = cone_deg;
    c.hops_cone_deg = cone_deg - kHopsInside_deg;
    return c;
  }
};

struct ProtocolConfig {
  CalibrationCoverage calibration;
  drivers::sim::SimRigParams rig = drivers::sim::SimRigParams::paper_defaults();
  safety::SupervisorConfig supervisor;
  rig::RigLoopConfig loop;
  control::FfPiGains ff_pi;
  /// Every lock-in front end of the protocol (calibration, tracking, faults). Its tracker starts
  /// from the rig's nominal excitation frequency; with the reference withheld
  /// (rig.sensing.excitation_reference_sampled = false) the calibration tracks too.
  estimation::LockInConfig lockin;
  double paper_ss_control_lowpass_tau_s = 0.01;  ///< [P]: self-sensing needed a control low-pass
  double lead_in_s = 3.0;                        ///< smooth move to the trajectory's start
  double settle_s = 2.0;                         ///< hold there before the first period
  int repeats = 4;                               ///< periods run; the last is measured (3 warm-up: see EXPERIMENTS.md)
  std::string out_dir;                           ///< "" = write no run files
  /// The estimators' provenance, meta.json and GetInfo: hasel::version() (version/), set by
  /// shoulderd and shoulder-sim; empty in the tests. Not linked here, so a new version relinks
  /// only the programs that show it.
  std::string software_version;
};

/// Defaults shared by shoulder-sim and the tests.
ProtocolConfig default_protocol_config(std::uint64_t seed);
/// The defaults with a rig configuration file's values applied (the plant's arm length follows
/// rig.l_m_mm: the simulated rig models the arm the config describes).
ProtocolConfig protocol_config_from(const rig::RigConfig& rc, std::uint64_t seed);
/// sim.plant onto the simulated rig's parameters (rig/sim_plant_config.h; protocol_config_from
/// calls it, so shoulder-sim and shoulderd's simulated backend run the same plant).
void apply_plant_overrides(const rig::SimPlantOverrides& o, drivers::sim::SimRigParams& p);

struct Table1Result {
  std::string actuator;
  double load_g = 0, strain = 0, displacement_mm = 0, paper_displacement_mm = 0, error_pct = 0;
};
std::vector<Table1Result> run_table1(const ProtocolConfig& cfg);

struct OpenLoopResult {
  double phi_peak_to_peak_deg = 0, theta_peak_to_peak_deg = 0;
  double simulated_s = 0;
};
OpenLoopResult run_open_loop(const ProtocolConfig& cfg);

struct CalibrationResult {
  estimation::PolynomialModel paper_model;   ///< on the paper front end's features
  estimation::PolynomialModel lockin_model;  ///< on the lock-in front end's features
  control::ActuatorInverseModel inverse;
  std::vector<estimation::Sample> paper_training;  ///< A + B, to refit with the paper's mocap logs
  safety::SensingExpectation expectation;          ///< lock-in V_H against the lagged command (C + D)
  double simulated_s = 0;
  /// The closed-loop phases (B, C, D) that latched a fault, e.g. "D latched saturation at 55.26 s
  /// (...)": each was recorded up to its fault only, so the models (and the estimator's
  /// covered_cone_deg) describe what the rig did, not what the path asked. Empty when none did.
  std::vector<std::string> phase_faults;
};

/// The paper's recipe for its own model ([P] "Experiment Design"): the open-loop and mocap-feedback
/// calibration data plus the logs of its mocap-feedback runs of the evaluation trajectories.
void refit_paper_model(CalibrationResult& cal, const std::vector<estimation::Sample>& mocap_run_logs,
                       const ProtocolConfig& cfg);
CalibrationResult run_calibration(const ProtocolConfig& cfg);

/// One tick of a live calibration (shoulderd's Calibrate): what the loop saw, on mocap feedback.
struct LiveCalibrationSample {
  PerChannel sensing_V{};      ///< the lock-in front end's output
  PerChannel commanded_kV{};
  PerChannel q_mocap_mm{};     ///< T(x_mocap)
  double phi_mocap_rad = 0, theta_mocap_rad = 0;
  bool mocap_valid = false;
  /// The rest phase at 0 V, settled: these train the estimator only (not the inverse model nor
  /// the sensing expectation, which describe driven muscles).
  bool at_rest = false;
};
/// The live calibration ends with the rest pose at 0 V (phase R of run_calibration): this long,
/// of which the first kLiveCalibrationRestSettle_s (the outputs discharging, the arm settling)
/// are not used.
inline constexpr double kLiveCalibrationRest_s = 4.0;
inline constexpr double kLiveCalibrationRestSettle_s = 1.5;
/// The live calibration's covering path (joint space): a spiral out to the coverage's cone and
/// back over the first 40 %, then random hops 4 s apart across it, back at rest at the end. The
/// same recipe as phase D of run_calibration, fitted to `duration_s`.
std::vector<control::Waypoint> live_calibration_waypoints(double l_m_mm, double duration_s, std::uint64_t seed,
                                                          const CalibrationCoverage& coverage = {});
/// What a live calibration fits and loads.
struct LiveCalibrationFit {
  estimation::PolynomialModel model;        ///< lock-in features, inverse-RC transform
  control::ActuatorInverseModel inverse;
  safety::SensingExpectation expectation;
  /// The paper's model on the paper front end's features: what the paper's controller estimates
  /// from on self-sensing ([P]), fitted by the paper's recipe (paper_model_with_its_run_logs:
  /// shoulderd's simulated rig adds it on first use). fit_live_calibration leaves it empty: its
  /// path is our controller's co-contracted regime, and a paper model fitted on it ran away under
  /// the paper's PID (an outside test: `oscillation` on the lemniscate and the star, 17 mm).
  std::optional<estimation::PolynomialModel> paper_model;
};
/// Fits from consecutive samples (the first 0.2 s skipped: the front end's fill). Throws
/// InvalidArgument when there are too few valid samples to fit.
LiveCalibrationFit fit_live_calibration(const std::vector<LiveCalibrationSample>& samples, const ProtocolConfig& cfg,
                                        const std::string& sequence_description, std::uint64_t seed);

enum class ControllerKind { kPaper, kFfPi };
std::string to_string(ControllerKind k);
std::string to_string(rig::Feedback f);

/// What a controller is built from. The amplifier gains are the backend's (the rig's amplifiers,
/// not the simulator's parameters), the limits the supervisor's.
struct ControllerSpec {
  ControllerKind kind = ControllerKind::kFfPi;
  rig::Feedback feedback = rig::Feedback::kSelfSensing;
  control::PaperGainSet paper;          ///< kPaper: Table II's set for the run
  control::FfPiGains ff_pi;             ///< kFfPi
  control::ActuatorInverseModel inverse;  ///< kFfPi: the calibrated inverse actuator model
  PerChannel amplifier_gain_V_per_V{};
  PerChannel limit_kV{};
};
/// The one controller factory (shoulder-sim's experiments and shoulderd): the paper's PID with its
/// output low-pass on self-sensing feedback ([P]: needed there, not on mocap), or our FF+PI.
std::unique_ptr<control::Controller> make_controller(const ControllerSpec& spec, const ProtocolConfig& cfg);

struct TrackResult {
  std::string trajectory, feedback, controller;
  double rmse_mm = 0;            ///< metrics.reference_last_period_vs_truth (the paper's measured period)
  double estimate_rmse_mm = 0;   ///< metrics.estimate_last_period_vs_truth (whatever the feedback)
  control::TrackingReport metrics;  ///< every named figure (control/tracking_metrics.h)
  std::vector<control::ConeBand> cone_bands;  ///< the error by the reference's angle from rest
  double max_reference_deg = 0;   ///< the reference's largest angle from rest
  double max_error_mm = 0;
  double paper_rmse_mm = -1;     ///< the paper's figure for this combination, where it has one
  double simulated_s = 0;
  std::string csv_path;
  std::string fault = "none";   ///< the supervisor's latched fault at the end, if any
  double fault_t_s = 0;
  double peak_window_swing_mm = 0;  ///< the oscillation check's peak: the error's standard deviation over a window
  int peak_alternations = 0;      ///< the saturation check's most alternations in one window
};
/// Runs one combination. With `log`, appends (paper front-end features, mocap angles) of every tick.
TrackResult run_track(const ProtocolConfig& cfg, const CalibrationResult& cal, const std::string& trajectory,
                      rig::Feedback feedback, ControllerKind controller, std::uint64_t run_stream,
                      std::vector<estimation::Sample>* log = nullptr);

/// The paper controller's mocap-feedback runs of the lemniscate and the star (noise streams
/// kFirstTrackStream and the next), and their logs for refit_paper_model. `write_files[i]`: run i
/// writes its CSV to cfg.out_dir.
struct PaperMocapRuns {
  std::vector<TrackResult> runs;  ///< lemniscate, star
  std::vector<estimation::Sample> logs;
};
inline constexpr std::uint64_t kFirstTrackStream = 300;
PaperMocapRuns run_paper_mocap_runs(const ProtocolConfig& cfg, const CalibrationResult& cal,
                                    const std::array<bool, 2>& write_files);
/// The paper's model as shoulder-sim's protocol fits it before the paper controller's self-sensing
/// runs: cal's A + B with the logs of run_paper_mocap_runs. shoulderd's simulated rig fits it so,
/// on first use, from its start-up calibration (about 0.7 s of CPU).
estimation::PolynomialModel paper_model_with_its_run_logs(const ProtocolConfig& cfg, CalibrationResult cal);

/// `shoulder-sim fault`: our controller tracks a slow circle; the script's faults fire at their
/// times (simulated seconds since the rig started); the supervisor's response is measured.
struct FaultRunResult {
  std::string fault = "none";          ///< latched code
  int channel = -1;
  double injected_s = -1, detected_s = -1;  ///< first scripted event; the latch
  int detection_ticks = -1;            ///< ticks from the first event to the latch
  int zero_commanded_ticks = -1;       ///< ticks from the latch until every channel commands 0
  double hv_below_60V_s = -1;          ///< from the latch until every HASEL is below 60 V
  double watchdog_trip_ms = -1;        ///< heartbeat age at the trip (loop_stall)
  double peak_commanded_kV = 0;        ///< after the latch (never above what it was)
  std::string response;
  std::string log_path;                ///< the safety log with the fault's black box
};
FaultRunResult run_fault_script(const ProtocolConfig& cfg, const CalibrationResult& cal,
                                const drivers::sim::FaultScript& script, rig::Feedback feedback);

/// The workspace test (issue 13): a spiral from the centre out to the cone's edge and back. The
/// angle from rest rises as a half sine over the period while the tip turns about the rest axis.
/// Not a paper trajectory: the paper's stay within about 20 deg.
struct ConeSpiralSpec {
  double period_s = 120.0;
  double max_angle_deg = 45.0;  ///< control::kWorkspaceConeRad: the edge the motion limits allow
  double turn_s = 24.0;         ///< one turn; 37 mm/s at the edge, the lemniscate's peak is ~20
};
/// The spiral as joint-space waypoints 0.1 s apart (what a client sends shoulderd as well).
std::vector<control::Waypoint> cone_spiral(double l_m_mm, const ConeSpiralSpec& spec);

/// "lemniscate", "star" (the paper's) or "spiral" (cone_spiral).
std::unique_ptr<control::Trajectory> make_evaluation_trajectory(const std::string& name, double l_m_mm);
/// Periods run of each: the spiral once, the paper's `repeats` times.
int evaluation_repeats(const std::string& name, int repeats);

}  // namespace hasel::experiments
