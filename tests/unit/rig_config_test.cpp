#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <fstream>

#include "hasel/common/error.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_config.h"

namespace {
using hasel::rig::parse_rig_config;

std::string error_of(const std::string& yaml) {
  try {
    parse_rig_config(yaml);
  } catch (const hasel::Error& e) {
    return e.what();
  }
  return "no throw";
}

TEST(RigConfig, TheShippedFileLoadsWithTheDocumentedValues) {
  const auto c = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig.yaml");
  EXPECT_DOUBLE_EQ(c.l_m_mm, 100.0);
  EXPECT_DOUBLE_EQ(c.control_rate_Hz, 200.0);
  EXPECT_DOUBLE_EQ(c.channels[2].limit_kV, 5.5);
  EXPECT_DOUBLE_EQ(c.tendon_map.q_t_mm, 3.75);
}

TEST(RigConfig, EmptyMeansDefaults) { EXPECT_DOUBLE_EQ(parse_rig_config("").l_m_mm, 100.0); }

TEST(RigConfig, ALimitAboveTheCeilingIsRefusedNamingTheKey) {
  const auto e = error_of("safety: {channels: {theta1: {limit_kV: 6.0}}}");
  EXPECT_NE(e.find("safety.channels.theta1.limit_kV = 6"), std::string::npos) << e;
}

TEST(RigConfig, UnknownKeysAndWrongTypesAreErrors) {
  EXPECT_NE(error_of("rig: {lm_mm: 100}").find("rig.lm_mm"), std::string::npos);
  EXPECT_NE(error_of("safety: {channels: {phi3: {}}}").find("safety.channels.phi3"), std::string::npos);
  EXPECT_NE(error_of("rig: {l_m_mm: long}").find("rig.l_m_mm = long: must be a number"), std::string::npos);
  EXPECT_NE(error_of("rig: {control_rate_Hz: .nan}").find("rig.control_rate_Hz"), std::string::npos);
  EXPECT_NE(error_of("sim: {seed: -3}").find("sim.seed"), std::string::npos);
  EXPECT_NE(error_of("rig: [1, 2").find("not valid YAML"), std::string::npos);
  EXPECT_THROW(hasel::rig::load_rig_config("/nonexistent.yaml"), hasel::IoError);
}

}  // namespace

TEST(RigConfig, TheServiceSectionSetsTheDeadmanAndTheMotionLimits) {
  const auto c = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig.yaml");
  EXPECT_DOUBLE_EQ(c.deadman_s, 0.5);
  EXPECT_DOUBLE_EQ(c.motion_limits.max_speed_mm_per_s, 100.0);
  EXPECT_EQ(c.motion_limits.max_points, 100000u);
  const auto d = parse_rig_config("service: {deadman_s: 0.75, motion_limits: {max_points: 10, sphere_tolerance_mm: 2}}");
  EXPECT_DOUBLE_EQ(d.deadman_s, 0.75);
  EXPECT_EQ(d.motion_limits.max_points, 10u);
  EXPECT_DOUBLE_EQ(d.motion_limits.sphere_tolerance_mm, 2.0);
  EXPECT_NE(error_of("service: {deadman_s: 0}").find("service.deadman_s = 0"), std::string::npos);
  EXPECT_NE(error_of("service: {motion_limits: {max_points: 2.5}}").find("service.motion_limits.max_points"),
            std::string::npos);
  EXPECT_NE(error_of("service: {motion_limit: {}}").find("service.motion_limit"), std::string::npos);
}

TEST(RigConfig, TheTeleopSectionSetsTheHoldAndTheJerkAndRefusesValuesOutOfRangeNamingTheKey) {
  const auto c = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig.yaml");
  EXPECT_DOUBLE_EQ(c.teleop.hold_after_s, 0.25);
  EXPECT_DOUBLE_EQ(c.teleop.max_jerk_mm_per_s3, 50000.0);
  const auto d = parse_rig_config("service: {teleop: {hold_after_s: 1.5, max_jerk_mm_per_s3: 8000}}");
  EXPECT_DOUBLE_EQ(d.teleop.hold_after_s, 1.5);
  EXPECT_DOUBLE_EQ(d.teleop.max_jerk_mm_per_s3, 8000.0);
  EXPECT_NE(error_of("service: {teleop: {hold_after_s: 0}}").find("service.teleop.hold_after_s = 0"), std::string::npos);
  EXPECT_NE(error_of("service: {teleop: {hold_after_s: .inf}}").find("service.teleop.hold_after_s"), std::string::npos);
  EXPECT_NE(error_of("service: {teleop: {max_jerk_mm_per_s3: 1e9}}").find("service.teleop.max_jerk_mm_per_s3"),
            std::string::npos);
  EXPECT_NE(error_of("service: {teleop: {jerk: 1}}").find("service.teleop.jerk"), std::string::npos);
}

