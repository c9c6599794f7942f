#include <gtest/gtest.h>

#include <cerrno>
#include <cstring>

#include <thread>

#include "hasel/common/error.h"
#include "hasel/rig/realtime_runner.h"
#include "hasel/common/seqlock.h"
#include "hasel/safety/supervisor.h"
#include "support/fake_amplifiers.h"

namespace {
using namespace hasel;
using namespace std::chrono_literals;

rig::RealtimeConfig config(std::chrono::nanoseconds period) {
  rig::RealtimeConfig c;
  c.period = period;
  c.request_fifo = false;  // tests run unprivileged; the warning path is tested separately
  c.lock_memory = false;
  return c;
}

TEST(RealtimeRunner, TicksUntilStoppedAndKeepsItsHistograms) {
  std::atomic<int> n{0};
  rig::RealtimeRunner r([&](bool) { ++n; }, config(1ms));
  EXPECT_TRUE(r.start().empty());
  while (n.load() < 50) std::this_thread::sleep_for(1ms);
  r.stop();
  const int after_stop = n.load();
  std::this_thread::sleep_for(5ms);
  EXPECT_EQ(n.load(), after_stop);  // no tick after stop()
  EXPECT_EQ(r.ticks(), static_cast<std::uint64_t>(after_stop));
  EXPECT_EQ(r.wake_jitter().count(), r.ticks());
  EXPECT_EQ(r.compute_time().count(), r.ticks());
  EXPECT_LE(r.wake_jitter().quantile(0.5), r.wake_jitter().quantile(0.99));
}

/// Runs a runner whose 4th tick sleeps `slow` until `ticks` ticks have run; returns what each tick
/// was told (missed periods) and the runner's counters.
struct SlowTickRun {
  std::vector<std::uint32_t> missed;
  std::uint64_t overruns = 0, missed_periods = 0;
  std::chrono::nanoseconds longest_stall{0};
};
SlowTickRun run_with_one_slow_tick(std::chrono::nanoseconds period, std::chrono::nanoseconds slow, std::uint64_t ticks) {
  SlowTickRun out;
  std::mutex mu;
  int k = 0;
  rig::RealtimeRunner r(
      [&](std::uint32_t m) {
        {
          std::lock_guard<std::mutex> lock(mu);
          out.missed.push_back(m);
        }
        if (k++ == 3) std::this_thread::sleep_for(slow);
      },
      config(period));
  r.start();
  while (r.ticks() < ticks) std::this_thread::sleep_for(1ms);
  r.stop();
  out.overruns = r.overruns();
  out.missed_periods = r.missed_periods();
  out.longest_stall = r.longest_stall();
  std::lock_guard<std::mutex> lock(mu);
  return out;
}

TEST(RealtimeRunner, ATickLongerThanItsPeriodIsReportedMissedToTheNextTick) {
  const auto r = run_with_one_slow_tick(1ms, 3ms, 10);  // 3 periods of 1 ms
  ASSERT_GE(r.missed.size(), 6u);
  EXPECT_GE(r.missed[4], 1u);  // the tick after the slow one is told
  EXPECT_GE(r.overruns, 1u);
}

TEST(RealtimeRunner, AStallIsReportedAsTheNumberOfPeriodsItMissedNotAsOneLateTick) {
  // Regression (issue 11, item 12): a 400 ms whole-process stall reached the supervisor as one
  // late tick, which the budget rides out. A 60 ms stall at 5 ms finishes at least 55 ms past its
  // deadline, so at least 11 periods: a lower bound a busy host can only raise.
  const auto r = run_with_one_slow_tick(5ms, 60ms, 6);
  ASSERT_GE(r.missed.size(), 5u);
  EXPECT_GE(r.missed[4], 11u) << "a 60 ms stall at a 5 ms period was reported as " << r.missed[4] << " missed periods";
  EXPECT_GE(r.missed_periods, 11u);
  EXPECT_GE(r.longest_stall, 55ms);
}

TEST(RealtimeRunner, PacedByTheTickItNeverSleepsAndALongTickIsLateByWhatItRanOver) {
  // A hardware-clocked DAQ paces the loop: the tick's read blocks until the block is there (here a
  // sleep of one period stands in). Tick 4 also stalls 60 ms: 55 ms over its period, 11 periods.
  std::vector<std::uint32_t> missed;
  std::mutex mu;
  int k = 0;
  auto c = config(5ms);
  c.paced_by_tick = true;
  rig::RealtimeRunner r(
      [&](std::uint32_t m) {
        {
          std::lock_guard<std::mutex> lock(mu);
          missed.push_back(m);
        }
        std::this_thread::sleep_for(k++ == 3 ? 65ms : 5ms);
      },
      c);
  r.start();
  while (r.ticks() < 6) std::this_thread::sleep_for(1ms);
  r.stop();
  std::lock_guard<std::mutex> lock(mu);
  ASSERT_GE(missed.size(), 5u);
  EXPECT_GE(missed[4], 12u) << "a 65 ms tick at 5 ms was reported as " << missed[4] << " missed periods";
  EXPECT_EQ(r.wake_jitter().count(), 0u) << "no host-clock wake-ups when the tick paces";
}

TEST(RealtimeRunner, TimeScaleShortensTheWallPeriod) {
  auto c = config(5ms);
  c.time_scale = 10.0;
  rig::RealtimeRunner r([](std::uint32_t) {}, c);
  EXPECT_EQ(r.wall_period(), 500us);
}

TEST(RealtimeRunner, RejectsPeriodsAndScalesOutOfRange) {
  EXPECT_THROW(rig::RealtimeRunner([](bool) {}, config(100us)), InvalidArgument);
  auto c = config(5ms);
  c.time_scale = 0.5;
  EXPECT_THROW(rig::RealtimeRunner([](bool) {}, c), InvalidArgument);
}

// The privilege calls are injected: as root the real ones succeed, and a test of the refusal
// path that relied on them could not fail.
TEST(RealtimeRunner, WarnsAndCarriesOnWithoutRealtimePrivileges) {
  auto c = config(1ms);
  c.request_fifo = true;
  c.fifo_priority = 99;
  c.lock_memory = true;
  int asked_priority = -1;
  c.lock_memory_call = [] { return ENOMEM; };
  c.set_fifo_call = [&](int priority) {
    asked_priority = priority;
    return EPERM;
  };
  std::atomic<int> n{0};
  rig::RealtimeRunner r([&](bool) { ++n; }, c);
  const auto warnings = r.start();
  const auto t0 = std::chrono::steady_clock::now();
  while (n.load() < 5 && std::chrono::steady_clock::now() - t0 < 30s) std::this_thread::sleep_for(1ms);
  r.stop();
  EXPECT_GE(n.load(), 5) << "the loop did not carry on after the refused privileges";
  EXPECT_EQ(asked_priority, 99);
  ASSERT_EQ(warnings.size(), 2u);
  EXPECT_NE(warnings[0].find("mlockall failed (" + std::string(std::strerror(ENOMEM)) + ")"), std::string::npos) << warnings[0];
  EXPECT_NE(warnings[1].find("SCHED_FIFO refused (" + std::string(std::strerror(EPERM)) + ")"), std::string::npos) << warnings[1];
}

TEST(RealtimeRunner, NoWarningWhenThePrivilegesAreGranted) {
  auto c = config(1ms);
  c.lock_memory_call = [] { return 0; };
  c.set_fifo_call = [](int) { return 0; };
  std::atomic<int> n{0};
  rig::RealtimeRunner r([&](bool) { ++n; }, c);
  EXPECT_TRUE(r.start().empty());
  r.stop();
}

// Before the fix, a loop under --time-scale 200 took SCHED_FIFO 80 as root and ran flat out at
// 96 % of a core; two such daemons in CI starved a client's heartbeat past the dead-man.
TEST(RealtimeRunner, AFasterThanRealTimeLoopNeverAsksForSchedFifo) {
  auto c = config(1ms);
  c.time_scale = 200.0;
  c.request_fifo = true;
  c.lock_memory_call = [] { return 0; };
  int asked = 0;
  c.set_fifo_call = [&](int) {
    ++asked;
    return 0;
  };
  std::atomic<int> n{0};
  rig::RealtimeRunner r([&](bool) { ++n; }, c);
  EXPECT_TRUE(r.start().empty()) << "not asking is not a refusal: nothing to warn about";
  r.stop();
  EXPECT_EQ(asked, 0) << "a loop that never idles would hold its core against the host's other threads";
  EXPECT_FALSE(r.status().fifo_granted);
  EXPECT_TRUE(r.status().fifo_skipped_for_time_scale);
  EXPECT_NE(r.status().summary().find("SCHED_FIFO not asked for"), std::string::npos) << r.status().summary();
}

struct Payload {
  std::uint64_t seq;
  std::array<double, 40> values;
};

TEST(SeqlockSlot, ReadersNeverSeeATornValue) {
  SeqlockSlot<Payload> slot;
  Payload p{};
  EXPECT_FALSE(slot.read(p));
  std::atomic<bool> done{false};
  std::atomic<long> torn{0}, reads{0};
  std::uint64_t published = 0;
  // The writer goes on until the readers have read many values while it writes: on a busy host
  // the readers may not run at all during a fixed 200 000 writes (the test then asserted nothing
  // and failed on reads == 0). Bounded: at most 10^8 writes.
  std::thread writer([&] {
    Payload w{};
    for (std::uint64_t i = 1; i <= 100'000'000; ++i) {
      w.seq = i;
      w.values.fill(static_cast<double>(i));
      slot.publish(w);
      published = i;
      if (i >= 200000 && reads.load(std::memory_order_relaxed) >= 20000) break;
    }
    done = true;
  });
  auto reader = [&] {
    std::uint64_t last = 0;
    Payload r{};
    while (!done.load()) {
      std::uint64_t version = 0;
      if (!slot.read(r, &version)) continue;
      ++reads;
      for (double v : r.values)
        if (v != static_cast<double>(r.seq)) ++torn;
      if (r.seq < last || version != r.seq) ++torn;
      last = r.seq;
    }
  };
  std::thread r1(reader), r2(reader);
  writer.join();
  r1.join();
  r2.join();
  EXPECT_EQ(torn.load(), 0);
  EXPECT_GE(reads.load(), 20000) << "the readers read " << reads.load() << " values during " << published << " writes";
  ASSERT_TRUE(slot.read(p));
  EXPECT_EQ(p.seq, published);
}

// End to end with the supervisor: slow ticks in a row latch loop_deadline; a single one does not.

TEST(RealtimeRunner, ConsecutiveOverrunsLatchTheLoopDeadlineFault) {
  test_support::FakeAmplifiers amps;
  amps.keep_writes = false;
  safety::SupervisorConfig sc;
  sc.output.tick_s = 0.010;
  safety::Supervisor sup(amps, sc);
  std::uint64_t t = 0;
  std::atomic<int> slow_from{-1};
  rig::RealtimeRunner r(
      [&](std::uint32_t missed) {
        safety::TickInputs in;
        in.tick = t;
        in.tick_s = 0.010;
        in.first_sample = 1000 * t;
        in.num_samples = in.expected_samples = 1000;
        in.sensing_V = {3, 3, 3, 3};
        in.missed_periods = missed;
        sup.tick({1, 1, 1, 1}, in);
        if (t == 5) sup.arm(false, false);
        if (t == 20) sup.start_running();
        const int from = slow_from.load();
        if (from >= 0 && static_cast<int>(t) >= from && static_cast<int>(t) < from + 4) std::this_thread::sleep_for(40ms);
        ++t;
      },
      config(10ms));  // long enough that a loaded CI machine does not miss three in a row by itself
  r.start();
  while (r.ticks() < 25) std::this_thread::sleep_for(1ms);
  EXPECT_EQ(sup.state(), safety::SupervisorState::kRunning);
  slow_from = static_cast<int>(r.ticks()) + 2;
  while (sup.state() == safety::SupervisorState::kRunning && r.ticks() < 60) std::this_thread::sleep_for(1ms);
  r.stop();
  EXPECT_EQ(sup.latched().code, safety::FaultCode::kLoopDeadline);
}

}  // namespace

namespace {
TEST(RealtimeRunner, ReportsWhatTheHostGrantedAndPinsTheLoopWhenAsked) {
  auto c = config(1ms);
  c.cpu = 0;  // every host has a CPU 0
  c.request_fifo = true;
  c.lock_memory = true;
  rig::RealtimeRunner r([](std::uint32_t) {}, c);
  const auto warnings = r.start();
  r.stop();
  const auto& s = r.status();
  EXPECT_TRUE(s.pinned) << s.summary();
  EXPECT_EQ(s.affinity, "0") << s.summary();
  // Each privilege refused is a warning; each granted is not.
  EXPECT_EQ(warnings.size(), static_cast<std::size_t>((s.fifo_granted ? 0 : 1) + (s.mlock_granted ? 0 : 1)))
      << s.summary();
  EXPECT_NE(s.summary().find(s.preempt_rt ? "kernel PREEMPT_RT" : "not PREEMPT_RT"), std::string::npos) << s.summary();
}

TEST(RealtimeRunner, RejectsACpuNumberOutOfRange) {
  auto c = config(5ms);
  c.cpu = -2;
  EXPECT_THROW(rig::RealtimeRunner([](bool) {}, c), InvalidArgument);
}
}  // namespace
