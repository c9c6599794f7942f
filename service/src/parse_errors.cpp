#include "hasel/service/parse_errors.h"

#include <google/protobuf/stubs/logging.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <mutex>
#include <string>

#include "hasel/service/request_limits.h"
#include "hasel/shoulder/v1/shoulder.pb.h"

namespace hasel::service {

namespace {
constexpr const char* kServicePrefix = "/hasel.shoulder.v1.Shoulder/";

class ParseErrorInterceptor final : public grpc::experimental::Interceptor {
 public:
  explicit ParseErrorInterceptor(bool ours) : ours_(ours) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* m) override {
    if (ours_ && m->QueryInterceptionHookPoint(grpc::experimental::InterceptionHookPoints::PRE_SEND_STATUS)) {
      const auto st = m->GetSendStatus();
      // Our handlers never answer UNIMPLEMENTED; with an empty message it is gRPC's answer to a
      // request that did not deserialize.
      if (st.error_code() == grpc::StatusCode::UNIMPLEMENTED && st.error_message().empty())
        m->ModifySendStatus(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, kUnparseableRequest));
    }
    m->Proceed();
  }

 private:
  bool ours_;
};

class Factory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override {
    // Only this service's methods: a method it does not have stays UNIMPLEMENTED.
    const char* method = info->method();
    const std::size_t n = std::strlen(kServicePrefix);
    const bool ours = method != nullptr && std::strncmp(method, kServicePrefix, n) == 0 &&
                      hasel::shoulder::v1::GetInfoRequest::descriptor()->file()->FindServiceByName("Shoulder")->FindMethodByName(
                          method + n) != nullptr;
    return new ParseErrorInterceptor(ours);
  }
};

std::mutex log_mu;
std::chrono::steady_clock::time_point last_logged{};
std::uint64_t suppressed = 0;

void protobuf_log(google::protobuf::LogLevel level, const char* file, int line, const std::string& message) {
  const auto now = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(log_mu);
  // A client controls how often these happen: one line, then a count at most every 10 s.
  if (last_logged != std::chrono::steady_clock::time_point{} && now - last_logged < std::chrono::seconds(10)) {
    ++suppressed;
    return;
  }
  last_logged = now;
  const std::string text = sanitize(message, 512);
  const std::string more = suppressed > 0 ? " (" + std::to_string(suppressed) + " more libprotobuf messages suppressed)" : "";
  suppressed = 0;
  if (level >= google::protobuf::LOGLEVEL_ERROR)
    spdlog::warn("libprotobuf {}:{}: {}{}", file, line, text, more);
  else
    spdlog::info("libprotobuf {}:{}: {}{}", file, line, text, more);
}
}  // namespace

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> make_parse_error_interceptor_factory() {
  return std::make_unique<Factory>();
}

void install_protobuf_log_handler() { google::protobuf::SetLogHandler(&protobuf_log); }

}  // namespace hasel::service