TEST(RigConfig, TheQtmProfileExtendsTheSimRigWithQtmMocap) {
  using hasel::rig::MocapSource;
  const auto base = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig.yaml");
  EXPECT_EQ(base.mocap.source, MocapSource::kSim);
  const auto c = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig-qtm.yaml");
  EXPECT_EQ(c.mocap.source, MocapSource::kQtm);
  EXPECT_TRUE(c.mocap.simulated_qtm);
  EXPECT_EQ(c.mocap.qtm.base_port, 0);
  EXPECT_EQ(c.mocap.qtm.body, "shoulder");
  EXPECT_FALSE(c.mocap.qtm.udp);
  // Everything else comes from sim-rig.yaml.
  EXPECT_DOUBLE_EQ(c.deadman_s, base.deadman_s);
  EXPECT_DOUBLE_EQ(c.thresholds.mocap_lost_s, 0.1);
  // The client's transform undoes the simulated lab pose.
  const Eigen::Vector3d p_rig(3.0, -7.0, -99.0);
  const Eigen::Vector3d p_lab = c.mocap.sim_R_MR * p_rig + c.mocap.sim_p_MR_mm;
  EXPECT_NEAR((c.mocap.qtm.R_RM * p_lab + c.mocap.qtm.p_RM_mm - p_rig).norm(), 0.0, 1e-9);
  EXPECT_NEAR((c.mocap.qtm.R_RM * c.mocap.sim_R_MR - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
}

TEST(RigConfig, TheMocapSectionIsValidatedNamingTheKey) {
  const auto d = parse_rig_config(
      "mocap: {source: qtm, qtm: {host: qtm.lab, base_port: 22222, body: arm, transport: udp, udp_port: 6734,"
      " rate_Hz: 100, all_frames: true, big_endian: true, R_RM: [[0.7071, -0.7071, 0], [0.7071, 0.7071, 0], [0, 0, 1]], p_RM_mm: [1, 2, 3]}}");
  EXPECT_EQ(d.mocap.qtm.host, "qtm.lab");
  EXPECT_EQ(d.mocap.qtm.base_port, 22222);
  EXPECT_TRUE(d.mocap.qtm.udp);
  EXPECT_TRUE(d.mocap.qtm.big_endian);
  EXPECT_TRUE(d.mocap.qtm.all_frames);
  EXPECT_NE(error_of("mocap: {qtm: {all_frames: sometimes}}").find("mocap.qtm.all_frames = sometimes: must be true or false"),
            std::string::npos);
  EXPECT_EQ(d.mocap.qtm.udp_port, 6734);
  // Rounded entries are re-orthonormalised to the nearest rotation.
  EXPECT_NEAR((d.mocap.qtm.R_RM.transpose() * d.mocap.qtm.R_RM - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(d.mocap.qtm.R_RM(1, 0), std::sqrt(0.5), 1e-4);
  EXPECT_NE(error_of("mocap: {source: vicon}").find("mocap.source = vicon: expected sim or qtm"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {transport: serial}}").find("mocap.qtm.transport = serial"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {base_port: 0}}").find("mocap.qtm.base_port = 0"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {base_port: 70000}}").find("mocap.qtm.base_port"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {body: ''}}").find("mocap.qtm.body"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {R_RM: [[1, 0, 0], [0, 1, 0]]}}").find("mocap.qtm.R_RM"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {R_RM: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}}").find("not a reflection"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {R_RM: [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]}}").find("must be a rotation"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {p_RM_mm: [1, 2]}}").find("mocap.qtm.p_RM_mm"), std::string::npos);
  EXPECT_NE(error_of("mocap: {qtm: {frequency: 100}}").find("mocap.qtm.frequency"), std::string::npos);
  EXPECT_NE(error_of("mocap: {simulated_qtm: {enabled: true}}").find("needs mocap.source: qtm"), std::string::npos);
  EXPECT_NE(error_of("mocap: {source: qtm, simulated_qtm: {}, qtm: {host: 10.0.0.5}}").find("127.0.0.1 only"),
            std::string::npos);
}

