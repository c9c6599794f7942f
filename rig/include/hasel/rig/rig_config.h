#pragma once
// The rig configuration file (config/sim-rig.yaml is the default). Validated when loaded: every
// error names the key, the value and the reason, and an unknown key is an error (a typo must not
// silently fall back to a default around high voltage).
#include <array>
#include <cstdint>
#include <optional>
#include <string>

#include "hasel/common/channels.h"
#include "hasel/control/controller.h"
#include "hasel/control/kinematics.h"
#include "hasel/control/setpoint_follower.h"
#include "hasel/control/trajectory.h"
#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/daqmx/daqmx_config.h"
#include "hasel/safety/supervisor.h"
#include "hasel/rig/sim_plant_config.h"

namespace hasel::rig {

struct ChannelConfig {
  double limit_kV = 5.5;
  double slew_kV_per_s = 100.0;
};

/// Where mocap frames come from (docs/MOCAP.md).
enum class MocapSource : std::uint8_t {
  kSim,  ///< the simulated rig's cameras, read in process
  kQtm,  ///< a Qualisys Track Manager over its RT protocol (drivers/qtm)
};

struct MocapConfig {
  MocapSource source = MocapSource::kSim;
  drivers::qtm::QtmClientConfig qtm;  ///< mocap.qtm: host, port, body, rate, transport, transform
  /// mocap.simulated_qtm: the simulated rig serves its own cameras as a QTM on 127.0.0.1 (qtm-sim in
  /// process), so that `source: qtm` runs end to end without a Qualisys system.
  bool simulated_qtm = false;
  Eigen::Matrix3d sim_R_MR = Eigen::Matrix3d::Identity();  ///< the rig's pose in the simulated lab
  Eigen::Vector3d sim_p_MR_mm = Eigen::Vector3d::Zero();
};

std::string to_string(MocapSource s);

/// Which rig backend shoulderd drives (issue 12; docs/HARDWARE.md).
enum class Backend : std::uint8_t { kSim, kDaqmx };
std::string_view to_string(Backend b);

struct RigConfig {
  /// backend: sim (the simulated rig, the default) | daqmx (the paper's rig on NI-DAQmx).
  Backend backend = Backend::kSim;
  /// daqmx: the section backend daqmx needs (parsed by drivers/daqmx; its channel limits must agree
  /// with safety.channels).
  std::optional<drivers::daqmx::DaqmxConfig> daqmx;
  double l_m_mm = 100.0;
  double control_rate_Hz = 200.0;
  control::TendonMapParams tendon_map;
  double discharge_rate_kV_per_s = 20.0;
  std::array<ChannelConfig, kNumChannels> channels{};
  control::FfPiGains ff_pi;
  double paper_self_sensing_control_lowpass_tau_s = 0.01;
  /// safety.timing_profile: the timing bounds' profile, standard (a stock kernel) by default;
  /// explicit safety.thresholds keys override its values.
  safety::TimingProfile timing_profile = safety::TimingProfile::kStandard;
  safety::SafetyThresholds thresholds = [] {
    safety::SafetyThresholds t;
    safety::apply_timing_profile(t, safety::TimingProfile::kStandard);
    return t;
  }();
  std::uint64_t sim_seed = 1;
  SimPlantOverrides sim_plant;           ///< sim.plant: the simulated rig's plant, overridden
  double deadman_s = 0.5;                ///< service.deadman_s: lease heartbeat timeout (docs/SAFETY.md)
  /// service.recording_flush_s: how often the recorder writes the queued ticks to state.csv (and
  /// flushes them to the kernel): what a kill -9 of shoulderd can lose at most.
  double recording_flush_s = 0.05;
  control::MotionLimits motion_limits;   ///< service.motion_limits: what RunTrajectory accepts
  control::TeleopConfig teleop;          ///< service.teleop: the live-setpoint stream
  /// service.event_history: the StreamEvents history's bound, whatever clients send.
  std::size_t event_history_max_events = 1000;
  std::size_t event_history_max_bytes = 4 * 1024 * 1024;
  MocapConfig mocap;                     ///< mocap: the motion-capture source
  /// rig.lock_file: the file shoulderd holds an exclusive flock on while it owns the rig, so a
  /// second service on the same rig refuses to start. Empty: the backend's default (the simulated
  /// rig's is <runs-dir>/rig.lock: its state, safety log and recordings live there).
  std::string lock_file;
  /// rig.sensing: the lock-in's amplitudes referred to the nominal excitation frequency through
  /// eq. 1 ([P]: |V_H| moves with the generator's frequency, 0.44 % for a 0.5 % drift, which an
  /// estimator reads as pose). Off by default: on the rig's generator at its dial setting it
  /// changes nothing and costs a square root per channel.
  bool refer_to_nominal_frequency = false;
  /// rig.sensing.circuit_gain: V_AC at the DAQ per volt of the excitation's amplitude (the INA821's
  /// gain; [A] G = 1, as the simulated rig's). Only the referral uses it.
  double sensing_circuit_gain = 1.0;
  /// calibration.cone_deg: how far from rest the calibration path goes, the boot calibration of
  /// the simulated rig and Calibrate alike (issue 13). The whole 45 deg workspace cone by default;
  /// a self-sensing run is refused beyond the region the estimator was fitted on.
  double calibration_cone_deg = 45.0;
};

/// Throws InvalidArgument naming the key; IoError when the file cannot be read or parsed.
RigConfig load_rig_config(const std::string& path);
RigConfig parse_rig_config(const std::string& yaml_text, const std::string& source = "<string>");

}  // namespace hasel::rig
