#pragma once
// The supervisor owns the OutputStage, so it owns the only path to the amplifiers. This is the core
// lifecycle (Disarmed -> Armed -> Running -> Stopping -> Disarmed, and a latched Fault); issue 3
// adds the watchdogs, interlocks and the fault log around it.
#include <cstdint>
#include <string_view>

#include "hasel/safety/output_stage.h"

namespace hasel::safety {

enum class SupervisorState : std::uint8_t { kDisarmed, kArmed, kRunning, kStopping, kFault };
std::string_view to_string(SupervisorState s);

struct SupervisorConfig {
  OutputConfig output;
  double discharge_rate_kV_per_s = 20.0;  ///< Stopping ramps to 0 at this rate
};

class Supervisor {
 public:
  /// Starts Disarmed with 0 V written to every channel.
  Supervisor(drivers::AmplifierOutputs& amps, const SupervisorConfig& cfg);

  bool arm();            ///< Disarmed -> Armed; false in any other state
  bool start_running();  ///< Armed -> Running
  void stop();           ///< Armed/Running -> Stopping (ramp to 0, then Disarmed)
  void disarm();         ///< any but Fault -> Disarmed, 0 V at once
  bool reset_fault();    ///< Fault -> Disarmed

  /// One tick: passes the request through the pipeline in Armed/Running, ramps in Stopping, holds
  /// 0 V otherwise. A non-finite request or an out-of-range write latches Fault.
  OutputReport tick(const PerChannel& request_kV);

  SupervisorState state() const { return state_; }
  const PerChannel& commanded_kV() const { return out_.commanded_kV(); }
  const OutputStage& output() const { return out_; }

 private:
  SupervisorConfig cfg_;
  OutputStage out_;
  SupervisorState state_ = SupervisorState::kDisarmed;
};

}  // namespace hasel::safety
