// Graded timing (issue 11, item 12): a late tick holds its outputs and is counted; the fault comes
// from a budget (late ticks in a row, late ticks within a window) that a profile states; the
// independent watchdog keeps the hard freeze bound, and a trip while Disarmed at 0 V is counted,
// not latched. Supervisor-level, tick by tick; the one real thread (the watchdog) is waited on
// with a bounded wait for its condition, never timed.
#include <gtest/gtest.h>

#include <chrono>
#include <thread>

#include "hasel/common/error.h"
#include "hasel/rig/rig_config.h"
#include "hasel/safety/supervisor.h"
#include "hasel/safety/watchdog.h"
#include "support/supervisor_rig.h"

namespace {
using namespace hasel;
using safety::FaultCode;
using safety::SupervisorState;
using safety::TimingProfile;

safety::SupervisorConfig config(TimingProfile p) {
  auto c = test_support::supervisor_config(5.5, 1000.0);
  safety::apply_timing_profile(c.thresholds, p);
  return c;
}

struct Rig : test_support::SupervisorRig {
  explicit Rig(TimingProfile p, safety::Watchdog* wd = nullptr) : SupervisorRig(config(p), wd) {}
  safety::TickInputs in(std::uint32_t late = 0) const {
    auto i = healthy();
    i.missed_periods = late;
    return i;
  }
  void tick(const PerChannel& req, std::uint32_t late = 0) { SupervisorRig::tick(req, in(late)); }
  void run() {
    ASSERT_TRUE(arm_and_run());
    for (int k = 0; k < 20; ++k) tick({2, 2, 2, 2});
  }
};

TEST(TimingBudget, ALateTickHoldsItsOutputsAndIsCounted) {
  Rig r(TimingProfile::kStandard);
  r.run();
  ASSERT_DOUBLE_EQ(r.sup.commanded_kV()[0], 2.0);
  r.tick({4, 4, 4, 4}, 1);
  EXPECT_DOUBLE_EQ(r.sup.commanded_kV()[0], 2.0) << "a late tick moved the outputs";
  EXPECT_EQ(r.sup.timing_counters().late_ticks, 1u);
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  r.tick({4, 4, 4, 4});
  EXPECT_GT(r.sup.commanded_kV()[0], 2.0);  // on time again: the request goes through
}

TEST(TimingBudget, StandardProfileRidesOutAThirtyMillisecondStallAndFaultsAtTen) {
  Rig r(TimingProfile::kStandard);
  r.run();
  for (int k = 0; k < 6; ++k) r.tick({2, 2, 2, 2}, 1);  // 6 late ticks in a row: a 30 ms stall
  r.tick({2, 2, 2, 2});
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning) << to_string(r.sup.latched().code);
  for (int k = 0; k < 10; ++k) r.tick({2, 2, 2, 2}, 1);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kLoopDeadline);
}

TEST(TimingBudget, StrictProfileFaultsAtThreeInARow) {
  Rig r(TimingProfile::kStrict);
  r.run();
  for (int k = 0; k < 2; ++k) r.tick({2, 2, 2, 2}, 1);
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning);
  r.tick({2, 2, 2, 2}, 1);
  EXPECT_EQ(r.sup.latched().code, FaultCode::kLoopDeadline);
}

TEST(TimingBudget, IsolatedLateTicksFaultOnceTheWindowsBudgetIsSpent) {
  // Never two in a row, so the in-a-row count never trips; strict allows 10 within 1 s.
  Rig r(TimingProfile::kStrict);
  r.run();
  int late = 0;
  for (int k = 0; k < 40 && r.sup.state() == SupervisorState::kRunning; ++k) {
    const std::uint32_t l = k % 2 == 0 ? 1 : 0;
    late += static_cast<int>(l);
    r.tick({2, 2, 2, 2}, l);
  }
  EXPECT_EQ(r.sup.latched().code, FaultCode::kLoopDeadline);
  EXPECT_EQ(late, 10);
  // Spread out (one late tick every 0.2 s) the same number never faults.
  Rig q(TimingProfile::kStrict);
  q.run();
  for (int k = 0; k < 2000; ++k) q.tick({2, 2, 2, 2}, k % 40 == 0 ? 1 : 0);
  EXPECT_EQ(q.sup.state(), SupervisorState::kRunning) << to_string(q.sup.latched().code);
  EXPECT_EQ(q.sup.timing_counters().late_ticks, 50u);
}

