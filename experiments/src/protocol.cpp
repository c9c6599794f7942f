#include "hasel/experiments/protocol.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iomanip>
#include <numbers>
#include <optional>
#include <sstream>

#include "hasel/common/error.h"
#include "hasel/common/rng.h"
#include "hasel/common/tick_schema.h"
#include "hasel/control/kinematics.h"
#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/rig/rig_assembly.h"
#include "hasel/drivers/sim/single_hasel_rig.h"
#include "hasel/safety/fault_log.h"
#include "hasel/safety/watchdog.h"

namespace hasel::experiments {

namespace {
constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kDegToRad = std::numbers::pi / 180.0;

/// Drives the rig from a voltage program (kV per channel over time): the open-loop experiments.
class OpenLoopController final : public control::Controller {
 public:
  explicit OpenLoopController(std::function<PerChannel(double)> program) : program_(std::move(program)) {}
  void reset() override {}
  void update(const control::ControlInput& in, PerChannel& request_kV) override { request_kV = program_(in.t_s); }
  std::string_view name() const override { return "open-loop"; }

 private:
  std::function<PerChannel(double)> program_;
};

/// One simulated rig with its supervisor and loop, freshly at rest and disarmed.
struct Stack {
  // The simulated backend with the safety chain wired as shoulderd wires it (rig::RigAssembly:
  // HV enable and the interlock included), in virtual time, so no watchdog.
  Stack(const ProtocolConfig& cfg, std::uint64_t run_stream)
      : params(with_stream(cfg.rig, run_stream)),
        backend(params),
        assembly(rig::RigDevices::of(backend), {cfg.supervisor, cfg.loop, std::chrono::nanoseconds(0)}),
        rig(backend.rig()),
        supervisor(assembly.supervisor()),
        loop(assembly.loop()),
        paper_fe(estimation::PaperFrontEndConfig{}, params.sensing.sample_rate_Hz, cfg.loop.tick_s),
        lockin_fe(cfg.lockin, params.sensing.sample_rate_Hz, cfg.loop.tick_s, rig.daq().block_size()) {}
  static drivers::sim::SimRigParams with_stream(drivers::sim::SimRigParams p, std::uint64_t s) {
    p.run_stream = s;
    return p;
  }
  drivers::sim::SimRigParams params;
  drivers::sim::SimBackend backend;
  rig::RigAssembly assembly;
  drivers::sim::SimRig& rig;
  safety::Supervisor& supervisor;
  rig::RigLoop& loop;
  estimation::PaperFrontEnd paper_fe;
  estimation::LockInFrontEnd lockin_fe;

