#pragma once
// Who may do what (docs/SECURITY.md). Clients send `authorization: Bearer <token>`; the token's
// role comes from the tokens file. Tokens are compared in constant time, against every entry, so
// neither a match's position nor a prefix's length shows in the timing. Without a tokens file
// every client is an operator: shoulderd allows that only on loopback (or with --insecure).
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace hasel::service {

enum class Role : int { kObserver = 1, kOperator = 2, kAdmin = 3 };
std::string_view to_string(Role r);

struct Identity {
  std::string name;
  Role role = Role::kObserver;
};

/// Equal length and equal bytes, in time that depends only on the lengths.
bool constant_time_equal(std::string_view a, std::string_view b) noexcept;

class Authenticator {
 public:
  /// No tokens: every client is an operator named by its peer address.
  Authenticator() = default;
  /// Reads a tokens file (YAML):
  ///   tokens:
  ///     - {name: alice, role: operator, token: "..."}
  /// Throws InvalidArgument naming the entry and the key (unknown roles, empty or short tokens,
  /// duplicate tokens or names); IoError when it cannot be read.
  static Authenticator from_file(const std::string& path);
  static Authenticator from_yaml(const std::string& text, const std::string& source);

  bool has_tokens() const { return !entries_.empty(); }
  /// The identity for an `authorization` metadata value ("" when the client sent none), or none
  /// (UNAUTHENTICATED).
  std::optional<Identity> authenticate(std::string_view authorization, const std::string& peer) const;

 private:
  struct Entry {
    std::string name, token;
    Role role;
  };
  std::vector<Entry> entries_;
};

}  // namespace hasel::service