TEST(RigConfig, AProfileThatExtendsAMissingFileIsAnError) {
  const std::string path = testing::TempDir() + "/profile-" + std::to_string(::getpid()) + ".yaml";
  {
    std::FILE* f = std::fopen(path.c_str(), "w");
    std::fputs("extends: no-such-base.yaml\nmocap: {source: qtm}\n", f);
    std::fclose(f);
  }
  EXPECT_THROW(hasel::rig::load_rig_config(path), hasel::IoError);
}

// Issue 11 item 9: the whole-number check ran after the cast to int, so 2.7 loaded as 2.
TEST(RigConfig, AFractionalCountIsRefusedNotTruncated) {
  const auto e = error_of("safety: {thresholds: {arming_ticks: 2.7}}");
  EXPECT_NE(e.find("safety.thresholds.arming_ticks = 2.7: must be a whole number"), std::string::npos) << e;
  EXPECT_EQ(parse_rig_config("safety: {thresholds: {arming_ticks: 3}}").thresholds.arming_ticks, 3);
}

// Regression (issue 12, an outside test): the paper's daqmx config had no mocap section, so
// mocap.source took its default, the simulated rig's cameras, which see no real arm: arming on
// mocap feedback latched mocap_lost with nothing saying why. Now refused at start, naming the key.
/// The error loading config/paper-rig-daqmx.yaml extended by `extra` gives ("no throw" if none).
std::string paper_daqmx_with(const std::string& extra) {
  char path[] = "/tmp/hasel-rig-XXXXXX.yaml";
  const int fd = mkstemps(path, 5);
  if (fd < 0) return "mkstemps failed";
  const std::string text = std::string("extends: ") + HASEL_SOURCE_DIR + "/config/paper-rig-daqmx.yaml\n" + extra + "\n";
  const bool written = write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size());
  close(fd);
  std::string m = written ? "no throw" : "write failed";
  try {
    if (written) hasel::rig::load_rig_config(path);
  } catch (const hasel::Error& e) {
    m = e.what();
  }
  unlink(path);
  return m;
}

TEST(RigConfig, BackendDaqmxRefusesTheSimulatedCamerasAndThePaperConfigUsesAQtm) {
  const auto paper = hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/paper-rig-daqmx.yaml");
  EXPECT_EQ(paper.mocap.source, hasel::rig::MocapSource::kQtm);
  EXPECT_FALSE(paper.mocap.simulated_qtm);
  std::string m = paper_daqmx_with("mocap: {source: sim}");
  EXPECT_EQ(m.rfind("mocap.source = sim: the simulated cameras see the simulated rig", 0), 0u) << m;
  EXPECT_NE(m.find("needs mocap.source: qtm"), std::string::npos) << m;
  // And the simulated QTM, named by its real key (the message named `mocap.qtm.simulated`, a key
  // that does not exist: writing it gave "unknown key").
  m = paper_daqmx_with("mocap: {simulated_qtm: {enabled: true}, qtm: {host: 127.0.0.1}}");
  EXPECT_EQ(m.rfind("mocap.simulated_qtm.enabled = true: ", 0), 0u) << m;
}