  /// Arms and runs the self test (Arming) with no trajectory, then starts running. Throws when the
  /// supervisor refuses: an experiment must not run disarmed without saying so.
  void arm_and_start(bool needs_estimator, bool estimator_loaded) {
    const auto r = supervisor.arm(needs_estimator, estimator_loaded);
    if (!r.ok) throw Error("arm: " + std::string(r.message()));
    rig::TickRecord rec;
    for (int k = 0; k < 100 && supervisor.state() == safety::SupervisorState::kArming; ++k) loop.tick(rec);
    const auto s = supervisor.start_running();
    if (!s.ok) throw Error("start: " + std::string(s.message()) + " (latched: " + std::string(safety::to_string(supervisor.latched().code)) + ")");
  }
};

PerChannel amp_gains(const ProtocolConfig& cfg) {
  PerChannel g{};
  for (std::size_t i = 0; i < kNumChannels; ++i) g[i] = cfg.rig.amplifier[i].gain_V_per_V;
  return g;
}
PerChannel limits(const ProtocolConfig& cfg) {
  PerChannel l{};
  for (std::size_t i = 0; i < kNumChannels; ++i) l[i] = cfg.supervisor.output.channel[i].limit_kV;
  return l;
}

std::size_t ticks_for(double seconds, double tick_s) { return static_cast<std::size_t>(std::llround(seconds / tick_s)); }

/// Random joint-space waypoints over the workspace disk: a calibration path that is neither the
/// lemniscate nor the star.
std::vector<control::Waypoint> random_waypoints(std::uint64_t seed, int count, double spacing_s, double radius_deg) {
  Rng rng(seed);
  std::vector<control::Waypoint> w;
  w.push_back({0.0, 0.0, 0.0});
  for (int i = 1; i <= count; ++i) {
    const double r = radius_deg * std::sqrt(rng.uniform()), a = 2.0 * std::numbers::pi * rng.uniform();
    w.push_back({i * spacing_s, r * std::sin(a) * kDegToRad, r * std::cos(a) * kDegToRad});
  }
  w.push_back({(count + 1) * spacing_s, 0.0, 0.0});
  return w;
}

/// An Archimedean spiral out to `radius_mm` and back.
std::vector<control::Waypoint> spiral(double l_m, double duration_s, double radius_mm, double turn_s, double sign) {
  std::vector<control::Waypoint> w;
  const double dt = 0.1;
  for (double t = 0.0; t <= duration_s + 1e-9; t += dt) {
    const double r = radius_mm * std::sin(std::numbers::pi * t / duration_s);
    const double a = sign * 2.0 * std::numbers::pi * t / turn_s;
    const auto e = euler_from_tip(control::project_to_sphere(r * std::cos(a), r * std::sin(a), l_m));
    w.push_back({t, e.phi_rad, e.theta_rad});
  }
  return w;
}

double paper_rmse(const std::string& traj, rig::Feedback fb, ControllerKind c) {
  if (c != ControllerKind::kPaper) return -1.0;
  // [P] "Task Space Control".
  if (traj == "lemniscate") return fb == rig::Feedback::kMocap ? 2.869 : 4.245;
  if (traj == "star") return fb == rig::Feedback::kMocap ? 2.798 : 3.407;
  return -1.0;
}

control::PaperRun paper_run(const std::string& traj, rig::Feedback fb) {
  const bool ss = fb == rig::Feedback::kSelfSensing;
  if (traj == "star") return ss ? control::PaperRun::kStarSelfSensing : control::PaperRun::kStarMocap;
  return ss ? control::PaperRun::kLemniscateSelfSensing : control::PaperRun::kLemniscateMocap;
}

void write_csv_header(std::ostream& os) {
  // docs/DATA.md's columns (common/tick_schema.h): shoulderd's state.csv, then what only a
  // simulated run knows (the true tip, its tendon lengths, the measured period).
  auto cols = tick_schema::core_columns();
  for (auto& c : tick_schema::simulation_columns()) cols.push_back(std::move(c));
  os << tick_schema::csv_header(cols);
}
}  // namespace

std::string to_string(ControllerKind k) { return k == ControllerKind::kPaper ? "paper" : "ff-pi"; }
std::string to_string(rig::Feedback f) { return f == rig::Feedback::kMocap ? "mocap" : "self-sensing"; }

ProtocolConfig default_protocol_config(std::uint64_t seed) {
  ProtocolConfig c;
  c.rig = drivers::sim::SimRigParams::paper_defaults(seed);
  c.loop.tick_s = 1.0 / c.rig.control_rate_Hz;
  c.loop.l_m_mm = c.rig.joint.l_m_mm;
  c.supervisor.output.tick_s = c.loop.tick_s;
  for (auto& ch : c.supervisor.output.channel) ch = {safety::kHardCeiling_kV, 100.0};
  c.lockin.tracker.nominal_frequency_Hz = c.rig.sensing.excitation_frequency_Hz;
  return c;
}

ProtocolConfig protocol_config_from(const rig::RigConfig& rc, std::uint64_t seed) {
  ProtocolConfig c = default_protocol_config(seed);
  c.rig.joint.l_m_mm = rc.l_m_mm;
  c.rig.joint.r_t_mm = rc.tendon_map.r_t_mm;
  c.rig.control_rate_Hz = rc.control_rate_Hz;
  c.loop.tick_s = 1.0 / rc.control_rate_Hz;
  c.loop.l_m_mm = rc.l_m_mm;
  c.loop.tendon_map = rc.tendon_map;
  c.supervisor.output.tick_s = c.loop.tick_s;
  c.supervisor.discharge_rate_kV_per_s = rc.discharge_rate_kV_per_s;
  c.supervisor.thresholds = rc.thresholds;
  for (std::size_t i = 0; i < kNumChannels; ++i)
    c.supervisor.output.channel[i] = {rc.channels[i].limit_kV, rc.channels[i].slew_kV_per_s};
  c.ff_pi = rc.ff_pi;
  c.paper_ss_control_lowpass_tau_s = rc.paper_self_sensing_control_lowpass_tau_s;
  if (rc.refer_to_nominal_frequency) {  // the boot calibration, shoulder-sim and shoulderd's loop alike
    c.lockin.refer_to_frequency_Hz = c.rig.sensing.excitation_frequency_Hz;
    c.lockin.circuit_gain = rc.sensing_circuit_gain;
  }
  apply_plant_overrides(rc.sim_plant, c.rig);
  c.calibration = CalibrationCoverage::of(rc.calibration_cone_deg);
  return c;
}

void apply_plant_overrides(const rig::SimPlantOverrides& o, drivers::sim::SimRigParams& p) {
  auto& s = p.sensing;
  if (o.sensing_noise_scale) {
    const double k = *o.sensing_noise_scale;
    s.white_noise_V *= k;
    s.mains_V *= k;
    s.inband_noise_V *= k;
    s.inband_noise_per_kV_V *= k;
  }
  if (o.excitation_drift) s.excitation_drift = *o.excitation_drift;
  if (o.generator_detune_fraction) s.generator_detune_fraction = *o.generator_detune_fraction;
  if (o.generator_drift_fraction) s.generator_drift_fraction = *o.generator_drift_fraction;
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    auto& h = p.hasel[i];
    if (o.q_free_scale) h.q_free_5kV_mm *= (*o.q_free_scale)[i];
    if (o.F_block_scale) h.F_block_5kV_N *= (*o.F_block_scale)[i];
    if (o.hydraulic_tau_s) h.tau_s = (*o.hydraulic_tau_s)[i];
    if (o.extra_lag_s) h.extra_lag_s = (*o.extra_lag_s)[i];
    if (o.slack_scale) p.joint.slack_mm[i] *= (*o.slack_scale)[i];
  }
  if (o.joint_damping_scale) p.joint.damping_N_m_s_per_rad *= *o.joint_damping_scale;
  if (o.mocap_noise_scale) {
    p.mocap.position_noise_mm *= *o.mocap_noise_scale;
    p.mocap.rotation_noise_rad *= *o.mocap_noise_scale;
  }
  if (o.mocap_drop_probability) p.mocap.drop_probability = *o.mocap_drop_probability;
  if (o.mocap_latency_s) p.mocap.latency_s = *o.mocap_latency_s;
}

std::vector<control::Waypoint> cone_spiral(double l_m, const ConeSpiralSpec& s) {
  std::vector<control::Waypoint> w;
  const double dt = 0.1;
  const auto n = static_cast<std::size_t>(std::llround(s.period_s / dt));
  for (std::size_t k = 0; k <= n; ++k) {
    const double t = static_cast<double>(k) * dt;
    // Out and back: the angle from rest rises as a half sine, so the run dwells longest at the edge.
    const double a = s.max_angle_deg * kDegToRad * std::sin(std::numbers::pi * t / s.period_s);
    const double b = 2.0 * std::numbers::pi * t / s.turn_s;
    const Eigen::Vector3d p(l_m * std::sin(a) * std::cos(b), l_m * std::sin(a) * std::sin(b), -l_m * std::cos(a));
    const auto e = euler_from_tip(p);
    w.push_back({t, e.phi_rad, e.theta_rad});
  }
  return w;
}

