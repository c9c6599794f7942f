// The tick never allocates (docs/SAFETY.md, "the tick"): every global operator new in this
// binary is counted while a flag is set on the ticking thread, around the rig loop's tick (the
// simulated DAQ and plant, the lock-in front end, the estimator, the controller, the supervisor
// and the amplifier writes) in the steady state of a run, and in a fault and its ramp-down.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <functional>
#include <new>

#include "hasel/control/setpoint_follower.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/experiments/protocol.h"

namespace {
thread_local bool g_counting = false;
std::atomic<long> g_allocations{0};

void* counted(std::size_t n) {
  if (g_counting) g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
void* counted_aligned(std::size_t n, std::align_val_t a) {
  if (g_counting) g_allocations.fetch_add(1, std::memory_order_relaxed);
  const auto al = static_cast<std::size_t>(a);
  if (void* p = std::aligned_alloc(al, (n + al - 1) / al * al)) return p;
  throw std::bad_alloc();
}
}  // namespace

void* operator new(std::size_t n) { return counted(n); }
void* operator new[](std::size_t n) { return counted(n); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  try { return counted(n); } catch (...) { return nullptr; }
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  try { return counted(n); } catch (...) { return nullptr; }
}
void* operator new(std::size_t n, std::align_val_t a) { return counted_aligned(n, a); }
void* operator new[](std::size_t n, std::align_val_t a) { return counted_aligned(n, a); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace {
using namespace hasel;
using safety::SupervisorState;

struct Counting {
  Counting() {
    g_allocations = 0;
    g_counting = true;
  }
  ~Counting() { g_counting = false; }
  long count() const { return g_allocations.load(); }
};

TEST(TickAllocation, TheCounterSeesAnAllocation) {
  Counting c;
  auto* p = new int(3);
  const long n = c.count();
  delete p;
  EXPECT_EQ(n, 1);  // the test below would be empty if the override were not in effect
}

/// Runs a calibrated rig on a self-sensing lemniscate (or `live`, with `before_tick(k)` called
/// before each counted tick) and counts the allocations of its ticks.
void expect_no_tick_allocates(const experiments::ProtocolConfig& cfg, bool expect_tracking,
                              const control::Trajectory* live = nullptr, const std::function<void(int)>& before_tick = {}) {
  const auto cal = experiments::run_calibration(cfg);
  auto params = cfg.rig;
  params.run_stream = 901;
  drivers::sim::SimRig rig(params);
  safety::Supervisor supervisor(rig.amplifiers(), cfg.supervisor, nullptr);
  supervisor.set_sensing_expectation(&cal.expectation);
  rig::RigLoop loop(rig.daq(), rig.mocap(), rig.amplifiers(), supervisor, cfg.loop);
  estimation::LockInFrontEnd fe(cfg.lockin, cfg.rig.sensing.sample_rate_Hz, cfg.loop.tick_s, rig.daq().block_size());
  control::FfPiController ctl(cal.inverse, cfg.ff_pi, {5.5, 5.5, 5.5, 5.5}, cfg.loop.tick_s);
  auto traj = control::make_lemniscate(cfg.loop.l_m_mm, {});
  loop.set_front_end(&fe);
  loop.set_estimator(&cal.lockin_model);
  loop.set_feedback(rig::Feedback::kSelfSensing);
  loop.set_controller(&ctl);
  loop.set_trajectory(live != nullptr ? live : traj.get());
  rig::TickRecord rec;
  ASSERT_TRUE(supervisor.arm(true, true).ok);
  for (int k = 0; k < 1000 && supervisor.state() == SupervisorState::kArming; ++k) loop.tick(rec);
  ASSERT_EQ(supervisor.state(), SupervisorState::kArmed);
  ASSERT_TRUE(supervisor.start_running().ok);
  for (int k = 0; k < 400; ++k) loop.tick(rec);  // warm-up: 2 s of rig time
  ASSERT_EQ(supervisor.state(), SupervisorState::kRunning) << safety::to_string(supervisor.latched().code);
  ASSERT_EQ(fe.tracking(), expect_tracking) << "the front end did not run the path under test";
  long steady = 0;
  {
    Counting c;
    for (int k = 0; k < 4000; ++k) {  // 20 s of a lemniscate (or the live run) on self-sensing feedback
      if (before_tick) before_tick(k);
      loop.tick(rec);
    }
    steady = c.count();
  }
  EXPECT_EQ(supervisor.state(), SupervisorState::kRunning) << safety::to_string(supervisor.latched().code);
  EXPECT_EQ(steady, 0) << steady << " allocations in 4000 ticks of Running";
  // A fault latched in the tick, and the ramp-down after it, allocate nothing either.
  long fault = 0;
  {
    Counting c;
    supervisor.estop();
    for (int k = 0; k < 400; ++k) loop.tick(rec);
    fault = c.count();
  }
  EXPECT_EQ(supervisor.state(), SupervisorState::kEStopped);
  EXPECT_EQ(fault, 0) << fault << " allocations while the e-stop latched and the outputs went to 0";
}

TEST(TickAllocation, SteadyStateTicksAllocateNothing) {
  expect_no_tick_allocates(experiments::default_protocol_config(1), false);
}

// A teleop session (issue 14): the loop reads the mailbox, steps the jerk-limited filter, holds
// on a stall and resumes, all in the tick. The setpoints go in between ticks, as gRPC's thread
// would put them.
TEST(TickAllocation, ATeleopSessionsTicksAllocateNothing) {
  const auto cfg = experiments::default_protocol_config(1);
  auto box = std::make_shared<control::SetpointMailbox>();
  const control::LiveTrajectory live(cfg.loop.l_m_mm, cfg.loop.tick_s, {}, {0.0, 0.0}, 3600.0, 0.25, box);
  expect_no_tick_allocates(cfg, false, &live, [&](int k) {
    // A circle of 15 deg for 10 s at 50 setpoints a second, then silence (a hold), then one more.
    if (k < 2000 && k % 4 == 0)
      box->put(0.26 * std::sin(k * 0.005), 0.26 * std::cos(k * 0.005) - 0.26, std::chrono::steady_clock::now());
    if (k == 3500) box->put(0.0, 0.0, std::chrono::steady_clock::now());
  });
  EXPECT_GE(box->used.load(), 500u) << "the loop did not follow the setpoints";
}

// The paper's rig: no excitation reference, the generator 0.5 % off and drifting, the lock-in
// tracking the carrier and referring its amplitudes to 2 kHz (issue 12, section 3).
TEST(TickAllocation, TrackingTheCarrierAllocatesNothing) {
  auto cfg = experiments::default_protocol_config(1);
  cfg.rig.sensing.excitation_reference_sampled = false;
  cfg.rig.sensing.generator_detune_fraction = 0.005;
  cfg.rig.sensing.generator_drift_fraction = 0.002;
  cfg.rig.sensing.generator_drift_period_s = 30.0;
  cfg.lockin.refer_to_frequency_Hz = cfg.rig.sensing.excitation_frequency_Hz;
  expect_no_tick_allocates(cfg, true);
}

}  // namespace
