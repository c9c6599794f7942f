#pragma once
// sim.plant (issue 13, robustness studies without C++): overrides of the simulated rig's plant,
// each validated against a hard range (what the model can represent) and documented with its
// plausible range in docs/SIMULATED_RIG.md, "Plant overrides". Scales multiply the rig's own value
// (the seed's rig, Table I's for seed 1); the rest replace it. Unset fields leave the rig as it is.
// Plain data: experiments::protocol_config_from applies it to the simulated rig's parameters, so
// shoulder-sim and shoulderd's simulated backend run the same plant.
#include <optional>
#include <string>

#include "hasel/common/channels.h"

namespace YAML {
class Node;
}

namespace hasel::rig {

struct SimPlantOverrides {
  // The sensing circuit and the DAQ.
  std::optional<double> sensing_noise_scale;       ///< white, mains and in-band noise together
  std::optional<double> excitation_drift;          ///< the generator's amplitude wander, rms fraction
  std::optional<double> generator_detune_fraction; ///< the generator at nominal x (1 + this)
  std::optional<double> generator_drift_fraction;  ///< a slow frequency drift's amplitude
  // The muscles, per actuator (phi1, phi2, theta1, theta2).
  std::optional<PerChannel> q_free_scale;          ///< free displacement at 5 kV
  std::optional<PerChannel> F_block_scale;         ///< blocking force at 5 kV
  std::optional<PerChannel> hydraulic_tau_s;       ///< the zipping's first-order lag
  std::optional<PerChannel> extra_lag_s;           ///< a second lag in series (a slower HASEL)
  // The joint and tendons.
  std::optional<PerChannel> slack_scale;           ///< each tendon's lead-screw slack
  std::optional<double> joint_damping_scale;       ///< the ball joint's viscous friction
  // The motion capture.
  std::optional<double> mocap_noise_scale;         ///< position and rotation noise together
  std::optional<double> mocap_drop_probability;    ///< a frame lost (occlusion)
  std::optional<double> mocap_latency_s;           ///< camera-to-client latency

  bool any() const;
};

/// Every override: f(key, pointer to member, lo, hi), in the documented order. The member is a
/// std::optional<double> or a std::optional<PerChannel>; [lo, hi] is its hard range, what the
/// plant model can represent (a zero lag would be a step, a negative noise no noise). The
/// plausible ranges, narrower, are in docs/SIMULATED_RIG.md. Parsing, merging and meta.json all
/// go through this one list.
template <typename F>
void for_each_override_key(F&& f) {
  using O = SimPlantOverrides;
  f("sensing_noise_scale", &O::sensing_noise_scale, 0.0, 20.0);
  f("excitation_drift", &O::excitation_drift, 0.0, 0.05);
  f("generator_detune_fraction", &O::generator_detune_fraction, -0.02, 0.02);
  f("generator_drift_fraction", &O::generator_drift_fraction, 0.0, 0.02);
  f("q_free_scale", &O::q_free_scale, 0.5, 1.5);
  f("F_block_scale", &O::F_block_scale, 0.3, 3.0);
  f("hydraulic_tau_s", &O::hydraulic_tau_s, 0.001, 0.2);
  f("extra_lag_s", &O::extra_lag_s, 0.0, 0.2);
  f("slack_scale", &O::slack_scale, 0.0, 4.0);
  f("joint_damping_scale", &O::joint_damping_scale, 0.05, 20.0);
  f("mocap_noise_scale", &O::mocap_noise_scale, 0.0, 50.0);
  f("mocap_drop_probability", &O::mocap_drop_probability, 0.0, 0.5);
  f("mocap_latency_s", &O::mocap_latency_s, 0.0, 0.1);
}

/// Sets in `into` every override `from` has (a sweep's point over the rig file's own).
void merge_overrides(SimPlantOverrides& into, const SimPlantOverrides& from);

/// Parses the `sim.plant` mapping at `path` into `out`. Throws InvalidArgument naming the key, the
/// value and the reason (unknown key, not a number or a list of 4, outside its range).
void parse_sim_plant(const YAML::Node& n, const std::string& path, SimPlantOverrides& out);

}  // namespace hasel::rig
