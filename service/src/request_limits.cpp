#include "hasel/service/request_limits.h"

#include <google/protobuf/descriptor.h>

#include <algorithm>
#include <cstdio>

namespace hasel::service {

namespace pb = google::protobuf;

std::size_t string_field_limit(std::string_view f) {
  if (f == "lease_id") return 64;       // issued: 32 hex digits
  if (f == "client_name") return 64;    // for the logs; echoed to other clients as the lease holder
  if (f == "reason") return 1024;       // a sentence for the log
  if (f == "script") return 16 * 1024;  // a fault script: at most 32 events
  if (f == "channel" || f == "file") return 16;
  if (f == "run_id") return 64;
  return 256;  // any other string field, including ones added later
}

namespace {
grpc::Status check(const pb::Message& m, const std::string& prefix) {
  const auto* d = m.GetDescriptor();
  const auto* r = m.GetReflection();
  std::string scratch;
  for (int i = 0; i < d->field_count(); ++i) {
    const auto* f = d->field(i);
    const std::string path = std::string(prefix).append(f->name());
    if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_STRING) {
      const std::size_t limit = string_field_limit(f->name());
      const int n = f->is_repeated() ? r->FieldSize(m, f) : 1;
      for (int k = 0; k < n; ++k) {
        const std::string& v = f->is_repeated() ? r->GetRepeatedStringReference(m, f, k, &scratch)
                                                : r->GetStringReference(m, f, &scratch);
        if (v.size() > limit) {
          std::string msg = path;
          if (f->is_repeated()) msg.append("[").append(std::to_string(k)).append("]");
          msg.append(": ").append(std::to_string(v.size())).append(" bytes; at most ").append(std::to_string(limit));
          return {grpc::StatusCode::INVALID_ARGUMENT, msg};
        }
      }
    } else if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE) {
      // Only messages that hold strings are walked: waypoint lists hold numbers only.
      bool has_strings = false;
      for (int j = 0; j < f->message_type()->field_count(); ++j)
        has_strings |= f->message_type()->field(j)->cpp_type() == pb::FieldDescriptor::CPPTYPE_STRING ||
                       f->message_type()->field(j)->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE;
      if (!has_strings) continue;
      if (f->is_repeated()) {
        for (int k = 0; k < r->FieldSize(m, f); ++k)
          if (auto st = check(r->GetRepeatedMessage(m, f, k), std::string(path).append("[").append(std::to_string(k)).append("].")); !st.ok())
            return st;
      } else if (r->HasField(m, f)) {
        if (auto st = check(r->GetMessage(m, f), std::string(path).append(".")); !st.ok()) return st;
      }
    }
  }
  return grpc::Status::OK;
}
}  // namespace

grpc::Status check_request_strings(const pb::Message& request) { return check(request, ""); }

std::string sanitize(std::string_view text, std::size_t max_bytes) {
  std::size_t n = std::min(text.size(), max_bytes);
  // Never cut inside a UTF-8 sequence: events travel as proto strings, which must stay valid.
  while (n > 0 && n < text.size() && (static_cast<unsigned char>(text[n]) & 0xc0) == 0x80) --n;
  std::string out;
  out.reserve(n + 16);
  char buf[8];
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c == '\n') out += "\\n";
    else if (c == '\r') out += "\\r";
    else if (c == '\t') out += "\\t";
    else if (c < 0x20 || c == 0x7f) {
      std::snprintf(buf, sizeof buf, "\\x%02x", c);
      out += buf;
    } else if (c == 0xc2 && i + 1 < n && static_cast<unsigned char>(text[i + 1]) >= 0x80 &&
               static_cast<unsigned char>(text[i + 1]) <= 0x9f) {
      // C1 controls (U+0080..U+009F; U+009B is a one-byte CSI on some terminals).
      std::snprintf(buf, sizeof buf, "\\u%04x", static_cast<unsigned char>(text[i + 1]));
      out += buf;
      ++i;
    } else {
      out += static_cast<char>(c);
    }
  }
  if (text.size() > max_bytes) out.append("... (").append(std::to_string(text.size())).append(" bytes)");
  return out;
}

}  // namespace hasel::service
