// Issue 11, items 1-3: what a trajectory can make the loop do. Whatever reference a trajectory
// produces (validated or not), the reference the controller gets stays within the motion limits,
// and so the arm does not move faster than the limits allow (the loop in virtual time, on the
// simulated rig, closed on mocap).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "hasel/control/controller.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/experiments/protocol.h"
#include "hasel/rig/rig_loop.h"

namespace {
using namespace hasel;
using safety::SupervisorState;

const experiments::CalibrationResult& calibration() {
  static const auto cal = experiments::run_calibration(experiments::default_protocol_config(1));
  return cal;
}

struct Loop {
  explicit Loop(bool start_running = true, control::FfPiGains gains = experiments::default_protocol_config(1).ff_pi)
      : cfg(experiments::default_protocol_config(1)),
        rig([&] { auto p = cfg.rig; p.run_stream = 910; return p; }()),
        supervisor(rig.amplifiers(), cfg.supervisor),
        loop(rig.daq(), rig.mocap(), rig.amplifiers(), supervisor, cfg.loop),
        fe({}, cfg.rig.sensing.sample_rate_Hz, cfg.loop.tick_s, rig.daq().block_size()),
        ctl(calibration().inverse, gains, {5.5, 5.5, 5.5, 5.5}, cfg.loop.tick_s),
        hold(control::make_hold(cfg.loop.l_m_mm, 0, 0, 3599.0)) {
    supervisor.set_sensing_expectation(&calibration().expectation);
    loop.set_front_end(&fe);
    loop.set_estimator(&calibration().lockin_model);
    loop.set_feedback(rig::Feedback::kMocap);
    loop.set_controller(&ctl);
    loop.set_trajectory(hold.get());
    EXPECT_TRUE(supervisor.arm(false, true).ok);
    while (supervisor.state() == SupervisorState::kArming) loop.tick(rec);
    if (!start_running) return;
    for (int k = 0; k < 200; ++k) loop.tick(rec);  // 1 s holding the rest pose
    EXPECT_EQ(supervisor.state(), SupervisorState::kArmed) << safety::to_string(supervisor.latched().code);
    EXPECT_TRUE(supervisor.start_running().ok);
  }
  /// Runs `traj` (not validated) for `seconds`; returns the worst reference speed and acceleration
  /// per tick, and the arm's worst speed over 50 ms (its true pose, from the plant).
  struct Worst {
    double ref_speed = 0, ref_accel = 0, arm_speed = 0;
  };
  Worst run(const control::Trajectory& traj, double seconds) {
    loop.set_trajectory(&traj);
    Worst w;
    const double dt = cfg.loop.tick_s;
    Eigen::Vector3d prev = rec.p_ref_mm, prev_v = Eigen::Vector3d::Zero();
    std::vector<Eigen::Vector3d> arm;
    const int n = static_cast<int>(seconds / dt);
    for (int k = 0; k < n; ++k) {
      loop.tick(rec);
      const Eigen::Vector3d v = (rec.p_ref_mm - prev) / dt;
      w.ref_speed = std::max(w.ref_speed, v.norm());
      if (k > 0) w.ref_accel = std::max(w.ref_accel, (v - prev_v).norm() / dt);
      prev = rec.p_ref_mm;
      prev_v = v;
      arm.push_back(tip_position_mm(rig.truth().R_RL, cfg.loop.l_m_mm));
      if (arm.size() > 10) w.arm_speed = std::max(w.arm_speed, (arm.back() - arm[arm.size() - 11]).norm() / (10 * dt));
    }
    return w;
  }
  experiments::ProtocolConfig cfg;
  drivers::sim::SimRig rig;
  safety::Supervisor supervisor;
  rig::RigLoop loop;
  estimation::LockInFrontEnd fe;
  control::FfPiController ctl;
  std::unique_ptr<control::Trajectory> hold;
  rig::TickRecord rec;
};

TEST(MotionEnvelope, AnUnvalidatedFastCircleCannotDriveTheReferenceOrTheArmPastTheLimits) {
  // Issue 11 item 2: circle{period_s 0.01, radius_mm 20} (7 845 mm/s at the loop's rate).
  Loop s;
  const auto circle = control::make_circle(s.cfg.loop.l_m_mm, {0.01, 20.0, 0.0, 0.0});
  struct Repeating final : control::Trajectory {  // the circle over and over for 3 s
    explicit Repeating(const control::Trajectory& c) : c_(c) {}
    double duration_s() const override { return 3.0; }
    control::TrajectoryPoint sample(double t) const override { return c_.sample(std::fmod(t, c_.duration_s())); }
    std::string name() const override { return "repeating"; }
    const control::Trajectory& c_;
  } fast(*circle);
  const auto w = s.run(fast, 3.0);
  const auto& lim = s.cfg.loop.reference_limits;
  EXPECT_LE(w.ref_speed, lim.max_speed_mm_per_s * 1.001) << "mm/s of the reference the controller got";
  EXPECT_LE(w.ref_accel, lim.max_accel_mm_per_s2 * 1.02) << "mm/s^2 of the reference the controller got";
  // The arm follows a reference that moves at most 100 mm/s; it may not move much faster.
  EXPECT_LE(w.arm_speed, 1.5 * lim.max_speed_mm_per_s) << "mm/s of the arm over 50 ms";
  EXPECT_GT(s.loop.reference_limited_ticks(), 100u) << "the limiter acted";
}

TEST(MotionEnvelope, AReferenceThatJumpsIsReachedAtTheLimitsNotAsAStep) {
  // Items 1 and 2: a hold far from where the arm is (as the last run's end was, on arming).
  Loop s;
  const auto far = control::make_hold(s.cfg.loop.l_m_mm, 0.0, 0.6, 5.0);
  const auto w = s.run(*far, 5.0);
  const auto& lim = s.cfg.loop.reference_limits;
  EXPECT_LE(w.ref_speed, lim.max_speed_mm_per_s * 1.001);
  EXPECT_LE(w.ref_accel, lim.max_accel_mm_per_s2 * 1.02);
  EXPECT_LE(w.arm_speed, 1.5 * lim.max_speed_mm_per_s);
  // It gets there all the same.
  EXPECT_LT((s.rec.p_ref_mm - far->sample(0).p_mm).norm(), 1e-6);
  EXPECT_EQ(s.supervisor.state(), SupervisorState::kRunning) << safety::to_string(s.supervisor.latched().code);
}

TEST(MotionEnvelope, AControllerThatCannotHoldWhileArmedLatchesAFault) {
  // Found by an outside test: gains inside the configurable range (ki 200 kV/(mm s)) put the arm
  // into a bang-bang swing to 81 deg while Armed, with no run, and nothing latched (the tracking
  // checks ran only while Running). Armed holds with the same controller; it is judged the same.
  auto gains = experiments::default_protocol_config(1).ff_pi;
  gains.ki_kV_per_mm_s = 200.0;
  Loop s(false, gains);
  const double l_m = s.cfg.loop.l_m_mm;
  double worst_deg = 0;
  int k = 0;
  for (; k < 2000 && s.supervisor.state() == SupervisorState::kArmed; ++k) {
    s.loop.tick(s.rec);
    const Eigen::Vector3d p = tip_position_mm(s.rig.truth().R_RL, l_m);
    worst_deg = std::max(worst_deg, std::acos(std::clamp(-p.z() / p.norm(), -1.0, 1.0)) * 180.0 / M_PI);
  }
  ASSERT_EQ(s.supervisor.state(), SupervisorState::kFault) << "still armed after 10 s; the arm reached " << worst_deg << " deg";
  const auto code = s.supervisor.latched().code;
  EXPECT_TRUE(code == safety::FaultCode::kOscillation || code == safety::FaultCode::kSaturation ||
              code == safety::FaultCode::kTrackingError || code == safety::FaultCode::kWorkspace)
      << safety::to_string(code);
  EXPECT_LT(k * s.cfg.loop.tick_s, 2.0) << "s until it latched";
  // The workspace check (measured pose beyond 50 deg) cuts HV on the first swing out; the arm's
  // momentum carries it somewhat further before it falls back.
  EXPECT_LT(worst_deg, 65.0) << "the arm swung this far before the fault";
  std::printf("ki 200 while Armed: %s after %.3f s, the arm at most %.1f deg from rest\n",
              safety::to_string(code).data(), k * s.cfg.loop.tick_s, worst_deg);
}

}  // namespace
