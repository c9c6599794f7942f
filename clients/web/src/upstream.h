#pragma once
// shoulder-web's side of gRPC: one channel to shoulderd, and the console's calls on it. Every call
// carries the browser's own token (`authorization: Bearer`), so shoulderd's roles apply unchanged
// (docs/WEB.md, "Security"). The gateway holds no role of its own.
#include <grpcpp/grpcpp.h>

#include <chrono>
#include <memory>
#include <string>

#include "hasel/shoulder/v1/shoulder.grpc.pb.h"

namespace hasel::web {

namespace pb = hasel::shoulder::v1;

struct UpstreamOptions {
  std::string target = "127.0.0.1:50051";
  std::string tls_ca, tls_cert, tls_key;  // TLS to shoulderd (client certificate optional)
};

/// A call's outcome as the page sees it: the gRPC code's name and shoulderd's message, or the
/// response as JSON (proto field names, every field).
struct CallResult {
  bool ok = false;
  std::string code;     // "OK", "PERMISSION_DENIED", ... or "INVALID_ARGUMENT" for a request the
                        // gateway could not parse
  std::string message;  // shoulderd's, or the gateway's naming the field
  std::string json;     // the response, when ok
};

std::string code_name(grpc::StatusCode c);

class Upstream {
 public:
  explicit Upstream(const UpstreamOptions& o);

  pb::Shoulder::Stub& stub() const { return *stub_; }
  const std::string& target() const { return target_; }

  /// The token as gRPC metadata, and a deadline (zero: none, for streams).
  static void prepare(grpc::ClientContext& c, const std::string& token, std::chrono::milliseconds deadline);

  /// A unary method the console may call (unary_methods()), its request as proto JSON. An unknown
  /// method or field is refused before anything is sent.
  CallResult call(const std::string& method, const std::string& token, const std::string& request_json) const;

  /// The unary methods the console may call, comma-separated (for error messages and docs).
  static const char* unary_methods();

 private:
  std::string target_;
  std::unique_ptr<pb::Shoulder::Stub> stub_;
};

/// A file's bytes; throws std::runtime_error naming the flag that gave the path.
std::string read_file(const std::string& flag, const std::string& path);

/// Proto -> JSON the page reads: proto field names, every field, enums by name.
std::string to_json(const google::protobuf::Message& m);

}  // namespace hasel::web
