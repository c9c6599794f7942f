#pragma once
// Bounds on what a client can hand the service, and what of it may reach a log or another client.
// Every string field of every request is bounded by its name (a lease id is 32 hex digits, a
// name is for the logs, a reason is a sentence, a fault script is a short file); a request over a
// bound is refused INVALID_ARGUMENT naming the field, its length and the limit, without echoing
// the value. Text that goes into logs and events is passed through sanitize(): control characters
// (CR, LF, ESC and the rest of C0 and C1) are escaped, so a client cannot forge log lines or
// drive a terminal, and the text is cut to a length bound.
#include <google/protobuf/message.h>
#include <grpcpp/support/status.h>

#include <cstddef>
#include <string>
#include <string_view>

namespace hasel::service {

/// The longest string accepted in a request field of this name, in bytes.
std::size_t string_field_limit(std::string_view field_name);

/// OK, or INVALID_ARGUMENT naming the first string field (dotted path) over its limit, with its
/// length and the limit. Walks every string field, repeated or nested.
grpc::Status check_request_strings(const google::protobuf::Message& request);

/// Printable for a log line or an event: C0/C1 controls and DEL escaped (\r, \n, \t, \xNN,
/// \u0080..\u009f), at most `max_bytes` of the input kept ("... (N bytes)" says what was cut), cut
/// on a UTF-8 boundary. Idempotent: its output has no control characters left to escape.
std::string sanitize(std::string_view text, std::size_t max_bytes = 256);

}  // namespace hasel::service