TEST(TimingBudget, OneLongStallWithHvOnFaultsByItsLengthWhateverTheProfile) {
  // Regression (issue 11, item 12): a 400 ms stall (80 periods) came in as one late tick and the
  // budget rode it out. Its length is what it left HV unsupervised, so it spends the budget.
  for (const auto p : {TimingProfile::kStandard, TimingProfile::kStrict}) {
    Rig r(p);
    r.run();
    r.tick({2, 2, 2, 2}, 80);
    EXPECT_EQ(r.sup.latched().code, FaultCode::kLoopDeadline) << to_string(p) << ": state " << to_string(r.sup.state());
    EXPECT_EQ(r.sup.latched().value, 80.0);
    EXPECT_EQ(r.sup.timing_counters().late_ticks, 1u);
    EXPECT_EQ(r.sup.timing_counters().missed_periods, 80u);
    EXPECT_EQ(r.sup.timing_counters().longest_stall_periods, 80u);
  }
  // A stall just inside the standard budget (9 periods, 45 ms) is held and counted.
  Rig r(TimingProfile::kStandard);
  r.run();
  r.tick({2, 2, 2, 2}, 9);
  r.tick({2, 2, 2, 2});
  EXPECT_EQ(r.sup.state(), SupervisorState::kRunning) << to_string(r.sup.latched().code);
  // Disarmed at 0 V the same stall puts nothing at risk: counted, never latched.
  Rig d(TimingProfile::kStrict);
  d.tick({}, 400);
  EXPECT_EQ(d.sup.state(), SupervisorState::kDisarmed);
  EXPECT_EQ(d.sup.timing_counters().missed_periods, 400u);
}

void wait_tripped(const safety::Watchdog& wd) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (!wd.tripped() && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  ASSERT_TRUE(wd.tripped()) << "the watchdog never tripped on a stale heartbeat";
}

TEST(TimingBudget, AWatchdogTripWhileDisarmedAtRestIsCountedNotLatched) {
  test_support::FakeAmplifiers amps;
  safety::Watchdog wd(amps, std::chrono::milliseconds(20));
  safety::Supervisor sup(amps, config(TimingProfile::kStandard), &wd);
  wd.start();
  wait_tripped(wd);  // no heartbeats: an idle, stalled loop
  EXPECT_TRUE(amps.emergency);  // the watchdog still zeroes first
  safety::TickInputs in;
  in.num_samples = in.expected_samples = 1000;
  in.sensing_V = {3, 3, 3, 3};
  sup.tick({}, in);
  EXPECT_EQ(sup.state(), SupervisorState::kDisarmed) << "latched " << to_string(sup.latched().code);
  EXPECT_EQ(sup.timing_counters().watchdog_trips_at_rest, 1u);
  EXPECT_FALSE(wd.tripped());
  EXPECT_FALSE(amps.emergency);
  EXPECT_TRUE(sup.arm(false, false).ok);
  wd.stop();
}

TEST(TimingBudget, AWatchdogTripWithHvAllowedStillLatches) {
  test_support::FakeAmplifiers amps;
  safety::Watchdog wd(amps, std::chrono::milliseconds(20));
  Rig r(TimingProfile::kStandard, &wd);
  r.run();
  wd.start();
  wait_tripped(wd);
  r.tick({2, 2, 2, 2});
  EXPECT_EQ(r.sup.latched().code, FaultCode::kWatchdog);
  EXPECT_TRUE(amps.emergency);                    // the watchdog's own path
  EXPECT_EQ(r.sup.commanded_kV(), PerChannel{});  // and the supervisor drops at once
  wd.stop();
}

