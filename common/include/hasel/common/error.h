#pragma once
// One exception base with specific subclasses (libfranka's exception.h is the model). Exceptions are
// for configuration time only; the tick returns status codes instead.
#include <sstream>
#include <stdexcept>
#include <string>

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

/// Builds "field = value: reason", the one format every validation message uses.
template <typename T>
std::string field_message(const std::string& field, const T& value, const std::string& reason) {
  std::ostringstream os;
  os << field << " = " << value << ": " << reason;
  return os.str();
}

/// Throws InvalidArgument naming the field, the value and the reason unless `cond` holds
/// (Drake's DRAKE_THROW_UNLESS habit: the message carries the value that failed).
template <typename T>
void require(bool cond, const std::string& field, const T& value, const std::string& reason) {
  if (!cond) throw InvalidArgument(field_message(field, value, reason));
}

}  // namespace hasel