// Issue 12: the generator-frequency referral was a shoulder-sim flag only; shoulderd could not
// turn it on. rig.sensing configures it for both, through protocol_config_from (the boot
// calibration's and the live loop's front end alike), and bad values name their keys.
TEST(RigConfig, TheSensingReferralIsAConfigKeyForShoulderSimAndShoulderd) {
  const auto off = parse_rig_config("");
  EXPECT_FALSE(off.refer_to_nominal_frequency);
  EXPECT_EQ(hasel::experiments::protocol_config_from(off, 1).lockin.refer_to_frequency_Hz, 0.0);
  const auto on = parse_rig_config("rig: {sensing: {refer_to_nominal_frequency: true, circuit_gain: 2}}");
  const auto p = hasel::experiments::protocol_config_from(on, 1);
  EXPECT_EQ(p.lockin.refer_to_frequency_Hz, p.rig.sensing.excitation_frequency_Hz);
  EXPECT_GT(p.lockin.refer_to_frequency_Hz, 0.0);
  EXPECT_EQ(p.lockin.circuit_gain, 2.0);
  EXPECT_TRUE(hasel::rig::load_rig_config(HASEL_SOURCE_DIR "/config/paper-rig-daqmx.yaml").refer_to_nominal_frequency);
  EXPECT_NE(error_of("rig: {sensing: {refer_to_nominal_frequency: maybe}}").find("rig.sensing.refer_to_nominal_frequency"),
            std::string::npos);
  EXPECT_NE(error_of("rig: {sensing: {circuit_gain: 0}}").find("rig.sensing.circuit_gain = 0"), std::string::npos)
      << error_of("rig: {sensing: {circuit_gain: 0}}");
  EXPECT_NE(error_of("rig: {sensing: {gain: 1}}").find("rig.sensing.gain"), std::string::npos);
}

namespace {

// sim.plant (issue 13): robustness studies without C++.
TEST(SimPlant, OverridesParseAndReachTheSimulatedRig) {
  const auto c = parse_rig_config(
      "sim:\n  plant:\n    slack_scale: 2\n    extra_lag_s: [0.025, 0, 0, 0.01]\n    sensing_noise_scale: 3\n"
      "    mocap_drop_probability: 0.05\n    mocap_latency_s: 0.012\n    q_free_scale: 0.9\n    generator_detune_fraction: -0.005\n");
  ASSERT_TRUE(c.sim_plant.any());
  const auto base = hasel::experiments::default_protocol_config(1).rig;
  const auto p = hasel::experiments::protocol_config_from(c, 1).rig;
  for (std::size_t i = 0; i < hasel::kNumChannels; ++i) {
    EXPECT_DOUBLE_EQ(p.joint.slack_mm[i], 2.0 * base.joint.slack_mm[i]);
    EXPECT_DOUBLE_EQ(p.hasel[i].q_free_5kV_mm, 0.9 * base.hasel[i].q_free_5kV_mm);
    EXPECT_DOUBLE_EQ(p.hasel[i].F_block_5kV_N, base.hasel[i].F_block_5kV_N) << "not overridden, yet changed";
  }
  EXPECT_DOUBLE_EQ(p.hasel[0].extra_lag_s, 0.025);
  EXPECT_DOUBLE_EQ(p.hasel[1].extra_lag_s, 0.0);
  EXPECT_DOUBLE_EQ(p.hasel[3].extra_lag_s, 0.01);
  EXPECT_DOUBLE_EQ(p.sensing.white_noise_V, 3.0 * base.sensing.white_noise_V);
  EXPECT_DOUBLE_EQ(p.sensing.inband_noise_per_kV_V, 3.0 * base.sensing.inband_noise_per_kV_V);
  EXPECT_DOUBLE_EQ(p.mocap.drop_probability, 0.05);
  EXPECT_DOUBLE_EQ(p.mocap.latency_s, 0.012);
  EXPECT_DOUBLE_EQ(p.sensing.generator_detune_fraction, -0.005);
  EXPECT_DOUBLE_EQ(p.joint.damping_N_m_s_per_rad, base.joint.damping_N_m_s_per_rad);
  EXPECT_FALSE(parse_rig_config("").sim_plant.any());
}

TEST(SimPlant, BadOverridesNameTheKeyTheValueAndTheReason) {
  EXPECT_EQ(error_of("sim: {plant: {slak_scale: 2}}").rfind("sim.plant.slak_scale = (unknown key)", 0), 0u)
      << error_of("sim: {plant: {slak_scale: 2}}");
  EXPECT_EQ(error_of("sim: {plant: {extra_lag_s: -0.01}}").rfind("sim.plant.extra_lag_s = -0.01: must be in [0", 0), 0u)
      << error_of("sim: {plant: {extra_lag_s: -0.01}}");
  EXPECT_EQ(error_of("sim: {plant: {q_free_scale: [1, 1, 1]}}").rfind("sim.plant.q_free_scale = (a list of 3)", 0), 0u);
  EXPECT_EQ(error_of("sim: {plant: {F_block_scale: [1, 1, big, 1]}}").rfind("sim.plant.F_block_scale[2] = big: must be a number", 0),
            0u);
  EXPECT_EQ(error_of("sim: {plant: {mocap_drop_probability: .nan}}").rfind("sim.plant.mocap_drop_probability", 0), 0u);
  EXPECT_EQ(error_of("sim: {plant: 3}").rfind("sim.plant = (not a mapping)", 0), 0u);
  // Regressions (an outside test): a key given twice took the last value; an empty value said
  // "(not a scalar)"; the bounds printed as [0.000000, 4.000000].
  EXPECT_EQ(error_of("sim:\n  plant:\n    slack_scale: 1\n    slack_scale: 2\n").rfind("sim.plant.slack_scale = (twice): is given twice", 0), 0u);
  EXPECT_EQ(error_of("sim:\n  plant:\n    slack_scale:\n").rfind("sim.plant.slack_scale = (empty): must be a number", 0), 0u);
  EXPECT_EQ(error_of("sim: {plant: {slack_scale: 5}}"), "sim.plant.slack_scale = 5: must be in [0, 4]");
  EXPECT_FALSE(parse_rig_config("sim:\n  plant:\n").sim_plant.any());
  // The paper's rig with a plant override: refused (a real rig has no simulated plant).
  const std::string path = testing::TempDir() + "/daqmx-plant-" + std::to_string(getpid()) + ".yaml";
  {
    std::ofstream f(path);
    f << "extends: " HASEL_SOURCE_DIR "/config/paper-rig-daqmx.yaml\nsim: {plant: {slack_scale: 2}}\n";
  }
  std::string e = "no throw";
  try {
    hasel::rig::load_rig_config(path);
  } catch (const hasel::Error& x) {
    e = x.what();
  }
  std::remove(path.c_str());
  EXPECT_NE(e.find("sim.plant"), std::string::npos) << e;
  EXPECT_NE(e.find("backend daqmx"), std::string::npos) << e;
}

}  // namespace