// Regression (issue 12, an outside test on the fake rig): a loop stall while the rig was already
// latched for another cause tripped the watchdog, and nothing rearmed it: every reset after was
// refused ("the watchdog is still tripped") for as long as shoulderd ran. The reset runs on the
// loop, so the loop is alive again; latched, the outputs are at 0 V and Disarmed keeps them there.
TEST(TimingBudget, AWatchdogTripWhileLatchedForAnotherCauseNeverBlocksTheReset) {
  for (const bool by_estop : {true, false}) {
    SCOPED_TRACE(by_estop ? "latched by an e-stop" : "latched by a DAQ error");
    test_support::FakeAmplifiers amps;
    safety::Watchdog wd(amps, std::chrono::milliseconds(20));
    safety::Supervisor sup(amps, config(TimingProfile::kStandard), &wd);
    std::uint64_t t = 0;
    const auto tick = [&](const PerChannel& req, drivers::DaqStatus daq = drivers::DaqStatus::kOk) {
      auto in = test_support::healthy_inputs(t++);
      in.daq = daq;
      sup.tick(req, in);
      wd.heartbeat();
    };
    ASSERT_TRUE(sup.arm(false, false).ok);
    while (sup.state() == SupervisorState::kArming) tick({});
    ASSERT_TRUE(sup.start_running().ok);
    for (int k = 0; k < 20; ++k) tick({2, 2, 2, 2});
    if (by_estop) {
      sup.estop();
      tick({2, 2, 2, 2});
    } else {
      for (int k = 0; k < 20 && sup.state() == SupervisorState::kRunning; ++k) tick({2, 2, 2, 2}, drivers::DaqStatus::kError);
    }
    ASSERT_TRUE(sup.state() == SupervisorState::kFault || sup.state() == SupervisorState::kEStopped)
        << to_string(sup.state());
    for (int k = 0; k < 400 && sup.commanded_kV() != PerChannel{}; ++k) tick({});  // a ramp's response ends at 0 V
    ASSERT_EQ(sup.commanded_kV(), PerChannel{});
    wd.start();
    wait_tripped(wd);  // the loop stalls while latched: no heartbeat
    tick({});          // and comes back
    const auto r = sup.reset("cause cleared");
    EXPECT_TRUE(r.ok) << r.message();
    EXPECT_EQ(sup.state(), SupervisorState::kDisarmed);
    EXPECT_FALSE(wd.tripped());
    EXPECT_FALSE(amps.emergency);
    tick({});
    EXPECT_TRUE(sup.arm(false, false).ok) << "latched " << to_string(sup.latched().code);
    wd.stop();
  }
}

TEST(TimingBudget, ProfilesComeFromTheRigConfigAndStandardIsTheDefault) {
  const auto def = rig::parse_rig_config("rig: {l_m_mm: 100}");
  EXPECT_EQ(def.timing_profile, TimingProfile::kStandard);
  EXPECT_DOUBLE_EQ(def.thresholds.watchdog_stale_s, 0.050);
  EXPECT_EQ(def.thresholds.deadline_misses_to_fault, 10);
  const auto strict = rig::parse_rig_config("safety: {timing_profile: strict}");
  EXPECT_DOUBLE_EQ(strict.thresholds.watchdog_stale_s, 0.020);
  EXPECT_EQ(strict.thresholds.deadline_misses_to_fault, 3);
  const auto over = rig::parse_rig_config("safety: {timing_profile: strict, thresholds: {watchdog_stale_s: 0.03}}");
  EXPECT_DOUBLE_EQ(over.thresholds.watchdog_stale_s, 0.03);
  try {
    rig::parse_rig_config("safety: {timing_profile: fast}");
    ADD_FAILURE() << "an unknown profile was accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("safety.timing_profile"), std::string::npos) << e.what();
  }
  test_support::FakeAmplifiers amps;
  auto bad = config(TimingProfile::kStandard);
  bad.thresholds.deadline_misses_in_window = 0;
  EXPECT_THROW(safety::Supervisor(amps, bad), InvalidArgument);
}

}  // namespace
