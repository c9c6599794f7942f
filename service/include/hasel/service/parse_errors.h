#pragma once
// Requests gRPC cannot parse. The callback API answers a request whose bytes do not deserialize
// (malformed protobuf, or invalid UTF-8 in a proto3 `string` field, which libprotobuf refuses) as
// UNIMPLEMENTED with an empty message, and libprotobuf writes an ERROR line to stderr for each
// invalid UTF-8 string, so any client could flood the log. Here:
//  - a server interceptor turns that answer, on this service's methods only, into
//    INVALID_ARGUMENT with a message (an unknown method stays UNIMPLEMENTED);
//  - libprotobuf's log goes through a handler that logs its first message of a kind and then a
//    count at most every 10 s.
// The proto keeps its `string` fields (switching them to `bytes` would change the generated API
// of every client); they must be valid UTF-8, as proto3 requires.
#include <grpcpp/support/server_interceptor.h>

#include <memory>

namespace hasel::service {

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> make_parse_error_interceptor_factory();

/// Routes libprotobuf's log lines through spdlog, rate-limited. Call once, before serving.
void install_protobuf_log_handler();

/// The message of the status an unparseable request gets.
inline constexpr const char* kUnparseableRequest =
    "request: cannot be parsed as this method's request message (malformed protobuf, a wrong message type, or a "
    "string field that is not valid UTF-8)";

}  // namespace hasel::service
