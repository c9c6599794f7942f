#pragma once
// Private to shoulderctl: the check of a floating-point option the CLI itself converts or times
// with (--timeout, arm --for, watch --rate, stream --duration and --rate). CLI11's PositiveNumber
// and Range let NaN through (every comparison with it is false), and a NaN or huge value then
// went through an undefined float-to-integer cast or a loop that never ends. Options only sent on
// to the server (run's shape, calibrate --duration-s, config set's gains) are its to check: it
// names the field. A gain must still be a number a double holds as written (number_as_written below).
#include <CLI/CLI.hpp>

namespace hasel::cli {

/// The values an option takes: finite, above lo (or at it, when lo_inclusive), at most hi.
struct NumberRange {
  double lo;
  bool lo_inclusive;
  double hi;
  const char* unit;  // "seconds", "Hz": goes into the messages
};

inline constexpr NumberRange kTimeoutRange{0.0, false, 3600.0, "seconds"};  // no call takes an hour
// A week: far longer than any session needs, far below where seconds * 1000 overflows a long.
inline constexpr NumberRange kHoldRange{0.0, true, 7 * 24 * 3600.0, "seconds"};       // arm --for (0: Ctrl-C)
inline constexpr NumberRange kDurationRange{0.0, false, 7 * 24 * 3600.0, "seconds"};  // stream --duration
// Updates per rig second (0: every tick); the server sends every tick at its loop rate and above.
inline constexpr NumberRange kRateRange{0.0, true, 10000.0, "Hz"};
// jog: a key press's step, the setpoints sent per second, how far from rest the keys go.
inline constexpr NumberRange kJogStepRange{0.1, true, 10.0, "degrees"};
inline constexpr NumberRange kJogRateRange{1.0, true, 200.0, "Hz"};
inline constexpr NumberRange kJogMaxRange{1.0, true, 44.0, "degrees"};

// config set's gains and run's shape: only "a number a double holds as written" here, the range
// is the server's to check (it names the field). An outside test found `--kd ''`, `--kd 1e-400`
// and `run hold --duration-s 1e-400` sent as 0, and `--duration-s 0x10` read as 16.

/// "'TEXT' REASON" when TEXT is not a number in r, "" when it is. CLI11 puts "--option: " before
/// the message and exits 2 (kUsage) on it.
std::string check_number(const std::string& text, const NumberRange& r);

/// check_number as a CLI11 validator; type_name is what --help shows (SECONDS, HZ).
CLI::Validator number_in(const NumberRange& r, const char* type_name);

/// A finite number a double holds as written, in `unit`, any value: the server checks the range.
CLI::Validator number_as_written(const char* unit, const char* type_name);

}  // namespace hasel::cli
