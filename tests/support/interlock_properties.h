#pragma once
// The interlock suite's five properties (issue 3), one definition for every rig they run on: the
// simulated rig (tests/safety/interlock_test.cpp) and the NI-DAQmx backend on the fake library
// (tests/daqmx/daqmx_interlock_test.cpp). For each injected fault:
//   1. the right fault code is latched (and its channel);
//   2. outputs are 0, or ramp at the discharge rate, within 2 ticks of detection;
//   3. no analog-out write exceeds a limit or a slew rate (a property observer wraps the amplifiers);
//   4. only an explicit reset clears the fault, and only once the cause is gone;
//   5. arming is refused while the fault is latched.
// A rig takes part by implementing InterlockScenario; check_interlock() runs the sequence.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <string>

#include "hasel/drivers/amplifier.h"
#include "hasel/safety/fault.h"
#include "hasel/safety/supervisor.h"

namespace hasel::test_support {

/// Checks every write to the amplifiers: finite, within [0, limit], and rising no faster than the
/// slew limit. Falls (to 0 at once on a fault) are allowed: that is the safe direction.
class PropertyObserver final : public drivers::AmplifierOutputs {
 public:
  PropertyObserver(drivers::AmplifierOutputs& inner, const safety::OutputConfig& cfg) : inner_(inner), cfg_(cfg) {}
  const drivers::AmplifierInfo& info(Channel ch) const override { return inner_.info(ch); }
  bool write(const drivers::AmplifierCommand& cmd) override {
    for (std::size_t c = 0; c < kNumChannels; ++c) {
      const double kV = cmd.input_V()[c] * inner_.info(static_cast<Channel>(c)).gain_V_per_V * 1e-3;
      const double limit = cfg_.channel[c].limit_kV, rise = cfg_.channel[c].slew_kV_per_s * cfg_.tick_s;
      if (!std::isfinite(kV) || kV < -1e-12 || kV > limit + 1e-9 || kV - last_kV_[c] > rise + 1e-9) ++violations;
      last_kV_[c] = kV;
    }
    ++writes;
    return inner_.write(cmd);
  }
  drivers::AmplifierStatus status(Channel ch) const override { return inner_.status(ch); }
  void emergency_zero() noexcept override { inner_.emergency_zero(); }
  void release_emergency() noexcept override { inner_.release_emergency(); }
  bool emergency_active() const noexcept override { return inner_.emergency_active(); }
  int violations = 0;
  long writes = 0;

 private:
  drivers::AmplifierOutputs& inner_;
  safety::OutputConfig cfg_;
  PerChannel last_kV_{};
};

/// A rig running under the supervisor, with the property observer between the supervisor and the
/// amplifiers, already Running (check_interlock starts with healthy ticks).
class InterlockScenario {
 public:
  virtual ~InterlockScenario() = default;
  /// One loop tick, as the rig runs it.
  virtual void tick() = 0;
  virtual safety::Supervisor& supervisor() = 0;
  virtual const PropertyObserver& observer() const = 0;
  /// Whether arming again needs the estimator (self-sensing feedback).
  virtual bool needs_estimator() const = 0;
  /// Starts the fault (a fault script, a fake's switch), and removes its cause (the switch off).
  virtual void inject_fault() = 0;
  virtual void clear_cause() = 0;

  /// What a reset must do first on this rig. A hardware backend restarts its devices after a
  /// driver error before the supervisor judges a reset (shoulderd's reset path): kRestarted, or
  /// kFailed when the restart did not succeed (the reset is then refused).
  enum class Recovery { kNotNeeded, kRestarted, kFailed };
  virtual Recovery recover_devices() { return Recovery::kNotNeeded; }
  /// The HV-enable line as the hardware holds it, on a rig that has one: it must drop in the tick
  /// the fault latches and be on again once the rig is Armed after the reset.
  virtual std::optional<bool> hv_enable_line() const { return std::nullopt; }
  /// The outputs as the hardware holds them once the commands are at 0 (and after a restart):
  /// e.g. the fake library's AO lines at 0 V and HV enable low. Default: nothing more to check.
  virtual ::testing::AssertionResult hardware_safe() const { return ::testing::AssertionSuccess(); }
  /// What the rig did, for failure messages (the driver's last error, ...).
  virtual std::string what_happened() const { return {}; }