std::unique_ptr<control::Trajectory> make_evaluation_trajectory(const std::string& name, double l_m) {
  if (name == "lemniscate") return control::make_lemniscate(l_m);
  if (name == "star") return control::make_star(l_m);
  if (name == "spiral") return control::make_waypoints(l_m, cone_spiral(l_m, {}));
  throw InvalidArgument(field_message("trajectory", name, "unknown (expected 'lemniscate', 'star' or 'spiral')"));
}

int evaluation_repeats(const std::string& name, int repeats) { return name == "spiral" ? 1 : repeats; }

std::vector<Table1Result> run_table1(const ProtocolConfig& cfg) {
  std::vector<Table1Result> out;
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    const auto& row = drivers::sim::kTableI[i];
    for (int k = 0; k < 2; ++k) {
      const double load = k == 0 ? drivers::sim::kTableILightLoad_kg : drivers::sim::kTableIHeavyLoad_kg;
      const double paper = k == 0 ? row.displacement_14g_mm : row.displacement_34g_mm;
      const auto r = drivers::sim::run_hanging_load_step(cfg.rig.hasel[i], cfg.rig.amplifier[i],
                                                         drivers::sim::kTableIVoltage_kV, load);
      out.push_back({row.actuator, load * 1e3, r.strain, r.displacement_mm, paper,
                     100.0 * (r.displacement_mm - paper) / paper});
    }
  }
  return out;
}

OpenLoopResult run_open_loop(const ProtocolConfig& cfg) {
  // [P] "Ball Joint Design": 5.5 kV, 3 Hz sinusoid on a pair with half a period phase shift.
  OpenLoopResult res;
  const double f_Hz = 3.0, V = safety::kHardCeiling_kV, duration_s = 4.0, measure_from_s = 2.0;
  // This test is a limit cycle by design: antagonists alternating at the limit at 3 Hz, the arm
  // swinging +-40 deg about a hold at 0. The limit-cycle checks (oscillation, saturation) exist to
  // stop exactly that under a controller, so this characterisation runs with them at their
  // loosest bounds; every other check stays on (docs/SAFETY.md).
  auto loose = cfg;
  loose.supervisor.thresholds.oscillation_swing_mm = 1e6;
  loose.supervisor.thresholds.saturation_alternations = 32;  // the most; 3 Hz gives 6 per 1 s window
  loose.supervisor.thresholds.workspace_limit_deg = 180.0;  // the range test goes past 80 deg on purpose
  for (int pair = 0; pair < 2; ++pair) {
    Stack s(loose, 100 + static_cast<std::uint64_t>(pair));
    OpenLoopController ol([pair, f_Hz, V](double t) {
      PerChannel v{};
      const double x = std::sin(2.0 * std::numbers::pi * f_Hz * t);
      v[2 * pair] = 0.5 * V * (1.0 + x);
      v[2 * pair + 1] = 0.5 * V * (1.0 - x);
      return v;
    });
    const auto hold = control::make_hold(cfg.loop.l_m_mm, 0, 0, duration_s);
    s.loop.set_front_end(&s.lockin_fe);
    s.arm_and_start(false, false);
    s.loop.set_trajectory(hold.get());
    s.loop.set_controller(&ol);
    double lo = 1e9, hi = -1e9;
    rig::TickRecord rec;
    for (std::size_t k = 0; k < ticks_for(duration_s, cfg.loop.tick_s); ++k) {
      s.loop.tick(rec);
      if (rec.t_s >= measure_from_s && rec.mocap_valid) {
        const double a = pair == 0 ? rec.phi_mocap_rad : rec.theta_mocap_rad;
        lo = std::min(lo, a);
        hi = std::max(hi, a);
      }
    }
    (pair == 0 ? res.phi_peak_to_peak_deg : res.theta_peak_to_peak_deg) = (hi - lo) * kRadToDeg;
    res.simulated_s += duration_s;
  }
  return res;
}

constexpr double kRestPhase_s = 3.0;  // calibration phase R: the rest pose at 0 V
/// Where the inverse actuator model is fitted: phase C's disk, the live calibration's samples
/// within it too. Our controller's feedforward, not the estimator: that covers the whole cone.
constexpr double kInverseModelCone_deg = 28.0;

/// A calibration spiral's peak: the coverage's cone, but never closer than 0.2 deg to the
/// workspace cone's edge. make_waypoints interpolates between the 0.1 s waypoints and overshoots
/// a peak by a few 1e-4 deg, which validation rightly refuses (45.0003 deg, a live Calibrate).
double spiral_edge_deg(double cone_deg) {
  return std::min(cone_deg, control::kWorkspaceConeRad / kDegToRad - 0.2);
}

/// The spline through random hops (make_waypoints: Catmull-Rom) overshoots them: hops 1 deg
/// inside the edge took a 25 s live path to 45.0012 deg, which validation refuses. Pulls every hop
/// from `first` on whose segment leaves `max_deg` 5 % towards rest, until none does; the spiral
/// before `first` is left as it is.
void pull_hops_inside(std::vector<control::Waypoint>& w, double l_m, std::size_t first, double max_deg) {
  const double max_rad = max_deg * kDegToRad;
  for (int round = 0; round < 100; ++round) {
    const auto t = control::make_waypoints(l_m, w);
    bool inside = true;
    for (std::size_t j = first == 0 ? 0 : first - 1; j + 1 < w.size(); ++j) {
      const double t0 = w[j].t_s - w.front().t_s, t1 = w[j + 1].t_s - w.front().t_s;
      bool out = false;
      for (double x = t0; x <= t1 && !out; x += 0.02) out = control::workspace_angle_rad(t->sample(x).p_mm) > max_rad;
      if (!out) continue;
      inside = false;
      for (std::size_t i : {j, j + 1})
        if (i >= first) w[i].phi_rad *= 0.95, w[i].theta_rad *= 0.95;
    }
    if (inside) return;
  }
}

