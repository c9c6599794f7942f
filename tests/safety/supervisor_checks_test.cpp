// Supervisor-level tests for the checks the simulated rig does not reach through a fault script:
// loop deadline, DAQ error and block size, lost excitation, interlock, estimator range, tracking
// error, and limit changes. Inputs are handed to the supervisor directly, tick by tick.
#include <gtest/gtest.h>

#include "hasel/safety/supervisor.h"
#include "support/supervisor_rig.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using safety::SupervisorState;


struct Rig : test_support::SupervisorRig {
  Rig() : SupervisorRig(test_support::supervisor_config(5.0)) {}
  using SupervisorRig::tick;
  void tick(const safety::TickInputs& in) { SupervisorRig::tick({2, 2, 2, 2}, in); }
  void tick() { tick(healthy()); }
  void run() {
    ASSERT_TRUE(arm_and_run());
    tick();
  }
};

TEST(SupervisorChecks, OneMissedDeadlineHoldsThreeInARowFault) {
  Rig r;
  r.run();
  for (int k = 0; k < 5; ++k) {  // isolated misses: hold
    auto in = r.healthy();
    in.missed_periods = 1;
    r.tick(in);
    r.tick();
  }
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  for (int k = 0; k < 3; ++k) {
    auto in = r.healthy();
    in.missed_periods = 1;
    r.tick(in);
  }
  EXPECT_EQ(r.sup.latched().code, FaultCode::kLoopDeadline);
}

TEST(SupervisorChecks, OneDaqErrorHoldsTwoFault) {
  Rig r;
  r.run();
  auto in = r.healthy();
  in.daq = drivers::DaqStatus::kError;
  r.tick(in);
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  in = r.healthy();
  in.daq = drivers::DaqStatus::kError;
  r.tick(in);
  in = r.healthy();
  in.daq = drivers::DaqStatus::kError;
  r.tick(in);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kDaqError);
}

TEST(SupervisorChecks, WrongBlockSizeFaults) {
  Rig r;
  r.run();
  auto in = r.healthy();
  in.num_samples = 999;
  r.tick(in);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kDaqBlockSize);
  EXPECT_DOUBLE_EQ(r.sup.latched().value, 999.0);
}

TEST(SupervisorChecks, AllChannelsNearZeroIsLostExcitationNotAShort) {
  Rig r;
  r.run();
  for (int k = 0; k < 5; ++k) {
    auto in = r.healthy();
    in.sensing_V = {0.01, 0.02, 0.0, 0.01};
    r.tick(in);
  }
  EXPECT_EQ(r.sup.latched().code, FaultCode::kSensingLost);
}

TEST(SupervisorChecks, InterlockOpenFailsArmingAndFaultsArmedHv) {
  Rig r;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  auto in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  EXPECT_EQ(r.sup.state(), SupervisorState::kDisarmed);  // arming failed, nothing latched
  EXPECT_FALSE(r.sup.arm(false, false).ok) << "Arm accepted while the last tick read the interlock open";
  r.tick();  // closed again
  r.run();
  in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kInterlockOpen);
  for (double v : r.sup.commanded_kV()) EXPECT_EQ(v, 0.0);  // immediate
  EXPECT_FALSE(r.sup.reset("interlock test").ok);          // still open on the last tick
  r.tick();
  EXPECT_TRUE(r.sup.reset("interlock closed").ok);
}

TEST(SupervisorChecks, AResetIsRefusedWhileAnotherCauseThatLatchesAtRestIsPresent) {
  // Regression (issue 11): the interlock latched, then a sensing circuit opened as well (the first
  // cause wins the latch). Closing the interlock made the reset answer OK, and the open circuit
  // latched again on the next tick. The reset must be refused and name the other cause.
  Rig r;
  r.run();
  auto in = r.healthy();
  in.interlock_closed = false;
  r.tick(in);
  ASSERT_EQ(r.sup.latched().code, FaultCode::kInterlockOpen);
  for (int k = 0; k < 6; ++k) {  // the interlock closes again; theta1's circuit reads open
    in = r.healthy();
    in.sensing_V[1] = 9.9;
    r.tick(in);
  }
  const auto refused = r.sup.reset("interlock closed");
  EXPECT_FALSE(refused.ok);
  EXPECT_NE(refused.message().find("sensing_open"), std::string::npos) << refused.message();
  EXPECT_EQ(r.sup.state(), SupervisorState::kFault);
  r.tick();  // the circuit is repaired: the reset goes through and nothing re-latches
  EXPECT_TRUE(r.sup.reset("circuit repaired").ok);
  r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kDisarmed) << to_string(r.sup.latched().code);
}

TEST(SupervisorChecks, ArmingRestartsItsSelfTestOnABadSensingTick) {
  Rig r;
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  for (int k = 0; k < 8; ++k) r.tick();
  auto in = r.healthy();
  in.sensing_V[1] = 9.9;  // one railed sample: not yet a fault (needs 4), but not a clean test
  r.tick(in);
  for (int k = 0; k < 9; ++k) r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kArming);
  r.tick();
  EXPECT_EQ(r.sup.state(), SupervisorState::kArmed);
}