// issue 13: how far the calibration path goes, for the boot calibration and Calibrate alike.
TEST(RigConfig, TheCalibrationConeIsValidatedAndReachesBothCalibrations) {
  EXPECT_DOUBLE_EQ(parse_rig_config("").calibration_cone_deg, 45.0);
  const auto c = parse_rig_config("calibration: {cone_deg: 30}");
  EXPECT_DOUBLE_EQ(c.calibration_cone_deg, 30.0);
  const auto p = hasel::experiments::protocol_config_from(c, 1);
  EXPECT_DOUBLE_EQ(p.calibration.cone_deg, 30.0);
  EXPECT_DOUBLE_EQ(p.calibration.hops_cone_deg, 29.0);
  const auto high = error_of("calibration: {cone_deg: 50}");
  EXPECT_NE(high.find("calibration.cone_deg = 50"), std::string::npos) << high;
  EXPECT_NE(error_of("calibration: {cone_deg: 5}").find("calibration.cone_deg = 5"), std::string::npos);
  EXPECT_NE(error_of("calibration: {cone: 30}").find("calibration.cone"), std::string::npos);
}

TEST(RigConfig, FfPiGainsThatNoPlausibleRigHoldsAreRefusedNamingTheKey) {
  // Regression (an outside test): kd 0.3-1 kV s/mm was accepted and every run latched.
  for (const auto& [key, bad] : {std::pair{"kp_kV_per_mm", "4"}, {"ki_kV_per_mm_s", "28"}, {"kd_kV_s_per_mm", "0.3"}}) {
    try {
      parse_rig_config(std::string("controller:\n  ff_pi:\n    ") + key + ": " + bad + "\n");
      ADD_FAILURE() << key << " " << bad << " was accepted";
    } catch (const hasel::InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("controller.ff_pi.") + key), std::string::npos) << e.what();
    }
  }
  const auto at_limits = parse_rig_config("controller:\n  ff_pi:\n    kp_kV_per_mm: 2\n    ki_kV_per_mm_s: 20\n    kd_kV_s_per_mm: 0.15\n");
  EXPECT_DOUBLE_EQ(at_limits.ff_pi.kd_kV_s_per_mm, hasel::control::kFfPiMaxKd_kV_s_per_mm);
}
