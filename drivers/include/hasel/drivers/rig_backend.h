#pragma once
// A rig backend (issue 12): the hardware behind shoulderd, with a lifecycle in the spirit of
// ros2_control's hardware components (configure, activate, deactivate, recover) and libfranka's
// injected RobotControl. It hands out the devices the loop uses and says what paces the loop.
// Backends: drivers/sim (the simulated rig, the default) and drivers/daqmx (the paper's rig).
#include <array>
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "hasel/common/channels.h"
#include "hasel/drivers/amplifier.h"
#include "hasel/drivers/digital_io.h"
#include "hasel/drivers/motion_capture.h"
#include "hasel/drivers/sensing_daq.h"

namespace hasel::drivers {

/// What paces the loop. With a hardware-clocked DAQ the loop runs on the DAQ's sample clock:
/// read_block() waits (with a deadline) for the next block, and no second host clock drifts
/// against it. The simulated rig is paced by the host clock (or runs in virtual time).
enum class LoopPacing { kHostClock, kDaqClock };

/// A device the backend opened, for GetInfo and the logs.
struct DeviceInfo {
  std::string name;         ///< e.g. "myDAQ1"
  std::string role;         ///< e.g. "AI ai0-ai1, AO ao0-ao1, DIO port0"
  std::string description;  ///< product type, serial, or "simulated"
};

/// How several DAQ clocks are kept aligned (a backend with one clock has none).
struct ClockAlignment {
  std::uint64_t slips = 0;         ///< slipped reads (one extra sample) since the backend was made
  long skew_samples = 0;           ///< the devices' backlogs' spread at the last block
  long peak_skew_samples = 0;      ///< the largest spread since the tasks last started
  long start_gap_samples = 0;      ///< the devices' start offset at the last (re)start
};

struct BackendInfo {
  std::string name;  ///< "sim" or "daqmx"
  std::vector<DeviceInfo> devices;
  std::array<AmplifierInfo, kNumChannels> amplifiers{};
  LoopPacing pacing = LoopPacing::kHostClock;
  std::optional<ClockAlignment> clock_alignment;  ///< backends with more than one DAQ clock
  /// The excitation generator's nominal frequency: where the lock-in's carrier tracker starts and
  /// what it holds to when the blocks carry no sampled reference (the paper's rig).
  double excitation_nominal_Hz = 0.0;
};

/// The lifecycle. Every transition leaves the outputs at 0 V and HV enable off unless it says
/// otherwise. Errors: configure() throws (start-up); the others return false with last_error().
class RigBackend {
 public:
  virtual ~RigBackend() = default;
  /// Validates the configuration and allocates; opens nothing that moves. Throws InvalidArgument
  /// naming the key, or IoError.
  virtual void configure() = 0;
  /// Starts acquisition with the outputs at 0 V and HV enable off.
  virtual bool activate() = 0;
  /// Outputs to 0 V, HV enable off, acquisition stopped. Never fails to zero what it can reach.
  virtual void deactivate() noexcept = 0;
  /// After a driver error: restart acquisition with the outputs at 0 V and HV enable off. Only on
  /// an explicit reset.
  virtual bool recover() = 0;
  /// True after a driver error until recover() (or activate()) has restarted the devices: the
  /// reset of the fault it latched must recover first (any thread, lock-free). A backend whose
  /// devices never need restarting (the simulated rig) answers false.
  virtual bool needs_recovery() const noexcept { return false; }
  virtual std::string last_error() const = 0;

  virtual SensingDaq& daq() = 0;
  virtual AmplifierOutputs& amplifiers() = 0;
  virtual MotionCapture& mocap() = 0;
  virtual InterlockInput& interlock() = 0;
  virtual HvEnableOutput& hv_enable() = 0;
  virtual BackendInfo info() const = 0;
};

}  // namespace hasel::drivers