std::string fmt_deg(double deg) {
  char b[32];
  std::snprintf(b, sizeof b, "%g deg", deg);
  return b;
}

CalibrationResult run_calibration(const ProtocolConfig& cfg) {
  CalibrationResult res;
  const double tick = cfg.loop.tick_s, l_m = cfg.loop.l_m_mm;
  std::vector<estimation::Sample> paper_samples, lockin_samples;
  std::vector<control::InverseSample> inverse_ab, inverse_c;
  std::vector<safety::ExpectationSample> expectation_samples;
  PerChannel lagged{};
  // The same 50 ms lag the supervisor applies before comparing (safety/src/supervisor.cpp).
  const double lag_a = safety::sensing_lag_alpha(tick);
  auto record = [&](const rig::TickRecord& r, std::vector<control::InverseSample>* inv) {
    for (std::size_t c = 0; c < kNumChannels; ++c) lagged[c] += lag_a * (r.commanded_kV[c] - lagged[c]);
    if (inv == &inverse_c || inv == nullptr) expectation_samples.push_back({lagged, r.sensing_aux_V});
    if (!r.mocap_valid) return;
    paper_samples.push_back({r.sensing_V, r.phi_mocap_rad, r.theta_mocap_rad});
    lockin_samples.push_back({r.sensing_aux_V, r.phi_mocap_rad, r.theta_mocap_rad});
    if (inv) inv->push_back({r.q_mocap_mm, r.commanded_kV});
  };
  auto run = [&](const char* phase, Stack& s, const control::Trajectory& traj, control::Controller& c,
                 std::vector<control::InverseSample>* inv) {
    s.loop.set_front_end(&s.paper_fe);
    s.loop.set_aux_front_end(&s.lockin_fe);
    s.loop.set_feedback(rig::Feedback::kMocap);
    s.arm_and_start(false, false);
    s.loop.set_trajectory(&traj);
    s.loop.set_controller(&c);
    lagged.fill(0.0);
    rig::TickRecord rec;
    const std::size_t n = ticks_for(traj.duration_s(), tick);
    // A closed-loop phase that latches a fault ends there: after it the arm ramps down to rest,
    // and those samples would train the models on poses the path never asked for (issue 13: a
    // spiral too fast at the cone's edge latched saturation in phase D, whose hops then "ran" at
    // rest, with nothing said). Phase A keeps its known latch (below).
    const bool closed_loop = std::string_view(phase) != "A";
    std::size_t k = 0;
    for (; k < n; ++k) {
      s.loop.tick(rec);
      if (closed_loop && s.supervisor.latched().code != safety::FaultCode::kNone) break;
      if (static_cast<double>(k) * tick >= 0.2) record(rec, inv);  // skip the front ends' fill (MA of 20 ticks)
    }
    res.simulated_s += static_cast<double>(std::min(n, k + 1)) * tick;
    if (const auto& f = s.supervisor.latched(); closed_loop && f.code != safety::FaultCode::kNone) {
      char b[256];
      std::snprintf(b, sizeof b, "%s latched %s at %.2f s of %.0f s (value %.4g, threshold %.4g); recorded up to it", phase,
                    std::string(safety::to_string(f.code)).c_str(), f.t_s, traj.duration_s(), f.value, f.threshold);
      res.phase_faults.emplace_back(b);
    }
  };

  // A: open loop, each muscle on its own slow raised cosine to 5 kV: co-contraction, single pulls,
  // and everything between ([P]: the paper trained on open-loop 5 kV sinusoids).
  {
    // Known (issue 13; docs/EXPERIMENTS.md, "Calibration coverage"): a muscle at 5 kV against a
    // slack antagonist swings the arm past the workspace fault's 50 deg at 4.5 s, the supervisor
    // latches, and the phase goes on at rest. The paper model that reproduces the paper's
    // figures was fitted on exactly that. Run whole (the open-loop range test's loose checks,
    // and tracking_error too), the pulls reach 74 deg
    // and the paper model's held-out RMSE grows from 1.7 / 3.5 deg (phi / theta) to 7.8 / 4.7;
    // kept to the cone, it has too few samples (R2 0.30). Kept, and said, until the paper
    // model's training is revisited.
    Stack s(cfg, 200);
    const std::array<double, 4> f_Hz = {0.100, 0.137, 0.117, 0.153};
    OpenLoopController ol([f_Hz](double t) {
      PerChannel v{};
      for (std::size_t i = 0; i < kNumChannels; ++i) v[i] = 5.0 * 0.5 * (1.0 - std::cos(2.0 * std::numbers::pi * f_Hz[i] * t));
      return v;
    });
    const auto hold = control::make_hold(l_m, 0, 0, 40.0);
    run("A", s, *hold, ol, nullptr);
  }
  const std::size_t a_ticks = expectation_samples.size();
  // B: closed loop on mocap with the paper's PID along a spiral ([P]: "logs of mocap-feedback runs").
  {
    Stack s(cfg, 201);
    control::PaperController pid(control::table_ii_gains(control::PaperRun::kLemniscateMocap), amp_gains(cfg),
                                 limits(cfg), 1.0);
    const auto traj = control::make_waypoints(l_m, spiral(l_m, 40.0, 38.0, 6.0, 1.0));
    run("B", s, *traj, pid, &inverse_ab);
  }
  const std::size_t paper_count = paper_samples.size();
  // Inverse actuator model from B; then C and D: ff-pi on mocap over random waypoints and a spiral
  // the other way round, refitting the inverse model after C. These cover the workspace in the
  // regime our controller runs in (co-contracted, every tendon taut).
  res.inverse = control::ActuatorInverseModel::fit(inverse_ab);
  {
    Stack s(cfg, 202);
    control::FfPiController ff(res.inverse, cfg.ff_pi, limits(cfg), tick);
    const auto traj = control::make_waypoints(
        l_m, random_waypoints(cfg.rig.seed * 7919 + 3, 30, 2.0, std::min(kInverseModelCone_deg, cfg.calibration.hops_cone_deg)));
    run("C", s, *traj, ff, &inverse_c);
  }
  inverse_c.insert(inverse_c.end(), inverse_ab.begin(), inverse_ab.end());
  res.inverse = control::ActuatorInverseModel::fit(inverse_c);
  {
    Stack s(cfg, 203);
    control::FfPiController ff(res.inverse, cfg.ff_pi, limits(cfg), tick);
    // Out to the edge of the cone the motion limits allow, then hops across it (issue 13): the
    // estimator and the sensing expectation are fitted where every run may go.
    auto w = cone_spiral(l_m, {60.0, spiral_edge_deg(cfg.calibration.cone_deg), -24.0});  // 18.5 mm/s at the edge
    const auto hops = random_waypoints(cfg.rig.seed * 104729 + 5, cfg.calibration.hops, 4.0, cfg.calibration.hops_cone_deg);
    const double spiral_end_s = w.back().t_s;
    const std::size_t first_hop = w.size();
    for (const auto& h : hops) w.push_back({spiral_end_s + 0.5 + h.t_s, h.phi_rad, h.theta_rad});
    pull_hops_inside(w, l_m, first_hop, spiral_edge_deg(cfg.calibration.cone_deg));
    const auto traj = control::make_waypoints(l_m, w);
    run("D", s, *traj, ff, nullptr);
  }
  // R: the rest pose at 0 V, the arm hanging on slack tendons. Every fault ends here and every
  // run starts here, so the lock-in model's valid region must include it (issue 11, item 5):
  // outside its training range the estimate at rest would be flagged out of range for good.
  std::vector<estimation::Sample> rest_samples;
  {
    Stack s(cfg, 204);
    OpenLoopController zero([](double) { return PerChannel{}; });
    const auto hold = control::make_hold(l_m, 0, 0, kRestPhase_s);
    s.loop.set_front_end(&s.paper_fe);
    s.loop.set_aux_front_end(&s.lockin_fe);
    s.loop.set_feedback(rig::Feedback::kMocap);
    s.arm_and_start(false, false);
    s.loop.set_trajectory(hold.get());
    s.loop.set_controller(&zero);
    rig::TickRecord rec;
    const std::size_t n = ticks_for(kRestPhase_s, tick);
    for (std::size_t k = 0; k < n; ++k) {
      s.loop.tick(rec);
      if (static_cast<double>(k) * tick >= 0.2 && rec.mocap_valid)
        rest_samples.push_back({rec.sensing_aux_V, rec.phi_mocap_rad, rec.theta_mocap_rad});
    }
    res.simulated_s += static_cast<double>(n) * tick;
  }
  // Phase A is open loop (nullptr too) but drives muscles in ways no controller does; keep the
  // expectation to the closed-loop phases C and D, recorded after A and B.
  expectation_samples.erase(expectation_samples.begin(),
                            expectation_samples.begin() + static_cast<long>(std::min(expectation_samples.size(), a_ticks)));
  res.expectation = safety::SensingExpectation::fit(expectation_samples);
  paper_samples.resize(paper_count);  // the paper's model: A and B only
  res.paper_training = paper_samples;
  lockin_samples.erase(lockin_samples.begin(), lockin_samples.begin() + static_cast<long>(paper_count));  // ours: C, D
  lockin_samples.insert(lockin_samples.end(), rest_samples.begin(), rest_samples.end());  // and R

  estimation::FitOptions opt;
  opt.sample_period_s = tick;
  opt.seed = cfg.rig.seed;
  estimation::Provenance prov{"shoulder-sim calibrate", "paper", "paper model: A open-loop raised cosines 40 s + B PID spiral 40 s; "
                              "lock-in model: C ff-pi random waypoints 62 s + D ff-pi spiral to " + fmt_deg(cfg.calibration.cone_deg) +
                              " 60 s and " + std::to_string(cfg.calibration.hops) + " random hops 4 s apart within " + fmt_deg(cfg.calibration.hops_cone_deg) + " + R rest at 0 V 3 s", res.simulated_s, cfg.rig.seed, cfg.software_version};
  res.paper_model = estimation::PolynomialModel::fit(paper_samples, opt, prov);
  prov.front_end = "lock-in";
  // Ours inverts eq. 1 before the polynomial; V_AC is the rig's excitation, as RMS.
  opt.transform = estimation::InputTransform::kInverseRc;
  opt.excitation_rms_V = 0.5 * cfg.rig.sensing.excitation_Vpp * cfg.rig.sensing.excitation_gain *
                         cfg.rig.sensing.ina_gain / std::numbers::sqrt2;
  res.lockin_model = estimation::PolynomialModel::fit(lockin_samples, opt, prov);
  return res;
}

