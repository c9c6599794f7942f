// A randomized property test of the supervisor (issue 3): arbitrary requests (NaN, +-inf, huge,
// negative, alternating) and random state commands and input faults for 10^6 ticks, seeded. The
// invariants hold on every tick.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "hasel/common/rng.h"
#include "hasel/safety/supervisor.h"
#include "support/fake_amplifiers.h"

namespace {
using namespace hasel;
using safety::SupervisorState;


double random_request(Rng& rng, std::uint64_t tick) {
  switch (rng.next() % 10) {
    case 0: return std::numeric_limits<double>::quiet_NaN();
    case 1: return rng.uniform() < 0.5 ? INFINITY : -INFINITY;
    case 2: return 1e300 * (rng.uniform() - 0.5);
    case 3: return -10.0 * rng.uniform();
    case 4: return (tick % 2) ? 5.5 : 0.0;  // alternating full scale
    default: return 6.0 * rng.uniform();
  }
}

TEST(SupervisorProperty, InvariantsHoldForAMillionRandomTicks) {
  test_support::FakeAmplifiers amps;
  amps.keep_writes = false;  // a million of them
  safety::SupervisorConfig cfg;
  cfg.output.tick_s = 0.005;
  const std::array<double, 4> limit = {5.5, 4.0, 5.0, 2.5}, slew = {100, 50, 20, 200};
  for (std::size_t c = 0; c < 4; ++c) cfg.output.channel[c] = {limit[c], slew[c]};
  cfg.discharge_rate_kV_per_s = 20.0;
  safety::Supervisor sup(amps, cfg);
  Rng rng(20261213);
  PerChannel prev{};
  std::array<std::size_t, 7> time_in_state{};
  std::size_t faults = 0, estops = 0;
  for (std::uint64_t t = 0; t < 1'000'000; ++t) {
    // Random commands, at a few a second on average.
    const auto r = rng.next() % 1000;
    if (r == 0) sup.arm(false, false);
    else if (r == 1) sup.start_running();
    else if (r == 2) sup.stop();
    else if (r == 3) sup.disarm();
    else if (r == 4 && rng.uniform() < 0.2) { sup.estop(); ++estops; }
    else if (r == 5) sup.deadman_expired();
    else if (r < 15) sup.reset("property test");
    else if (r == 15) sup.set_limits(rng.next() % 4, {10.0 * rng.uniform(), 300.0 * rng.uniform()});  // may be refused
    else if (r < 60) sup.arm(false, false);  // arm often so that HV actually flows
    else if (r < 120) sup.start_running();

    safety::TickInputs in;
    in.tick = t;
    in.first_sample = 1000 * t;
    in.num_samples = in.expected_samples = 1000;
    in.sensing_V = {3, 3, 3, 3};
    if (rng.next() % 5000 == 0) in.daq = drivers::DaqStatus::kTimeout;
    if (rng.next() % 20000 == 0) in.amplifier_fault[rng.next() % 4] = true;
    PerChannel req{};
    for (double& x : req) x = random_request(rng, t);
    // Mostly plausible requests (so HV flows and the slew and clamp paths run), junk on 1 tick in 100.
    if (rng.next() % 100 != 0) req = {6.0 * rng.uniform(), 6.0 * rng.uniform(), 6.0 * rng.uniform(), 6.0 * rng.uniform()};

    const SupervisorState before = sup.state();
    sup.tick(req, in);
    const auto& cmd = sup.commanded_kV();
    const auto st = sup.state();
    ++time_in_state[static_cast<std::size_t>(st)];
    if (st == SupervisorState::kFault && before != SupervisorState::kFault) ++faults;
    for (std::size_t c = 0; c < 4; ++c) {
      const double lim = sup.output().config().channel[c].limit_kV;
      const double rise = sup.output().config().channel[c].slew_kV_per_s * cfg.output.tick_s;
      ASSERT_TRUE(std::isfinite(cmd[c])) << "tick " << t;
      ASSERT_GE(cmd[c], 0.0) << "tick " << t;
      ASSERT_LE(cmd[c], std::min(lim, safety::kHardCeiling_kV) + 1e-12) << "tick " << t;
      ASSERT_LE(cmd[c] - prev[c], rise + 1e-9) << "tick " << t << " channel " << c;
      // The amplifier input agrees with the commanded kV through the channel's gain.
      ASSERT_NEAR(amps.last[c] * amps.info(static_cast<Channel>(c)).gain_V_per_V * 1e-3, cmd[c], 1e-9);
      if (st == SupervisorState::kDisarmed || st == SupervisorState::kArming || st == SupervisorState::kEStopped) {
        ASSERT_EQ(cmd[c], 0.0) << "tick " << t << " state " << safety::to_string(st);
      }
      if (st == SupervisorState::kFault || st == SupervisorState::kStopping) {
        ASSERT_LE(cmd[c], prev[c] + 1e-12) << "tick " << t;  // only ever down
      }
    }
    prev = cmd;
  }
  // The run really visited the states it claims to check.
  EXPECT_GT(time_in_state[static_cast<std::size_t>(SupervisorState::kRunning)], 10000u);
  EXPECT_GT(time_in_state[static_cast<std::size_t>(SupervisorState::kFault)], 10000u);
  EXPECT_GT(time_in_state[static_cast<std::size_t>(SupervisorState::kStopping)], 1000u);
  EXPECT_GT(faults, 100u);
  EXPECT_GT(estops, 10u);
  EXPECT_GE(amps.write_count, 1'000'001);  // at least one write per tick, plus the zero at construction
}

}  // namespace
