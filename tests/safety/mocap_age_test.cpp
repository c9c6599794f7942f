// The mocap age while the DAQ fails (issue 12, an outside test): a tick without a block must not
// stop the mocap's clock. Before, the age was measured to the end of the last good block, so after
// a DAQ error the last frame stayed "fresh" for ever and StreamState showed mocap_valid with a
// frozen pose until a reset.
#include <gtest/gtest.h>

#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/rig/rig_loop.h"
#include "hasel/safety/supervisor.h"
#include "support/supervisor_rig.h"

namespace {
using namespace hasel;

/// The simulated rig's DAQ, until a test makes every read fail (an overflow, a removed device).
class FailingDaq final : public drivers::SensingDaq {
 public:
  explicit FailingDaq(drivers::SensingDaq& d) : inner_(d) {}
  double sample_rate_Hz() const override { return inner_.sample_rate_Hz(); }
  std::size_t block_size() const override { return inner_.block_size(); }
  drivers::DaqStatus read_block(drivers::SensingBlock& out) override {
    return failing ? drivers::DaqStatus::kError : inner_.read_block(out);
  }
  bool failing = false;

 private:
  drivers::SensingDaq& inner_;
};

/// The rig's cameras, until a test freezes them at the last frame (the QTM still answers, with
/// the same frame: what the fake DAQmx library's cameras do while its plant stands still).
class FreezingMocap final : public drivers::MotionCapture {
 public:
  explicit FreezingMocap(drivers::MotionCapture& m) : inner_(m) {}
  double rate_Hz() const override { return inner_.rate_Hz(); }
  bool latest(drivers::MocapFrame& out) override {
    if (!frozen) have_ = inner_.latest(last_) || have_;
    out = last_;
    return have_;
  }
  bool frozen = false;

 private:
  drivers::MotionCapture& inner_;
  drivers::MocapFrame last_;
  bool have_ = false;
};

TEST(MocapAge, KeepsGrowingWhileTheDaqFails) {
  drivers::sim::SimBackend b(drivers::sim::SimRigParams::paper_defaults());
  ASSERT_TRUE(b.activate());
  FailingDaq daq(b.daq());
  FreezingMocap mocap(b.mocap());
  safety::Supervisor sup(b.amplifiers(), test_support::supervisor_config());
  rig::RigLoopConfig cfg;
  rig::RigLoop loop(daq, mocap, b.amplifiers(), sup, cfg);
  rig::TickRecord rec;
  for (int k = 0; k < 100; ++k) loop.tick(rec);
  ASSERT_TRUE(rec.mocap_valid) << "no mocap before the failure: the test shows nothing";
  daq.failing = true;
  mocap.frozen = true;
  const int stale_ticks = static_cast<int>(cfg.mocap_stale_s / cfg.tick_s) + 2;
  for (int k = 0; k < stale_ticks; ++k) loop.tick(rec);
  EXPECT_EQ(rec.daq, drivers::DaqStatus::kError);
  EXPECT_FALSE(rec.mocap_valid) << stale_ticks << " ticks (" << stale_ticks * cfg.tick_s
                                << " s) without a new frame, and the frozen frame still counts as fresh";
}

}  // namespace
