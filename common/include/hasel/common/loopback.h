#pragma once
// Whether a listen host is this machine only: shoulderd and shoulder-web refuse anything else
// without TLS and tokens (docs/SECURITY.md, docs/WEB.md).
#include <arpa/inet.h>
#include <netinet/in.h>

#include <string>

namespace hasel {

/// Parsed, not matched by prefix: "127.evil.example" is a host name, not 127/8. "localhost", an
/// IPv4 address in 127.0.0.0/8, ::1, or an IPv4-mapped 127/8 address ([::ffff:127.0.0.1]).
inline bool is_loopback(const std::string& host) {
  if (host == "localhost") return true;
  std::string h = host;
  if (h.size() >= 2 && h.front() == '[' && h.back() == ']') h = h.substr(1, h.size() - 2);
  in_addr a4{};
  if (inet_pton(AF_INET, h.c_str(), &a4) == 1) return (ntohl(a4.s_addr) >> 24) == 127;
  in6_addr a6{};
  if (inet_pton(AF_INET6, h.c_str(), &a6) == 1) {
    if (IN6_IS_ADDR_LOOPBACK(&a6)) return true;
    return IN6_IS_ADDR_V4MAPPED(&a6) && a6.s6_addr[12] == 127;
  }
  return false;
}

}  // namespace hasel
