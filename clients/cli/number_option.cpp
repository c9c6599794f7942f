#include "number_option.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <string_view>
#include <system_error>

namespace hasel::cli {

namespace {

constexpr double kAnyDouble = 1.0e300;  // number_as_written's "range": any double as written

std::string number(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

}  // namespace

std::string check_number(const std::string& text, const NumberRange& r) {
  std::string_view t(text);
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);  // CLI11's own conversion takes "+5"
  double v = 0.0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  const std::string quoted = "'" + text + "'", unit = r.unit;
  if (t.empty() || ec != std::errc() || end != t.data() + t.size()) return quoted + " is not a number of " + unit;
  const bool any = r.lo <= -kAnyDouble && r.hi >= kAnyDouble;  // number_as_written: no range here
  const std::string range = (r.lo_inclusive ? "[" : "(") + number(r.lo) + ", " + number(r.hi) + "]";
  if (!std::isfinite(v)) return quoted + " is not finite (" + (any ? "a number of " + unit : unit + " in " + range) + ")";
  if (r.lo_inclusive ? v < r.lo : v <= r.lo)
    return quoted + " must be " + (r.lo_inclusive ? ">= " : "> ") + number(r.lo) + " " + unit;
  if (v > r.hi) return quoted + " must be at most " + number(r.hi) + " " + unit;
  return "";
}

CLI::Validator number_in(const NumberRange& r, const char* type_name) {
  return CLI::Validator([r](const std::string& text) { return check_number(text, r); }, type_name,
                        std::string("number in ") + r.unit);
}

CLI::Validator number_as_written(const char* unit, const char* type_name) {
  return number_in(NumberRange{-kAnyDouble, true, kAnyDouble, unit}, type_name);
}

}  // namespace hasel::cli