TEST(SupervisorChecks, ArmingOnMocapFeedbackWithoutFreshFramesLatchesMocapLost) {
  // The self test runs at 0 V, but arming must not reach Armed on a feedback that is not there
  // (a QTM that is down): the first stale tick of the test latches mocap_lost.
  Rig r;
  auto mocap = [&](double age_s) {
    auto in = r.healthy();
    in.mocap_in_use = true;
    in.mocap_age_s = age_s;
    return in;
  };
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  for (int k = 0; k < 3; ++k) r.tick(mocap(0.02));  // fresh
  EXPECT_EQ(r.sup.state(), SupervisorState::kArming);
  r.tick(mocap(0.25));  // no frame for 250 ms
  EXPECT_EQ(r.sup.state(), SupervisorState::kFault);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kMocapLost);
  for (double v : r.sup.commanded_kV()) EXPECT_EQ(v, 0.0);
  EXPECT_FALSE(r.sup.reset("still no frames").ok);  // the cause persists on the last tick
  r.tick(mocap(0.01));
  EXPECT_TRUE(r.sup.reset("QTM is back").ok);
  // Disarmed, the same staleness latches nothing: it only matters with HV or while arming.
  for (int k = 0; k < 5; ++k) r.tick(mocap(0.25));
  EXPECT_EQ(r.sup.state(), SupervisorState::kDisarmed);
  // With fresh frames the self test passes.
  ASSERT_TRUE(r.sup.arm(false, false).ok);
  for (int k = 0; k < 20 && r.sup.state() == SupervisorState::kArming; ++k) r.tick(mocap(0.01));
  EXPECT_EQ(r.sup.state(), SupervisorState::kArmed);
}

TEST(SupervisorChecks, EstimatorOutOfRangeForHalfASecondFaults) {
  Rig r;
  r.run();
  auto bad = [&] {
    auto in = r.healthy();
    in.estimator_in_use = true;
    in.estimate_in_range = false;
    return in;
  };
  for (int k = 0; k < 99; ++k) r.tick(bad());
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  r.tick(bad());
  EXPECT_EQ(r.sup.latched().code, FaultCode::kEstimatorRange);
}

TEST(SupervisorChecks, TrackingErrorAboveTheBoundForTwoSecondsFaults) {
  Rig r;
  r.run();
  auto off = [&] {
    auto in = r.healthy();
    in.tracking_active = true;
    in.tracking_error_mm = 45.0;
    return in;
  };
  for (int k = 0; k < 399; ++k) r.tick(off());
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  r.tick(off());
  EXPECT_EQ(r.sup.latched().code, FaultCode::kTrackingError);
  EXPECT_DOUBLE_EQ(r.sup.latched().value, 45.0);
}

TEST(SupervisorChecks, LimitsTheAmplifierCannotDoAreRefusedWhereTheyTakeEffect) {
  // Review: SetLimits checked the amplifier's reach and slew on the request only; the loop's
  // set_limits, which any caller reaches, took them. theta1 here: 1000 V/V from a +-4 V AO
  // (4 kV), slewing at most 100 kV/s.
  Rig r;
  r.amps.set_info(Channel::kTheta1, {"fake", 1000.0, 10.0, 100.0, 4.0});
  const auto high = r.sup.set_limits(2, {5.0, 50.0});
  EXPECT_FALSE(high.ok);
  EXPECT_NE(high.message().find("channels.theta1.limit_kV = 5: above what its amplifier (fake) reaches, 4 kV"),
            std::string::npos)
      << high.message();
  const auto fast = r.sup.set_limits(2, {3.0, 150.0});
  EXPECT_FALSE(fast.ok);
  EXPECT_NE(fast.message().find("channels.theta1.slew_kV_per_s = 150: faster than its amplifier (fake) slews, 100 kV/s"),
            std::string::npos)
      << fast.message();
  EXPECT_TRUE(r.sup.set_limits(2, {4.0, 100.0}).ok);
}

TEST(SupervisorChecks, LimitsChangeOnlyWhileDisarmedAndNeverAboveTheCeiling) {
  Rig r;
  EXPECT_TRUE(r.sup.set_limits(2, {3.0, 50.0}).ok);
  const auto above = r.sup.set_limits(2, {6.0, 50.0});
  EXPECT_FALSE(above.ok);
  EXPECT_NE(above.message().find("channels.theta1.limit_kV = 6"), std::string::npos) << above.message();
  r.run();
  EXPECT_FALSE(r.sup.set_limits(2, {2.0, 50.0}).ok);
  r.tick();
  EXPECT_LE(r.sup.commanded_kV()[2], 2.0 + 1e-12);  // 2 kV requested, 3 kV allowed
  safety::SafetyEvent e;
  bool logged = false;
  while (r.sup.pop_event(e)) logged = logged || (e.kind == safety::SafetyEvent::Kind::kLimits && e.new_value == 3.0);
  EXPECT_TRUE(logged);
}

}  // namespace

namespace {
TEST(SupervisorChecks, PersistenceCountsOnlyWhileTheCheckIsRelevant) {
  // At rest and 0 V the estimate is out of range; that must not count toward a fault before HV is
  // allowed, or arming would latch estimator_range on its first armed tick.
  Rig r;
  auto rest = [&] {
    auto in = r.healthy();
    in.estimator_in_use = true;
    in.estimate_in_range = false;
    return in;
  };
  for (int k = 0; k < 500; ++k) r.tick(rest());  // 2.5 s disarmed, out of range
  ASSERT_TRUE(r.sup.arm(true, true).ok);
  while (r.sup.state() == SupervisorState::kArming) r.tick(rest());
  r.tick(rest());
  EXPECT_EQ(r.sup.state(), SupervisorState::kArmed);  // the 0.5 s starts now
  for (int k = 0; k < 98; ++k) r.tick(rest());
  EXPECT_EQ(r.sup.state(), SupervisorState::kArmed);
  r.tick(rest());
  EXPECT_EQ(r.sup.latched().code, FaultCode::kEstimatorRange);
}
}  // namespace
