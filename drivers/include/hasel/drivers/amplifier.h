#pragma once
// HV amplifier outputs: 4 analog-out channels in amplifier *input* volts. The paper's H_phi1 runs on a
// Trek 20/20C at 2000 V/V, the others at 1000 V/V ("Experimental Setup"), which is why Table II's
// H_phi1 gains are about half the others'.
#include <array>
#include <string>

#include "hasel/common/channels.h"

namespace hasel::safety {
class OutputStage;
}

namespace hasel::drivers {

struct AmplifierInfo {
  std::string model;
  double gain_V_per_V = 1000.0;       ///< HV output volts per input volt
  double output_ceiling_kV = 5.5;     ///< the amplifier's own maximum output
  double slew_rate_kV_per_s = 100.0;  ///< the amplifier's own output slew limit
  double input_range_V = 10.0;        ///< the DAQ's analog-out range, +-
};

/// The most the amplifier can output from the DAQ's analog-out range, capped by its own ceiling:
/// a channel's limit above it is one the channel never reaches.
inline double reach_kV(const AmplifierInfo& a) {
  const double from_input_kV = a.gain_V_per_V * a.input_range_V * 1e-3;
  return from_input_kV < a.output_ceiling_kV ? from_input_kV : a.output_ceiling_kV;
}

struct AmplifierStatus {
  bool fault = false;        ///< the amplifier reports a fault (overcurrent, arc, interlock)
  double monitor_kV = 0.0;   ///< the amplifier's output monitor
};

/// The only value an AmplifierOutputs accepts. Its constructor is reachable only through
/// safety::OutputStage (pass-key idiom), so no code but the supervisor's output pipeline can
/// produce an amplifier write (issue 3: "enforce this with types").
class AmplifierCommand {
 public:
  class Key {
    friend class hasel::safety::OutputStage;
    Key() = default;
  };
  AmplifierCommand(Key, const PerChannel& input_V) : input_V_(input_V) {}
  const PerChannel& input_V() const { return input_V_; }

 private:
  PerChannel input_V_{};
};

/// Analog-out to the four HV amplifiers.
class AmplifierOutputs {
 public:
  virtual ~AmplifierOutputs() = default;
  virtual const AmplifierInfo& info(Channel ch) const = 0;
  /// Writes one command (amplifier input volts). Returns false on a driver error. Never blocks.
  virtual bool write(const AmplifierCommand& cmd) = 0;
  virtual AmplifierStatus status(Channel ch) const = 0;
  /// Forces every output to 0 V and keeps it there, whatever write() asks, until
  /// release_emergency(). Safe to call from any thread while the loop is frozen (the independent
  /// watchdog's path): on hardware it drops the amplifiers' enable line.
  virtual void emergency_zero() noexcept = 0;
  /// Lifts an emergency_zero(). Only the supervisor calls it, on an explicit reset.
  virtual void release_emergency() noexcept = 0;
  virtual bool emergency_active() const noexcept = 0;
};

}  // namespace hasel::drivers
