#include "hasel/safety/fault.h"

namespace hasel::safety {

std::string_view to_string(FaultCode c) {
  switch (c) {
    case FaultCode::kNone: return "none";
    case FaultCode::kNonFiniteRequest: return "non_finite_request";
    case FaultCode::kOutputRange: return "output_range";
    case FaultCode::kDriverWrite: return "driver_write";
    case FaultCode::kLoopDeadline: return "loop_deadline";
    case FaultCode::kWatchdog: return "watchdog";
    case FaultCode::kDaqError: return "daq_error";
    case FaultCode::kDaqTimeout: return "daq_timeout";
    case FaultCode::kDaqStaleCounter: return "daq_stale_counter";
    case FaultCode::kDaqBlockSize: return "daq_block_size";
    case FaultCode::kSensingNonFinite: return "sensing_non_finite";
    case FaultCode::kSensingOpen: return "sensing_open";
    case FaultCode::kSensingShort: return "sensing_short";
    case FaultCode::kSensingLost: return "sensing_lost";
    case FaultCode::kSensingStuck: return "sensing_stuck";
    case FaultCode::kSensingModel: return "sensing_model";
    case FaultCode::kMocapLost: return "mocap_lost";
    case FaultCode::kEstimatorRange: return "estimator_range";
    case FaultCode::kTrackingError: return "tracking_error";
    case FaultCode::kAmplifierFault: return "amplifier_fault";
    case FaultCode::kDeadman: return "deadman";
    case FaultCode::kInterlockOpen: return "interlock_open";
    case FaultCode::kEStop: return "estop";
    case FaultCode::kOscillation: return "oscillation";
    case FaultCode::kSaturation: return "saturation";
    case FaultCode::kWorkspace: return "workspace";
  }
  return "unknown";
}

FaultResponse response_of(FaultCode c) {
  switch (c) {
    // HV itself is suspect, or nothing can be trusted: drop at once.
    case FaultCode::kNonFiniteRequest:
    case FaultCode::kOutputRange:
    case FaultCode::kDriverWrite:
    case FaultCode::kWatchdog:
    case FaultCode::kInterlockOpen:
    case FaultCode::kEStop:
    case FaultCode::kAmplifierFault:
    // A limit cycle: the antagonist is already near 0 V when one side is at the limit, so a ramp
    // would keep pulling the arm to that side for the ramp's duration. Dropping lets it hang.
    case FaultCode::kOscillation:
    case FaultCode::kSaturation:
    case FaultCode::kWorkspace:  // the muscles are what drives it out: let go, it falls back to rest
      return FaultResponse::kImmediate;
    // Everything else, including a breakdown (sensing vs model): ramp all channels down together,
    // so the arm hangs on gravity rather than swinging to one side.
    default:
      return FaultResponse::kRamp;
  }
}

}  // namespace hasel::safety
