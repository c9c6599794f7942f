#pragma once
// The one fake amplifier bank of the tests: 1000 V/V on every channel but phi1 (2000 V/V, as the
// paper's Trek 20/20C), 10 kV ceilings, +-10 V input range. Records every write.
#include <array>
#include <vector>

#include "hasel/drivers/amplifier.h"

namespace hasel::test_support {

class FakeAmplifiers final : public drivers::AmplifierOutputs {
 public:
  FakeAmplifiers() {
    for (auto& i : info_) i = {"fake", 1000.0, 10.0, 100.0, 10.0};
    info_[0].gain_V_per_V = 2000.0;
  }
  const drivers::AmplifierInfo& info(Channel ch) const override { return info_[static_cast<std::size_t>(ch)]; }
  /// A test's own amplifier on a channel (another gain, AO range or slew).
  void set_info(Channel ch, const drivers::AmplifierInfo& i) { info_[static_cast<std::size_t>(ch)] = i; }
  bool write(const drivers::AmplifierCommand& c) override {
    last = c.input_V();
    if (keep_writes) writes.push_back(c.input_V());
    ++write_count;
    return !fail;
  }
  drivers::AmplifierStatus status(Channel) const override { return {}; }
  void emergency_zero() noexcept override { emergency = true; }
  void release_emergency() noexcept override { emergency = false; }
  bool emergency_active() const noexcept override { return emergency; }

  PerChannel last{};
  std::vector<PerChannel> writes;  ///< every write, when keep_writes
  long write_count = 0;
  bool keep_writes = true, fail = false, emergency = false;

 private:
  std::array<drivers::AmplifierInfo, kNumChannels> info_{};
};

}  // namespace hasel::test_support
