// Tokens and roles (service/auth): parsing errors name the entry and the key, and never echo a
// token; authentication needs the exact token.
#include <gtest/gtest.h>

#include "hasel/common/error.h"
#include "hasel/service/auth.h"

namespace hasel::service {
namespace {

const char* kTokens = R"(tokens:
  - {name: olga, role: observer, token: "observer-token-0123456789"}
  - {name: otto, role: operator, token: "operator-token-0123456789"}
  - {name: ada,  role: admin,    token: "admin-token-0123456789ab"}
)";

TEST(ConstantTimeEqual, EqualOnlyForIdenticalBytesAndLength) {
  EXPECT_TRUE(constant_time_equal("abc", "abc"));
  EXPECT_TRUE(constant_time_equal("", ""));
  EXPECT_FALSE(constant_time_equal("abc", "abd"));
  EXPECT_FALSE(constant_time_equal("abc", "ab"));
  EXPECT_FALSE(constant_time_equal("ab", "abc"));
  EXPECT_FALSE(constant_time_equal("abc", std::string_view("abc\0", 4)));
  EXPECT_FALSE(constant_time_equal("", "a"));
}

TEST(Authenticator, RolesComeFromTheTokensFile) {
  const auto a = Authenticator::from_yaml(kTokens, "t.yaml");
  ASSERT_TRUE(a.has_tokens());
  const auto o = a.authenticate("Bearer observer-token-0123456789", "peer");
  ASSERT_TRUE(o.has_value());
  EXPECT_EQ(o->name, "olga");
  EXPECT_EQ(o->role, Role::kObserver);
  EXPECT_EQ(a.authenticate("Bearer operator-token-0123456789", "peer")->role, Role::kOperator);
  EXPECT_EQ(a.authenticate("Bearer admin-token-0123456789ab", "peer")->role, Role::kAdmin);
}

TEST(Authenticator, RejectsMissingWrongAndMalformedTokens) {
  const auto a = Authenticator::from_yaml(kTokens, "t.yaml");
  EXPECT_FALSE(a.authenticate("", "peer").has_value());
  EXPECT_FALSE(a.authenticate("Bearer ", "peer").has_value());
  EXPECT_FALSE(a.authenticate("Bearer operator-token-012345678", "peer").has_value());   // a prefix
  EXPECT_FALSE(a.authenticate("Bearer operator-token-01234567890", "peer").has_value());  // longer
  EXPECT_FALSE(a.authenticate("operator-token-0123456789", "peer").has_value());          // no scheme
  EXPECT_FALSE(a.authenticate("Basic operator-token-0123456789", "peer").has_value());
}

TEST(Authenticator, WithoutTokensEveryClientIsAnOperatorNamedByItsPeer) {
  const Authenticator a;
  EXPECT_FALSE(a.has_tokens());
  const auto id = a.authenticate("", "ipv4:127.0.0.1:5000");
  ASSERT_TRUE(id.has_value());
  EXPECT_EQ(id->role, Role::kOperator);
  EXPECT_EQ(id->name, "ipv4:127.0.0.1:5000");
}

void expect_rejected(const std::string& yaml, const std::string& needle) {
  try {
    Authenticator::from_yaml(yaml, "t.yaml");
    ADD_FAILURE() << "accepted: " << yaml;
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(Authenticator, BadFilesAreRejectedNamingTheEntryAndKey) {
  expect_rejected("tokens: []", "empty");
  expect_rejected("tokenz: []", "tokens");
  expect_rejected("tokens:\n  - {name: a, role: god, token: \"0123456789abcdef\"}", "tokens[0].role = god");
  expect_rejected("tokens:\n  - {name: a, role: admin, token: short}", "tokens[0].token");
  expect_rejected("tokens:\n  - {name: a, role: admin, token: \"0123456789abcdef\", extra: 1}", "tokens[0].extra");
  expect_rejected("tokens:\n  - {name: a, role: admin, token: \"0123456789abcdef\"}\n"
                  "  - {name: a, role: observer, token: \"fedcba9876543210\"}",
                  "tokens[1].name = a: duplicate");
  expect_rejected("tokens:\n  - {name: a, role: admin, token: \"0123456789abcdef\"}\n"
                  "  - {name: b, role: observer, token: \"0123456789abcdef\"}",
                  "tokens[1].token");
}

TEST(Authenticator, ATokenIsNeverEchoedInAnError) {
  try {
    Authenticator::from_yaml("tokens:\n  - {name: a, role: admin, token: sekrit}", "t.yaml");
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(std::string(e.what()).find("sekrit"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace hasel::service
