// The command line's conventions, shared by shoulderd, qtm-sim and qtm-probe (docs/SERVICE.md,
// "Command line"): --help and --version print to stdout and exit 0; any other parse error (an
// unknown flag, a value that does not convert or fails its check, a file that does not exist)
// prints one line naming the flag, the value and why, and exits 2. CLI11's own exit codes (105
// for a failed check, 109 for an unknown flag, ...) were what CLI11_PARSE returned before.
#pragma once

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <exception>
#include <optional>
#include <string>

#include "hasel/version/version.h"

namespace hasel {

/// A bad command line or a bad configuration.
inline constexpr int kExitUsage = 2;

/// A number option's check: a finite number in [lo, hi], or the error names the value and the
/// range. CLI::Range lets NaN through (every comparison with it is false): an outside test started
/// qtm-sim with --radius-mm nan and got half-NaN bodies, and qtm-probe printed a -nan transform.
inline CLI::Validator finite_in(double lo, double hi) {
  char range[64];
  std::snprintf(range, sizeof range, "[%g, %g]", lo, hi);
  const std::string r = range;
  return CLI::Validator(
      [lo, hi, r](std::string& s) -> std::string {
        double v = 0;
        std::size_t used = 0;
        try {
          v = std::stod(s, &used);
        } catch (const std::exception&) {
          return "'" + s + "' is not a number";
        }
        if (used != s.size()) return "'" + s + "' is not a number";
        if (!std::isfinite(v) || v < lo || v > hi) return "'" + s + "' must be a finite number in " + r;
        return "";
      },
      "FINITE in " + r);
}

/// A text option that must not be empty.
inline CLI::Validator non_empty() {
  return CLI::Validator([](std::string& s) -> std::string { return s.empty() ? "must not be empty" : ""; }, "TEXT");
}

/// Adds `--version`, which prints "PROGRAM VERSION" (hasel::version()) and exits 0.
inline void add_version_flag(CLI::App& app, const std::string& program) {
  app.set_version_flag("--version", program + " " + std::string(version()), "print the version and exit");
}

/// Parses the command line. Returns the exit code when the program must stop here (0 after
/// --help or --version, kExitUsage after a bad command line), nothing when it goes on.
inline std::optional<int> parse_command_line(CLI::App& app, int argc, char** argv, const std::string& program) {
  try {
    app.parse(argc, argv);
    return std::nullopt;
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == static_cast<int>(CLI::ExitCodes::Success)) return app.exit(e);  // --help, --version
    std::fprintf(stderr, "%s: %s (--help lists the flags)\n", program.c_str(), e.what());
    return kExitUsage;
  }
}

}  // namespace hasel
