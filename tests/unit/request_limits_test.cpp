// Bounds on client strings (issue 11, item 7): every string field of every request has a limit,
// and what reaches a log or an event is escaped and bounded.
#include <gtest/gtest.h>

#include "hasel/service/request_limits.h"
#include "hasel/shoulder/v1/shoulder.pb.h"

namespace hasel::service {
namespace {
namespace pb = hasel::shoulder::v1;

TEST(RequestLimits, AnOverlongStringIsRefusedNamingFieldLengthAndLimit) {
  pb::EStopRequest e;
  e.set_reason(std::string(3'900'000, 'x'));
  const auto st = check_request_strings(e);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message(), "reason: 3900000 bytes; at most 1024");

  pb::AcquireLeaseRequest a;
  a.set_client_name(std::string(16000, 'n'));
  EXPECT_EQ(check_request_strings(a).error_message(), "client_name: 16000 bytes; at most 64");
  a.set_client_name(std::string(64, 'n'));
  EXPECT_TRUE(check_request_strings(a).ok());
}

TEST(RequestLimits, EveryStringFieldOfEveryRequestHasABound) {
  // Each request type of the service, with every string field set 1 MB long: each is refused.
  const auto* svc = pb::AcquireLeaseRequest::descriptor()->file()->FindServiceByName("Shoulder");
  ASSERT_NE(svc, nullptr);
  int checked = 0;
  for (int i = 0; i < svc->method_count(); ++i) {
    const auto* in = svc->method(i)->input_type();
    for (int j = 0; j < in->field_count(); ++j) {
      const auto* f = in->field(j);
      if (f->cpp_type() != google::protobuf::FieldDescriptor::CPPTYPE_STRING || f->is_repeated()) continue;
      std::unique_ptr<google::protobuf::Message> m(
          google::protobuf::MessageFactory::generated_factory()->GetPrototype(in)->New());
      m->GetReflection()->SetString(m.get(), f, std::string(1 << 20, 'a'));
      const auto st = check_request_strings(*m);
      EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << in->full_name() << "." << f->name();
      EXPECT_EQ(st.error_message().rfind(f->name() + ": 1048576 bytes; at most ", 0), 0u) << st.error_message();
      ++checked;
    }
  }
  EXPECT_GE(checked, 15);
}

TEST(RequestLimits, NamesInLogsCannotForgeLinesOrDriveATerminal) {
  EXPECT_EQ(sanitize("ok\r\n[info] lease acquired by 'admin'"), "ok\\r\\n[info] lease acquired by 'admin'");
  EXPECT_EQ(sanitize("\x1b[31mred\x1b[0m"), "\\x1b[31mred\\x1b[0m");
  EXPECT_EQ(sanitize("csi\xc2\x9b" "2J"), "csi\\u009b2J");
  EXPECT_EQ(sanitize("caf\xc3\xa9"), "caf\xc3\xa9");  // printable UTF-8 stays
  EXPECT_EQ(sanitize(sanitize("a\nb")), sanitize("a\nb"));  // idempotent
}

TEST(RequestLimits, SanitizeBoundsTheLengthOnAUtf8Boundary) {
  EXPECT_EQ(sanitize(std::string(100, 'x'), 10), std::string(10, 'x') + "... (100 bytes)");
  // "é" is two bytes: a cut at 4 would split it, so it backs off to 3.
  EXPECT_EQ(sanitize("abc\xc3\xa9xyz", 4), "abc... (8 bytes)");
}

}  // namespace
}  // namespace hasel::service