  double max_commanded_kV() {
    double m = 0;
    for (double v : supervisor().commanded_kV()) m = std::max(m, v);
    return m;
  }
  /// Runs until a fault (or an e-stop) latches, or max ticks; returns the ticks run.
  int run_until_fault(int max_ticks) {
    for (int k = 0; k < max_ticks; ++k) {
      tick();
      const auto st = supervisor().state();
      if (st == safety::SupervisorState::kFault || st == safety::SupervisorState::kEStopped) return k;
    }
    return max_ticks;
  }
};

/// What one injected fault must do.
struct InterlockExpectation {
  safety::FaultCode code = safety::FaultCode::kNone;
  int channel = -1;               ///< the latched channel; -1: not checked (a rig-wide fault)
  /// A reset is refused while the cause persists. False where the cause cannot be observed once
  /// HV is down (a breakdown) or is gone by itself (a stalled loop ticks again).
  bool cause_persists = true;
  /// On a rig whose reset restarts the devices (recover_devices()): the cause survives the
  /// restart too (a device still unplugged, an overflow that goes on), so the restart fails or the
  /// restarted devices' blocks still fail, and the reset is refused. False where a restart itself
  /// removes the cause (an invalidated task: the new tasks are valid).
  bool survives_restart = true;
};

/// Ticks the rig runs after a restart before the reset is judged (shoulderd reads fresh blocks).
inline constexpr int kSettleTicks = 10;

/// The five properties for one injected fault, on a scenario that is Running.
inline void check_interlock(InterlockScenario& s, const InterlockExpectation& e) {
  using safety::SupervisorState;
  auto& sup = s.supervisor();
  for (int k = 0; k < 600; ++k) s.tick();  // 3 s of healthy running first
  ASSERT_EQ(sup.state(), SupervisorState::kRunning) << safety::to_string(sup.latched().code) << "; " << s.what_happened();
  ASSERT_GT(s.max_commanded_kV(), 0.5);
  s.inject_fault();
  const PerChannel before = sup.commanded_kV();
  const int ticks = s.run_until_fault(2000);

  // 1. The right code, on the right channel.
  ASSERT_EQ(sup.state(), SupervisorState::kFault) << "no fault latched in " << ticks << " ticks; " << s.what_happened();
  EXPECT_EQ(sup.latched().code, e.code) << safety::to_string(sup.latched().code) << "; " << s.what_happened();
  if (e.channel >= 0) {
    EXPECT_EQ(sup.latched().channel, e.channel);
  }
  // The HV-enable line (where the rig has one) drops in the tick that latched the fault.
  if (const auto hv = s.hv_enable_line()) {
    EXPECT_FALSE(*hv) << "HV enable still on in the tick that latched " << safety::to_string(sup.latched().code);
  }
  // 2. Zero, or ramping at the discharge rate, within 2 ticks of detection.
  const double step = sup.config().discharge_rate_kV_per_s * sup.config().output.tick_s;
  s.tick();
  for (std::size_t c = 0; c < kNumChannels; ++c) {
    if (safety::response_of(e.code) == safety::FaultResponse::kImmediate) {
      EXPECT_EQ(sup.commanded_kV()[c], 0.0);
    } else {
      EXPECT_LE(sup.commanded_kV()[c], std::max(0.0, before[c] + 1.0 - 2 * step) + 1e-9);  // 1 kV: its last rise
    }
  }
  // ... and it reaches 0 at that rate.
  for (int k = 0; k < 400 && s.max_commanded_kV() > 0; ++k) s.tick();
  EXPECT_EQ(s.max_commanded_kV(), 0.0);
  EXPECT_TRUE(s.hardware_safe());
  // 3. The property observer saw every write and none broke a limit or a slew rate.
  EXPECT_EQ(s.observer().violations, 0);
  EXPECT_GT(s.observer().writes, 600);
  // 4. It stays latched; a reset is refused while the cause persists, and accepted once it is gone.
  for (int k = 0; k < 100; ++k) s.tick();
  EXPECT_EQ(sup.state(), SupervisorState::kFault);
  // 5. No arming while latched.
  EXPECT_FALSE(sup.arm(false, true).ok);
  if (e.cause_persists) {
    EXPECT_FALSE(sup.reset("operator checked the rig").ok);
    // Where a reset first restarts the devices (shoulderd's reset path after a driver error):
    // that path too, with the cause still there. The restart fails, or the restarted devices'
    // blocks still show the cause.
    if (e.survives_restart) {
      const auto rec = s.recover_devices();
      if (rec == InterlockScenario::Recovery::kRestarted) {
        for (int k = 0; k < kSettleTicks; ++k) s.tick();
        const auto r = sup.reset("operator checked the rig");
        EXPECT_FALSE(r.ok) << "a reset with the cause still present was accepted after the devices restarted";
      }
      if (rec != InterlockScenario::Recovery::kNotNeeded) {
        EXPECT_EQ(sup.state(), SupervisorState::kFault);
        EXPECT_EQ(s.max_commanded_kV(), 0.0);
        EXPECT_TRUE(s.hardware_safe()) << "after a restart with the cause still there";
      }
    }
  }
  s.clear_cause();
  const auto rec = s.recover_devices();
  ASSERT_NE(rec, InterlockScenario::Recovery::kFailed) << "the devices did not restart with the cause gone: " << s.what_happened();
  if (rec == InterlockScenario::Recovery::kRestarted) {
    EXPECT_TRUE(s.hardware_safe()) << "after the restart";
  }
  for (int k = 0; k < kSettleTicks; ++k) s.tick();
  const auto r = sup.reset("cable reseated");
  EXPECT_TRUE(r.ok) << r.message() << "; " << s.what_happened();
  EXPECT_EQ(sup.state(), SupervisorState::kDisarmed);
  EXPECT_TRUE(sup.arm(s.needs_estimator(), true).ok);
  // Where the rig has an HV-enable line: arming completes, and the line is on again.
  if (s.hv_enable_line()) {
    for (int k = 0; k < 4 * sup.config().thresholds.arming_ticks && sup.state() == SupervisorState::kArming; ++k) s.tick();
    EXPECT_EQ(sup.state(), SupervisorState::kArmed) << safety::to_string(sup.latched().code) << "; " << s.what_happened();
    EXPECT_TRUE(*s.hv_enable_line()) << "HV enable off in Armed after the reset";
  }
}

}  // namespace hasel::test_support
