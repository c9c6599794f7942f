#include "hasel/service/auth.h"

#include <yaml-cpp/yaml.h>

#include <fstream>
#include <set>
#include <sstream>

#include "hasel/common/error.h"

namespace hasel::service {

std::string_view to_string(Role r) {
  switch (r) {
    case Role::kObserver: return "observer";
    case Role::kOperator: return "operator";
    case Role::kAdmin: return "admin";
  }
  return "?";
}

bool constant_time_equal(std::string_view a, std::string_view b) noexcept {
  // Walk the longer length; a length mismatch is folded into the result, not returned early.
  const std::size_t n = std::max(a.size(), b.size());
  unsigned diff = static_cast<unsigned>(a.size() ^ b.size());
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= static_cast<unsigned>(x ^ y);
  }
  return diff == 0;
}

Authenticator Authenticator::from_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw IoError("--tokens: cannot read '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return from_yaml(ss.str(), path);
}

Authenticator Authenticator::from_yaml(const std::string& text, const std::string& source) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw IoError(source + ": not valid YAML: " + e.what());
  }
  if (!root || !root.IsMap() || !root["tokens"] || !root["tokens"].IsSequence())
    throw InvalidArgument(source + ": tokens: expected a list of {name, role, token}");
  for (const auto& kv : root) {
    if (kv.first.as<std::string>() != "tokens")
      throw InvalidArgument(field_message(source + ": " + kv.first.as<std::string>(), "(unknown key)", "only 'tokens'"));
  }
  Authenticator a;
  std::set<std::string> names, tokens;
  std::size_t i = 0;
  for (const auto& e : root["tokens"]) {
    const std::string at = "tokens[" + std::to_string(i++) + "]";
    if (!e.IsMap()) throw InvalidArgument(at + ": expected {name, role, token}");
    for (const auto& kv : e) {
      const auto k = kv.first.as<std::string>();
      if (k != "name" && k != "role" && k != "token")
        throw InvalidArgument(field_message(at + "." + k, "(unknown key)", "expected name, role, token"));
    }
    Entry en;
    en.name = e["name"] ? e["name"].as<std::string>() : "";
    const std::string role = e["role"] ? e["role"].as<std::string>() : "";
    en.token = e["token"] ? e["token"].as<std::string>() : "";
    require(!en.name.empty(), at + ".name", "\"\"", "required");
    if (role == "observer") en.role = Role::kObserver;
    else if (role == "operator") en.role = Role::kOperator;
    else if (role == "admin") en.role = Role::kAdmin;
    else throw InvalidArgument(field_message(at + ".role", role, "must be observer, operator or admin"));
    // The value is not echoed: a token must not end up in a log.
    // (Built with append: GCC 12's -Wrestrict misfires on "(" + std::to_string(n) + ...)
    std::string length = "(";
    length.append(std::to_string(en.token.size())).append(" characters)");
    require(en.token.size() >= 16, at + ".token", length, "must be at least 16 characters");
    require(names.insert(en.name).second, at + ".name", en.name, "duplicate name");
    require(tokens.insert(en.token).second, at + ".token", "(hidden)", "duplicate token");
    a.entries_.push_back(std::move(en));
  }
  require(!a.entries_.empty(), source + ": tokens", "[]", "the list is empty");
  return a;
}

std::optional<Identity> Authenticator::authenticate(std::string_view authorization, const std::string& peer) const {
  if (entries_.empty()) return Identity{peer, Role::kOperator};
  constexpr std::string_view kBearer = "Bearer ";
  if (authorization.substr(0, kBearer.size()) != kBearer) return std::nullopt;
  const auto token = authorization.substr(kBearer.size());
  const Entry* match = nullptr;
  for (const auto& e : entries_) {  // every entry, no early exit
    if (constant_time_equal(token, e.token)) match = &e;
  }
  if (match == nullptr) return std::nullopt;
  return Identity{match->name, match->role};
}

}  // namespace hasel::service