std::vector<control::Waypoint> live_calibration_waypoints(double l_m, double duration_s, std::uint64_t seed,
                                                          const CalibrationCoverage& coverage) {
  require(std::isfinite(duration_s) && duration_s >= 20.0 && duration_s <= 1200.0, "duration_s", duration_s,
          "must be in [20, 1200] s");
  const double spiral_s = 0.4 * duration_s;
  // A turn of 24 s as in run_calibration's phase D: 18.5 mm/s at the cone's edge. At 6 s (74 mm/s)
  // our controller latched saturation there on mocap and the hops never ran; at 12 s it latched
  // oscillation on the way back on some rigs (seed 3), and fast motion trains transients.
  auto w = cone_spiral(l_m, {spiral_s, spiral_edge_deg(coverage.cone_deg), -24.0});
  const int hops = std::max(1, static_cast<int>((duration_s - spiral_s - 0.5) / 4.0) - 1);
  const auto h = random_waypoints(seed * 104729 + 5, hops, 4.0, coverage.hops_cone_deg);
  const std::size_t first_hop = w.size();
  for (std::size_t i = 1; i < h.size(); ++i) w.push_back({spiral_s + 0.5 + h[i].t_s, h[i].phi_rad, h[i].theta_rad});
  if (w.back().t_s < duration_s - 1e-9) w.push_back({duration_s, 0.0, 0.0});  // at rest until the end
  // With the rest that Runtime::start_calibration appends, as the loop will run it.
  w.push_back({duration_s + kLiveCalibrationRest_s, 0.0, 0.0});
  pull_hops_inside(w, l_m, first_hop, spiral_edge_deg(coverage.cone_deg));
  w.pop_back();
  return w;
}

