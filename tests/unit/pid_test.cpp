#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "hasel/common/error.h"
#include "hasel/control/controller.h"
#include "hasel/control/pid.h"

namespace {
using namespace hasel::control;

TEST(PaperPid, StepResponseIsThePerTickFormula) {
  PaperPid pid({0.5, 0.01, 2.0}, 5.5);
  // Tick 0: no derivative yet; the integrator includes this tick's error.
  EXPECT_NEAR(pid.update(1.0), 0.5 * 1.0 + 0.01 * 1.0, 1e-12);
  // Tick 1, same error: P + 2 ticks of I, derivative 0.
  EXPECT_NEAR(pid.update(1.0), 0.5 + 0.02, 1e-12);
  // Tick 2, error 1.5: derivative 2.0 * 0.5.
  EXPECT_NEAR(pid.update(1.5), 0.5 * 1.5 + 0.02 + 0.015 + 2.0 * 0.5, 1e-12);
}

TEST(PaperPid, NeverCommandsANegativeVoltage) {
  PaperPid pid({1.0, 0.01, 0.0}, 5.5);
  for (int k = 0; k < 100; ++k) EXPECT_GE(pid.update(-3.0), 0.0);
}

TEST(PaperPid, AntiWindupStopsTheIntegratorAtTheLimit) {
  PaperPid pid({0.1, 0.05, 0.0}, 2.0);
  for (int k = 0; k < 10000; ++k) EXPECT_LE(pid.update(10.0), 2.0);
  // Without anti-windup the integrator would hold ~5000 V and take ages to unwind.
  EXPECT_LE(pid.integrator(), 2.0);
  const double after = pid.update(-10.0);
  EXPECT_LT(after, 2.0);  // the first negative error already pulls the output off the limit
}

TEST(PaperPid, OutputLowPassSmoothsASteP) {
  PaperPid pid({1.0, 0.0, 0.0}, 5.5, 0.5);
  EXPECT_NEAR(pid.update(1.0), 0.5, 1e-12);
  EXPECT_NEAR(pid.update(1.0), 0.75, 1e-12);
}

TEST(PaperPid, NonFiniteErrorHoldsTheOutput) {
  PaperPid pid({1.0, 0.01, 0.0}, 5.5);
  const double u = pid.update(1.0);
  EXPECT_DOUBLE_EQ(pid.update(std::nan("")), u);
}

TEST(TableII, GainsAreTheTableVerbatim) {
  const auto g = table_ii_gains(PaperRun::kLemniscateMocap).gains;
  EXPECT_DOUBLE_EQ(g[0].kp_V_per_mm, 0.4);
  EXPECT_DOUBLE_EQ(g[1].ki_V_per_mm_tick, 3e-3);
  EXPECT_DOUBLE_EQ(g[3].kd_V_tick_per_mm, 1.0);
  const auto s = table_ii_gains(PaperRun::kStarSelfSensing).gains;
  EXPECT_DOUBLE_EQ(s[2].kp_V_per_mm, 0.8);
  EXPECT_DOUBLE_EQ(s[0].ki_V_per_mm_tick, 1e-3);
  EXPECT_DOUBLE_EQ(s[1].kd_V_tick_per_mm, 0.0);
}

TEST(PaperController, ConvertsAmplifierInputVoltsToKilovoltsPerChannel) {
  PaperGainSet g;
  for (auto& x : g.gains) x = {1.0, 0.0, 0.0};
  PaperController c(g, {2000, 1000, 1000, 1000}, {5.5, 5.5, 5.5, 5.5}, 1.0);
  ControlInput in;
  in.q_ref_mm = {4, 4, 4, 4};
  in.q_fb_mm = {3, 3, 3, 3};
  hasel::PerChannel kV{};
  c.update(in, kV);
  EXPECT_DOUBLE_EQ(kV[0], 2.0);  // 1 V at 2000 V/V
  EXPECT_DOUBLE_EQ(kV[1], 1.0);
}

TEST(FfPiController, RefusesToRunWithoutAnInverseModel) {
  EXPECT_THROW(FfPiController(ActuatorInverseModel{}, {}, {5.5, 5.5, 5.5, 5.5}, 0.005), hasel::InvalidArgument);
}

namespace {
ActuatorInverseModel linear_inverse() {
  std::vector<InverseSample> s;
  for (int i = 0; i < 400; ++i) {
    const double q = 3.5 + 0.01 * i;
    InverseSample x;
    x.q_mm = {q, q, q, q};
    x.hv_kV = {0.5 * q, 0.5 * q, 0.5 * q, 0.5 * q};
    s.push_back(x);
  }
  return ActuatorInverseModel::fit(s);
}
/// The request on channel 0 for one tick with error e (reference 5 mm, feedback 5 - e).
double request(FfPiController& c, double e, bool valid = true) {
  ControlInput in;
  in.q_ref_mm = in.q_ref_ahead_mm = {5, 5, 5, 5};
  in.q_fb_mm = {5 - e, 5 - e, 5 - e, 5 - e};
  in.feedback_valid = valid;
  hasel::PerChannel kV{};
  c.update(in, kV);
  return kV[0];
}
/// A pose held 0.1-0.2 mm off its reference in tendon space, and the voltages holding it.
ControlInput held_pose_input() {
  ControlInput in;
  in.q_ref_mm = in.q_ref_ahead_mm = {5, 5, 5, 5};
  in.q_fb_mm = {4.9, 5.1, 5.0, 4.8};
  return in;
}
constexpr hasel::PerChannel kHeld_kV{3.1, 2.2, 4.0, 0.0};
/// take_over() then update() on the same input must request exactly the held voltages.
hasel::PerChannel expect_takes_over(hasel::control::Controller& c, const ControlInput& in) {
  c.take_over(in, kHeld_kV);
  hasel::PerChannel kV{};
  c.update(in, kV);
  for (std::size_t i = 0; i < 4; ++i) EXPECT_NEAR(kV[i], kHeld_kV[i], 1e-9) << c.name() << " channel " << i;
  return kV;
}
}  // namespace

TEST(FfPiController, TheDerivativeActsOnTheErrorsLowPassedRateAndNeverOnAGapInTheFeedback) {
  const auto model = linear_inverse();
  FfPiGains g;
  g.ki_kV_per_mm_s = 0.0;
  g.kd_kV_s_per_mm = 0.0;  // the default has one (0.02): this is the reference without
  g.engage_s = 0.0;        // full feedback from the first tick (the fade-in has its own test)
  FfPiController pi(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  g.kd_kV_s_per_mm = 0.05;
  g.derivative_tau_s = 0.0;  // no low-pass: the rate of one tick
  FfPiController pd(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  // The first tick has no rate: PD equals PI.
  EXPECT_DOUBLE_EQ(request(pd, 0.1), request(pi, 0.1));
  // 0.1 mm more error in 5 ms: 20 mm/s, 1 kV at 0.05 kV s/mm on top of the proportional part.
  EXPECT_NEAR(request(pd, 0.2) - request(pi, 0.2), 1.0, 1e-9);
  // A tick without feedback, and the one after it, give no rate (no step from 0 to the error).
  EXPECT_DOUBLE_EQ(request(pd, 0.0, false), request(pi, 0.0, false));
  EXPECT_DOUBLE_EQ(request(pd, 0.2), request(pi, 0.2));
  // reset() forgets the last error.
  pd.reset();
  pi.reset();
  EXPECT_DOUBLE_EQ(request(pd, 0.3), request(pi, 0.3));
  // With the low-pass (20 ms), one tick's rate passes only in part: 1 - exp(-5/20) of it.
  g.derivative_tau_s = 0.02;
  FfPiController lp(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  request(lp, 0.1);
  request(pi, 0.1);
  EXPECT_NEAR(request(lp, 0.2) - request(pi, 0.2), 1.0 * (1.0 - std::exp(-0.25)), 1e-9);
  // Gains are validated.
  g.kd_kV_s_per_mm = -1.0;
  EXPECT_THROW(FfPiController(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005), hasel::InvalidArgument);
}

TEST(FfPiController, AfterAResetTheFeedbackFadesInWhileTheFeedforwardActsAtOnce) {
  // Regression (issue 13): at full gain from the first tick, the PI kicked on the estimate's swing
  // while the first kV took up the slack tendons; on seed 40 the kick latched `oscillation`.
  const auto model = linear_inverse();
  FfPiGains g;
  g.kd_kV_s_per_mm = 0.0;
  g.ki_kV_per_mm_s = 0.0;
  g.kp_kV_per_mm = 1.0;
  g.engage_s = 0.5;  // 100 ticks of 5 ms
  FfPiController c(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  const double ff = request(c, 0.0);  // tick 0: the feedforward alone
  c.reset();
  EXPECT_DOUBLE_EQ(request(c, 2.0), ff) << "a 2 mm error on the first tick after a reset moved the request";
  // Half way (tick 50) the weight is 1/2; from tick 100 on it is 1.
  for (int k = 1; k < 50; ++k) request(c, 2.0);
  EXPECT_NEAR(request(c, 2.0) - ff, 0.5 * 2.0, 1e-9);
  for (int k = 51; k < 100; ++k) request(c, 2.0);
  EXPECT_NEAR(request(c, 2.0) - ff, 2.0, 1e-12);
  EXPECT_NEAR(request(c, 2.0) - ff, 2.0, 1e-12);
  // A reset starts the fade again; engage_s 0 is full feedback at once; the range is validated.
  c.reset();
  EXPECT_DOUBLE_EQ(request(c, 2.0), ff);
  g.engage_s = 0.0;
  FfPiController now(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  EXPECT_NEAR(request(now, 2.0) - ff, 2.0, 1e-12);
  for (const double bad : {-0.1, 5.1, std::nan("")}) {
    g.engage_s = bad;
    EXPECT_THROW(FfPiController(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005), hasel::InvalidArgument) << bad;
  }
}

TEST(FfPiController, IsEngagedOnlyOnceItsFeedbackActsInFull) {
  // What a run's start asks before taking the held voltages over (Runtime::hand_over). Regression
  // (issue 13): a run sent right after Arm took ff-pi's first volts over as a pose held.
  const auto model = linear_inverse();
  FfPiGains g;
  g.engage_s = 0.5;  // 100 ticks of 5 ms
  FfPiController c(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  EXPECT_FALSE(c.engaged()) << "a new controller starts as from a reset";
  for (int k = 0; k < 99; ++k) request(c, 1.0);
  EXPECT_FALSE(c.engaged()) << "99 of the fade-in's 100 ticks";
  request(c, 1.0);
  EXPECT_TRUE(c.engaged());
  c.reset();
  EXPECT_FALSE(c.engaged());
  g.engage_s = 0.0;
  EXPECT_TRUE(FfPiController(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005).engaged());
  PaperController paper(table_ii_gains(PaperRun::kLemniscateMocap), {2000, 1000, 1000, 1000}, {5.5, 5.5, 5.5, 5.5}, 0.5);
  EXPECT_TRUE(paper.engaged()) << "no fade-in: what it holds is always its own";
}

TEST(FfPiController, TakingOverAHeldPoseRequestsTheHeldVoltagesOnItsFirstTick) {
  // Regression (issue 13): a run from a pose held away from rest reset the controller, dropping
  // the integrators that held it; the arm sagged 7 mm (13 mm with the fade-in).
  const auto model = linear_inverse();
  FfPiGains g;  // the defaults: kd, and the fade-in part way
  FfPiController c(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  for (int k = 0; k < 30; ++k) request(c, 0.05);  // 30 ticks into the fade
  ControlInput in = held_pose_input();
  hasel::PerChannel kV = expect_takes_over(c, in);
  // From there the loop acts as before: a larger error pulls harder, no derivative kick.
  hasel::PerChannel kV2{};
  in.q_fb_mm = {4.8, 5.1, 5.0, 4.8};
  c.update(in, kV2);
  EXPECT_GT(kV2[0], kV[0]);
  EXPECT_LT(kV2[0] - kV[0], 0.2);
  // A held voltage beyond the limit, or not finite, is taken as the limit or 0.
  FfPiController d(model, g, {5.5, 5.5, 5.5, 5.5}, 0.005);
  d.take_over(in, {9.0, std::nan(""), 1.0, 1.0});
  d.update(in, kV);
  EXPECT_NEAR(kV[0], 5.5, 1e-9);
  EXPECT_NEAR(kV[1], 0.0, 1e-9);
}

TEST(PaperController, TakingOverAHeldPoseRequestsTheHeldVoltagesOnItsFirstTick) {
  PaperController c(table_ii_gains(PaperRun::kLemniscateMocap), {2000, 1000, 1000, 1000}, {5.5, 5.5, 5.5, 5.5}, 0.5);
  ControlInput in = held_pose_input();
  hasel::PerChannel kV = expect_takes_over(c, in);
  // A reset starts from 0 V again.
  c.reset();
  in.q_fb_mm = in.q_ref_mm;
  c.update(in, kV);
  for (std::size_t i = 0; i < 4; ++i) EXPECT_NEAR(kV[i], 0.0, 1e-12);
}

TEST(InverseModel, IsMonotoneAndTapersBelowTheData) {
  std::vector<InverseSample> s;
  for (int i = 0; i < 400; ++i) {
    const double q = 3.5 + 0.01 * i;  // 3.5 .. 7.5 mm
    InverseSample x;
    x.q_mm = {q, q, q, q};
    x.hv_kV = {0.5 * q, 0.5 * q, 0.5 * q, 0.5 * q};
    s.push_back(x);
  }
  const auto m = ActuatorInverseModel::fit(s, 0.3, 1.5);
  EXPECT_NEAR(m.voltage_kV(0, 5.0), 2.5, 0.1);
  for (double q = 0; q < 9; q += 0.05) EXPECT_LE(m.voltage_kV(1, q), m.voltage_kV(1, q + 0.05) + 1e-12);
  EXPECT_DOUBLE_EQ(m.voltage_kV(2, 0.0), 0.0);  // a 1.5 mm taper reaches 0 V 1.5 mm below the data
  // The default long taper is a co-contraction floor: 3.5 mm below the data the antagonist still
  // gets more than half its take-up voltage.
  const auto floor = ActuatorInverseModel::fit(s);
  EXPECT_GT(floor.voltage_kV(2, 0.0), 0.5 * floor.voltage_kV(2, 3.5));
  EXPECT_THROW(ActuatorInverseModel::fit({}), hasel::InvalidArgument);
}

}  // namespace
