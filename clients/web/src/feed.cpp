#include "feed.h"

#include <nlohmann/json.hpp>

#include "tick_batch.h"

namespace hasel::web {
namespace {
std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
bool refused(const grpc::Status& s) {
  return s.error_code() == grpc::UNAUTHENTICATED || s.error_code() == grpc::PERMISSION_DENIED;
}
}  // namespace

Feed::Feed(const Upstream& up, Hub& hub, std::string fixed_token, std::chrono::milliseconds frame_period)
    : up_(up), hub_(hub), fixed_token_(std::move(fixed_token)), frame_period_(frame_period), token_(fixed_token_) {}

Feed::~Feed() {
  stop_ = true;
  {
    std::lock_guard lk(m_);
    if (state_ctx_) state_ctx_->TryCancel();
    if (event_ctx_) event_ctx_->TryCancel();
  }
  cv_.notify_all();
  if (state_thread_.joinable()) state_thread_.join();
  if (event_thread_.joinable()) event_thread_.join();
}

void Feed::start() {
  state_thread_ = std::thread([this] { state_loop(); });
  event_thread_ = std::thread([this] { event_loop(); });
}

void Feed::offer_token(const std::string& token) {
  std::lock_guard lk(m_);
  if (!token_.empty()) return;
  token_ = token;
  need_token_ = false;
  cv_.notify_all();
}

std::shared_ptr<grpc::ClientContext> Feed::open(const std::string& token, std::shared_ptr<grpc::ClientContext>& slot) {
  auto ctx = std::make_shared<grpc::ClientContext>();
  Upstream::prepare(*ctx, token, std::chrono::milliseconds(0));
  std::lock_guard lk(m_);
  slot = ctx;  // ~Feed cancels it
  return ctx;
}

std::string Feed::wait_token() {
  std::unique_lock lk(m_);
  // An empty token is a token too when shoulderd has none (loopback, no --tokens): the streams
  // open at once. After a refusal they wait for a browser's token, rather than knock again.
  cv_.wait(lk, [&] { return stop_.load() || !token_.empty() || !need_token_; });
  return token_;
}

void Feed::token_refused(const std::string& token) {
  std::lock_guard lk(m_);
  // The fixed token stays (it is the operator's choice; the error is shown); a browser's token
  // that was revoked or expired is dropped, and the next browser's is taken.
  if (token_ == token && token != fixed_token_) token_.clear();
  if (token_.empty()) need_token_ = true;
}

void Feed::set_link(bool up, const std::string& why) {
  {
    std::lock_guard lk(m_);
    if (link_up_ == up && link_why_ == why) return;
    link_up_ = up;
    link_why_ = why;
    stats_.state_linked = up;
  }
  nlohmann::json j = {{"type", "link"}, {"connected", up}, {"target", up_.target()}, {"message", why}};
  hub_.link(std::make_shared<const std::string>(j.dump()));
}

bool Feed::need_token() const {
  std::lock_guard lk(m_);
  return need_token_;
}

Feed::Stats Feed::stats() const {
  std::lock_guard lk(m_);
  return stats_;
}

void Feed::state_loop() {
  TickBatch batch;
  while (!stop_) {
    const std::string token = wait_token();
    if (stop_) break;
    auto ctx = open(token, state_ctx_);
    pb::StreamStateRequest req;  // rate 0: every tick
    auto reader = up_.stub().StreamState(ctx.get(), req);
    pb::RigState s;
    auto last_flush = std::chrono::steady_clock::now();
    bool first = true;
    while (reader->Read(&s)) {
      if (first) set_link(true, "streaming");
      first = false;
      batch.add(s);
      const auto now = std::chrono::steady_clock::now();
      if (batch.full() || now - last_flush >= frame_period_) {
        const std::size_t n = batch.size();
        const auto unix_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                 std::chrono::system_clock::now().time_since_epoch()).count();
        auto text = std::make_shared<const std::string>(batch.take(steady_ns(), unix_ns));
        last_flush = now;
        {
          std::lock_guard lk(m_);
          stats_.ticks += n;
          ++stats_.batches;
          stats_.overruns = s.overruns();
          stats_.state = static_cast<int>(s.state());
          stats_.latched_fault = s.latched_fault();
        }
        hub_.ticks(std::move(text));
      }
    }
    grpc::Status st = reader->Finish();
    batch.clear();  // a partial batch of a stream that ended: dropped, the page sees the gap
    if (stop_) break;
    if (refused(st)) token_refused(token);
    set_link(false, need_token() ? "waiting for a browser's token (shoulderd refused the gateway's: " + st.error_message() + ")" : "StreamState: " + code_name(st.error_code()) + ": " + st.error_message());
    std::unique_lock lk(m_);
    cv_.wait_for(lk, std::chrono::milliseconds(250), [&] { return stop_.load(); });
  }
}

void Feed::event_loop() {
  while (!stop_) {
    const std::string token = wait_token();
    if (stop_) break;
    auto ctx = open(token, event_ctx_);
    {
      std::lock_guard lk(m_);
      stats_.faults.clear();  // the replay counts them again
    }
    bool first = true;
    pb::StreamEventsRequest req;
    req.set_replay(true);
    auto reader = up_.stub().StreamEvents(ctx.get(), req);
    pb::Event e;
    while (reader->Read(&e)) {
      if (first) hub_.reset_events();  // the replay that follows is the history
      first = false;
      if (e.kind() == "fault" && !e.fault().empty()) {
        std::lock_guard lk(m_);
        ++stats_.faults[e.fault()];
      }
      hub_.event(std::make_shared<const std::string>("{\"type\":\"event\",\"event\":" + to_json(e) + "}"));
    }
    grpc::Status st = reader->Finish();
    if (stop_) break;
    if (refused(st)) token_refused(token);
    std::unique_lock lk(m_);
    cv_.wait_for(lk, std::chrono::milliseconds(250), [&] { return stop_.load(); });
  }
}

}  // namespace hasel::web