LiveCalibrationFit fit_live_calibration(const std::vector<LiveCalibrationSample>& samples, const ProtocolConfig& cfg,
                                        const std::string& sequence, std::uint64_t seed) {
  const double tick = cfg.loop.tick_s;
  const double lag_a = safety::sensing_lag_alpha(tick);  // the supervisor's 50 ms lag (run_calibration)
  const std::size_t skip = ticks_for(0.2, tick);
  std::vector<estimation::Sample> est;
  std::vector<control::InverseSample> inv;
  std::vector<safety::ExpectationSample> expect;
  PerChannel lagged{};
  for (std::size_t k = 0; k < samples.size(); ++k) {
    const auto& s = samples[k];
    for (std::size_t c = 0; c < kNumChannels; ++c) lagged[c] += lag_a * (s.commanded_kV[c] - lagged[c]);
    if (k < skip) continue;
    if (s.at_rest) {  // the estimator only: slack tendons at 0 V say nothing of the actuators
      if (s.mocap_valid) est.push_back({s.sensing_V, s.phi_mocap_rad, s.theta_mocap_rad});
      continue;
    }
    expect.push_back({lagged, s.sensing_V});
    if (!s.mocap_valid) continue;
    est.push_back({s.sensing_V, s.phi_mocap_rad, s.theta_mocap_rad});
    // The inverse actuator model from the poses the boot calibration fits it on (phase C's disk):
    // fitted on the whole cone's path, its tables bent towards the edge's co-contraction and our
    // lemniscate after a 90 s live calibration tracked 0.443 mm against the boot model's 0.402.
    if (control::workspace_angle_rad(s.phi_mocap_rad, s.theta_mocap_rad) <= kInverseModelCone_deg * kDegToRad)
      inv.push_back({s.q_mocap_mm, s.commanded_kV});
  }
  const std::size_t min_samples = ticks_for(10.0, tick);
  require(est.size() >= min_samples, "samples", est.size(),
          "too few valid (sensing, mocap) pairs to fit (need " + std::to_string(min_samples) + ", 10 s)");
  estimation::FitOptions opt;
  opt.sample_period_s = tick;
  opt.seed = seed;
  opt.transform = estimation::InputTransform::kInverseRc;
  opt.excitation_rms_V = 0.5 * cfg.rig.sensing.excitation_Vpp * cfg.rig.sensing.excitation_gain *
                         cfg.rig.sensing.ina_gain / std::numbers::sqrt2;
  estimation::Provenance prov{"shoulderd Calibrate", "lock-in", sequence, static_cast<double>(samples.size()) * tick, seed,
                              cfg.software_version};
  return {estimation::PolynomialModel::fit(est, opt, prov), control::ActuatorInverseModel::fit(inv),
          safety::SensingExpectation::fit(expect), std::nullopt};
}

void refit_paper_model(CalibrationResult& cal, const std::vector<estimation::Sample>& logs, const ProtocolConfig& cfg) {
  std::vector<estimation::Sample> all = cal.paper_training;
  all.insert(all.end(), logs.begin(), logs.end());
  estimation::FitOptions opt;
  opt.sample_period_s = cfg.loop.tick_s;
  opt.seed = cfg.rig.seed;
  auto prov = cal.paper_model.provenance();
  prov.sequence += "; + the paper controller's mocap-feedback logs of the lemniscate and the star";
  cal.paper_model = estimation::PolynomialModel::fit(all, opt, prov);
}

PaperMocapRuns run_paper_mocap_runs(const ProtocolConfig& cfg, const CalibrationResult& cal,
                                    const std::array<bool, 2>& write_files) {
  PaperMocapRuns out;
  std::uint64_t stream = kFirstTrackStream;
  std::size_t i = 0;
  for (const char* t : {"lemniscate", "star"}) {
    auto c = cfg;
    if (!write_files[i++]) c.out_dir.clear();
    out.runs.push_back(run_track(c, cal, t, rig::Feedback::kMocap, ControllerKind::kPaper, stream++, &out.logs));
  }
  return out;
}

estimation::PolynomialModel paper_model_with_its_run_logs(const ProtocolConfig& cfg, CalibrationResult cal) {
  const auto pm = run_paper_mocap_runs(cfg, cal, {false, false});
  refit_paper_model(cal, pm.logs, cfg);
  return std::move(cal.paper_model);
}

