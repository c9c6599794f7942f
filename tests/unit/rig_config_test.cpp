#include <gtest/gtest.h>

#include "hasel/common/error.h"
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
  EXPECT_DOUBLE_EQ(c.deadman_s, 0.25);
  EXPECT_DOUBLE_EQ(c.motion_limits.max_speed_mm_per_s, 100.0);
  EXPECT_EQ(c.motion_limits.max_points, 100000u);
  const auto d = parse_rig_config("service: {deadman_s: 0.5, motion_limits: {max_points: 10, sphere_tolerance_mm: 2}}");
  EXPECT_DOUBLE_EQ(d.deadman_s, 0.5);
  EXPECT_EQ(d.motion_limits.max_points, 10u);
  EXPECT_DOUBLE_EQ(d.motion_limits.sphere_tolerance_mm, 2.0);
  EXPECT_NE(error_of("service: {deadman_s: 0}").find("service.deadman_s = 0"), std::string::npos);
  EXPECT_NE(error_of("service: {motion_limits: {max_points: 2.5}}").find("service.motion_limits.max_points"),
            std::string::npos);
  EXPECT_NE(error_of("service: {motion_limit: {}}").find("service.motion_limit"), std::string::npos);
}
