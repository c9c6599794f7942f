#pragma once
// One exception base with specific subclasses (libfranka's exception.h is the model). Exceptions are
// for configuration time only; the tick returns status codes instead.
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>

namespace hasel {

/// Base of every exception the project throws.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A configuration value or an argument is invalid. The message names the field, the value and why.
class InvalidArgument : public Error {
 public:
  using Error::Error;
};

/// A file could not be read or written, or its content is malformed.
class IoError : public Error {
 public:
  using Error::Error;
};

/// A number as a message shows it: six significant digits when they give the value back, else
/// the shortest form that does. An outside test was refused "lead_in_s = 60: must be in [0, 60] s"
/// for 60.0000001, and "kd = 0" for 1e-400 (which the parser had already made 0).
inline std::string format_number(double v) {
  std::ostringstream os;
  os << v;
  std::string s = os.str();
  if (std::isfinite(v) && std::strtod(s.c_str(), nullptr) != v) {
    char buf[40];
    const auto r = std::to_chars(buf, buf + sizeof buf, v);
    s.assign(buf, r.ptr);
  }
  return s;
}

/// Builds "field = value: reason", the one format every validation message uses.
template <typename T>
std::string field_message(const std::string& field, const T& value, const std::string& reason) {
  std::ostringstream os;
  os << field << " = ";
  if constexpr (std::is_floating_point_v<T>) os << format_number(static_cast<double>(value));
  else os << value;
  os << ": " << reason;
  return os.str();
}

/// Throws InvalidArgument naming the field, the value and the reason unless `cond` holds
/// (Drake's DRAKE_THROW_UNLESS habit: the message carries the value that failed).
template <typename T>
void require(bool cond, const std::string& field, const T& value, const std::string& reason) {
  if (!cond) throw InvalidArgument(field_message(field, value, reason));
}

}  // namespace hasel