std::unique_ptr<control::Controller> make_controller(const ControllerSpec& spec, const ProtocolConfig& cfg) {
  if (spec.kind == ControllerKind::kPaper) {
    const double alpha = spec.feedback == rig::Feedback::kSelfSensing
                             ? 1.0 - std::exp(-cfg.loop.tick_s / cfg.paper_ss_control_lowpass_tau_s)
                             : 1.0;
    return std::make_unique<control::PaperController>(spec.paper, spec.amplifier_gain_V_per_V, spec.limit_kV, alpha);
  }
  return std::make_unique<control::FfPiController>(spec.inverse, spec.ff_pi, spec.limit_kV, cfg.loop.tick_s);
}

TrackResult run_track(const ProtocolConfig& cfg, const CalibrationResult& cal, const std::string& traj_name,
                      rig::Feedback feedback, ControllerKind kind, std::uint64_t run_stream,
                      std::vector<estimation::Sample>* log) {
  Stack s(cfg, run_stream);
  const double tick = cfg.loop.tick_s, l_m = cfg.loop.l_m_mm;
  const bool paper = kind == ControllerKind::kPaper;
  const bool ss = feedback == rig::Feedback::kSelfSensing;
  estimation::SensingFrontEnd* fe = paper ? static_cast<estimation::SensingFrontEnd*>(&s.paper_fe) : &s.lockin_fe;
  const estimation::PolynomialModel& model = paper ? cal.paper_model : cal.lockin_model;

  ControllerSpec spec;
  spec.kind = kind;
  spec.feedback = feedback;
  if (paper) spec.paper = control::table_ii_gains(paper_run(traj_name, feedback));
  spec.ff_pi = cfg.ff_pi;
  spec.inverse = cal.inverse;
  spec.amplifier_gain_V_per_V = amp_gains(cfg);  // the simulated rig's amplifiers
  spec.limit_kV = limits(cfg);
  const auto controller = make_controller(spec, cfg);
  control::Sequenced traj(l_m, {0.0, 0.0}, make_evaluation_trajectory(traj_name, l_m), cfg.lead_in_s, cfg.settle_s,
                          evaluation_repeats(traj_name, cfg.repeats));

  s.loop.set_front_end(fe);
  s.loop.set_estimator(&model);
  s.loop.set_feedback(feedback);
  s.arm_and_start(ss, true);
  s.loop.set_controller(controller.get());
  s.loop.set_trajectory(&traj);

  TrackResult res;
  res.trajectory = traj_name;
  res.feedback = to_string(feedback);
  res.controller = to_string(kind);
  res.paper_rmse_mm = paper_rmse(traj_name, feedback, kind);

  std::ostringstream csv;
  csv << std::setprecision(6);
  const bool write = !cfg.out_dir.empty();
  if (write) write_csv_header(csv);
  // The one definition of the figures (control/tracking_metrics.h), as shoulderd's recorder.
  control::TrackingMetrics metrics({traj.main_start_s(), traj.measured_start_s()});
  control::ConeBandErrors bands(traj.main_start_s());
  rig::TickRecord rec;
  const std::size_t n = ticks_for(traj.duration_s(), tick);
  for (std::size_t k = 0; k < n; ++k) {
    s.loop.tick(rec);
    if (log != nullptr && rec.mocap_valid && static_cast<double>(k) * tick >= 1.0)
      log->push_back({rec.sensing_V, rec.phi_mocap_rad, rec.theta_mocap_rad});
    const auto& truth = s.rig.truth();
    const bool measured = rec.t_s >= traj.measured_start_s();
    if (measured) res.max_error_mm = std::max(res.max_error_mm, (rec.p_ref_mm - truth.p_tip_mm).norm());
    metrics.add(rec.t_s, rec.p_ref_mm, rec.estimate_valid ? &rec.p_est_mm : nullptr,
                rec.mocap_valid ? &rec.p_mocap_mm : nullptr, &truth.p_tip_mm);
    // While the run goes on: after a fault the arm rests and the reference's error says nothing
    // of the band it is in.
    if (rec.state == safety::SupervisorState::kRunning)
      bands.add(rec.t_s, rec.p_ref_mm, rec.estimate_valid ? &rec.p_est_mm : nullptr,
                rec.mocap_valid ? &rec.p_mocap_mm : nullptr, &truth.p_tip_mm);
    res.max_reference_deg = std::max(res.max_reference_deg, control::workspace_angle_rad(rec.p_ref_mm) / kDegToRad);
    if (write) {
      const auto q_true = control::tendon_map(truth.p_tip_mm, cfg.loop.tendon_map);
      const auto& latched = s.supervisor.latched();
      csv << rec.tick << ',' << rec.t_s << ',' << safety::to_string(rec.state);
      for (const Eigen::Vector3d* v : std::array<const Eigen::Vector3d*, 3>{&rec.p_ref_mm, &rec.p_est_mm, &rec.p_mocap_mm})
        csv << ',' << (*v)(0) << ',' << (*v)(1) << ',' << (*v)(2);
      csv << ',' << rec.estimate_valid << ',' << rec.estimate_in_range << ',' << rec.mocap_valid;
      for (const PerChannel* q : std::array<const PerChannel*, 4>{&rec.q_ref_mm, &rec.q_est_mm, &rec.commanded_kV, &rec.sensing_V})
        for (double x : *q) csv << ',' << x;
      // Virtual time: no tick has a wall-clock compute time or an overrun (0, as documented).
      csv << ',' << safety::to_string(latched.code) << ','
          << (latched.channel >= 0 ? kChannelNames[static_cast<std::size_t>(latched.channel)] : std::string_view()) << ",0,0";
      csv << ',' << truth.p_tip_mm(0) << ',' << truth.p_tip_mm(1) << ',' << truth.p_tip_mm(2);
      for (double x : q_true) csv << ',' << x;
      csv << ',' << (measured ? 1 : 0);
      csv << '\n';
    }
  }
  res.fault = std::string(safety::to_string(s.supervisor.latched().code));
  res.fault_t_s = s.supervisor.latched().t_s;
  res.peak_window_swing_mm = s.supervisor.limit_cycle_peaks().window_swing_mm;
  res.peak_alternations = s.supervisor.limit_cycle_peaks().alternations;
  s.supervisor.stop();
  res.metrics = metrics.report();
  {
    std::size_t nb = 0;
    const auto b = bands.report(nb);
    res.cone_bands.assign(b.begin(), b.begin() + static_cast<long>(nb));
  }
  // The paper's figure ([P]: the 4th period, after three warm-up ones) against the true tip.
  res.rmse_mm = res.metrics.reference_last_period_vs_truth.mm;
  res.estimate_rmse_mm = res.metrics.estimate_last_period_vs_truth.mm;
  res.simulated_s = static_cast<double>(n) * tick;
  if (write) {
    std::filesystem::create_directories(cfg.out_dir);
    res.csv_path = cfg.out_dir + "/" + traj_name + "-" + res.feedback + "-" + res.controller + ".csv";
    std::ofstream f(res.csv_path);
    if (!f) throw IoError("cannot write run file '" + res.csv_path + "'");
    f << csv.str();
  }
  return res;
}

FaultRunResult run_fault_script(const ProtocolConfig& cfg, const CalibrationResult& cal,
                                const drivers::sim::FaultScript& script, rig::Feedback feedback) {
  auto params = cfg.rig;
  params.run_stream = 700;
  // As shoulderd wires it (rig::RigAssembly), with the watchdog: a script may freeze the loop.
  drivers::sim::SimBackend backend(params);
  rig::RigAssembly assembly(rig::RigDevices::of(backend),
                            {cfg.supervisor, cfg.loop,
                             std::chrono::nanoseconds(static_cast<std::int64_t>(cfg.supervisor.thresholds.watchdog_stale_s * 1e9))});
  drivers::sim::SimRig& rig = backend.rig();
  safety::Watchdog& wd = *assembly.watchdog();
  safety::Supervisor& sup = assembly.supervisor();
  rig::RigLoop& loop = assembly.loop();
  sup.set_sensing_expectation(&cal.expectation);
  estimation::LockInFrontEnd fe(cfg.lockin, params.sensing.sample_rate_Hz, cfg.loop.tick_s, rig.daq().block_size());
  control::FfPiController ctl(cal.inverse, cfg.ff_pi, limits(cfg), cfg.loop.tick_s);
  const auto traj = control::make_circle(cfg.loop.l_m_mm, {20.0, 15.0, 0.0, 0.0});
  loop.set_front_end(&fe);
  loop.set_estimator(&cal.lockin_model);
  loop.set_feedback(feedback);
  wd.start();
  const auto a = sup.arm(feedback == rig::Feedback::kSelfSensing, true);
  if (!a.ok) throw Error("arm: " + std::string(a.message()));
  rig::TickRecord rec;
  while (sup.state() == safety::SupervisorState::kArming) loop.tick(rec);
  sup.start_running();
  loop.set_controller(&ctl);
  loop.set_trajectory(traj.get());
  rig.set_fault_script(script);

  FaultRunResult r;
  double first_event_s = 1e300;
  for (const auto& e : script.events)
    first_event_s = std::min(first_event_s, e.at_tick ? static_cast<double>(*e.at_tick) * cfg.loop.tick_s : e.at_s);
  r.injected_s = first_event_s;
  std::optional<std::uint64_t> latch_tick;
  const double tick = cfg.loop.tick_s;
  const std::size_t max_ticks = ticks_for(first_event_s + 10.0, tick);
  for (std::size_t k = 0; k < max_ticks; ++k) {
    loop.tick(rec);
    const double now_s = std::chrono::duration<double>(rig.now()).count();
    const bool latched = sup.state() == safety::SupervisorState::kFault || sup.state() == safety::SupervisorState::kEStopped;
    if (latched && !latch_tick) {
      latch_tick = rig.tick();
      r.detected_s = now_s;
      r.detection_ticks = static_cast<int>(std::llround((now_s - first_event_s) / tick));
      r.fault = std::string(safety::to_string(sup.latched().code));
      r.channel = sup.latched().channel;
      r.response = safety::response_of(sup.latched().code) == safety::FaultResponse::kImmediate ? "immediate" : "ramp";
      if (sup.latched().code == safety::FaultCode::kWatchdog)
        r.watchdog_trip_ms = std::chrono::duration<double, std::milli>(wd.trip_age()).count();
    }
    if (latch_tick) {
      double peak = 0, hv = 0;
      for (double v : sup.commanded_kV()) peak = std::max(peak, v);
      for (double v : rig.truth().hv_kV) hv = std::max(hv, std::abs(v));
      r.peak_commanded_kV = std::max(r.peak_commanded_kV, peak);
      if (r.zero_commanded_ticks < 0 && peak == 0.0) r.zero_commanded_ticks = static_cast<int>(rig.tick() - *latch_tick);
      if (r.hv_below_60V_s < 0 && hv < 0.060) r.hv_below_60V_s = now_s - r.detected_s;
      if (r.zero_commanded_ticks >= 0 && r.hv_below_60V_s >= 0 && now_s - r.detected_s > 1.0) break;
    }
  }
  wd.stop();
  if (!cfg.out_dir.empty()) {
    std::filesystem::create_directories(cfg.out_dir);
    r.log_path = cfg.out_dir + "/safety-log.jsonl";
    safety::FaultLog log(r.log_path);
    log.drain(sup);
  }
  return r;
}

}  // namespace hasel::experiments
