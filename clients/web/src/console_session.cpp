#include "console_session.h"

#include <google/protobuf/util/json_util.h>

#include <boost/asio/post.hpp>
#include <condition_variable>
#include <nlohmann/json.hpp>
#include <algorithm>
#include <optional>
#include <thread>

namespace hasel::web {

using nlohmann::json;

// A Teleop stream: the tab's setpoints go to shoulderd through a one-deep mailbox (the newest
// wins: a tab that sends faster than the link drains loses the stale ones, never queues them),
// its feedback comes back to the tab. Two threads: the sync stream's Write and Read each block.
class TeleopLink {
 public:
  grpc::ClientContext ctx;
  std::unique_ptr<grpc::ClientReaderWriter<pb::TeleopRequest, pb::TeleopFeedback>> rw;
  std::mutex m;
  std::condition_variable cv;
  std::optional<pb::TeleopRequest> pending;
  bool done = false;
};

namespace {
std::string dump_or(const json& j, const char* key) { return j.contains(key) ? j[key].dump() : std::string(); }
}  // namespace

ConsoleSession::ConsoleSession(Services& s, std::weak_ptr<Peer> peer) : s_(s), peer_(std::move(peer)) {}

ConsoleSession::~ConsoleSession() = default;

void ConsoleSession::reply(const std::string& text) {
  if (auto p = peer_.lock()) p->send(std::make_shared<const std::string>(text), false);
}

void ConsoleSession::error(std::int64_t id, const std::string& code, const std::string& message) {
  reply(json{{"type", "reply"}, {"id", id}, {"ok", false}, {"code", code}, {"message", message}}.dump());
}

std::string ConsoleSession::token() const {
  std::lock_guard lk(m_);
  return token_;
}

void ConsoleSession::on_binary() {
  error(0, "INVALID_ARGUMENT", "message: binary frames are not accepted; send JSON text (docs/WEB.md)");
}

namespace {
// A key given twice in one object: refused, not "the last one wins" (a message that says
// "method": "GetInfo" and then "method": "Arm" must not run Arm).
struct DuplicateKey {
  std::string key;
};
}  // namespace

void ConsoleSession::on_text(const std::string& text) {
  json j;
  try {
    std::vector<std::vector<std::string>> keys;
    j = json::parse(text, [&keys](int, json::parse_event_t ev, json& parsed) {
      if (ev == json::parse_event_t::object_start) keys.emplace_back();
      if (ev == json::parse_event_t::object_end && !keys.empty()) keys.pop_back();
      if (ev == json::parse_event_t::key && !keys.empty()) {
        auto k = parsed.get<std::string>();
        auto& seen = keys.back();
        if (std::find(seen.begin(), seen.end(), k) != seen.end()) throw DuplicateKey{k};
        seen.push_back(std::move(k));
      }
      return true;
    });
  } catch (const DuplicateKey& d) {
    error(0, "INVALID_ARGUMENT", "message: key \"" + d.key + "\" is given twice in one object");
    return;
  } catch (const json::exception& e) {
    error(0, "INVALID_ARGUMENT", std::string("message: not JSON (") + e.what() + ")");
    return;
  }
  if (!j.is_object() || !j.contains("type") || !j["type"].is_string()) {
    error(0, "INVALID_ARGUMENT", "message: needs a string \"type\" (hello, call, calibrate, teleop_start, teleop, teleop_stop)");
    return;
  }
  std::int64_t id = 0;
  if (j.contains("id")) {
    if (!j["id"].is_number_integer() || j["id"].get<std::int64_t>() < 0) {
      error(0, "INVALID_ARGUMENT", "id = " + j["id"].dump() + ": must be a non-negative integer (the reply carries it)");
      return;
    }
    id = j["id"].get<std::int64_t>();
  }
  const std::string type = j["type"];
  if (type == "hello") {
    if (!j.contains("token") || !j["token"].is_string()) return error(id, "INVALID_ARGUMENT", "hello: token must be a string");
    return hello(j["token"], id);
  }
  {
    std::lock_guard lk(m_);
    if (!authed_) {
      error(id, "UNAUTHENTICATED", type + ": send hello with a token shoulderd accepts first");
      return;
    }
  }
  if (type == "call") {
    if (!j.contains("method") || !j["method"].is_string())
      return error(id, "INVALID_ARGUMENT", std::string("call: method must be one of ") + Upstream::unary_methods());
    return call(id, j["method"], dump_or(j, "request"));
  }
  if (type == "calibrate") return calibrate(id, dump_or(j, "request"));
  if (type == "teleop_start") return teleop_start(id, dump_or(j, "request"));
  if (type == "teleop") return teleop_setpoint(dump_or(j, "setpoint"));
  if (type == "teleop_stop") return teleop_stop();
  error(id, "INVALID_ARGUMENT", "type: \"" + type + "\" is not one of hello, call, calibrate, teleop_start, teleop, teleop_stop");
}

void ConsoleSession::hello(const std::string& token, std::int64_t id) {
  {
    std::lock_guard lk(m_);
    if (hello_pending_) return error(id, "FAILED_PRECONDITION", "hello: one is already being checked");
    hello_pending_ = true;
  }
  auto self = shared_from_this();
  boost::asio::post(s_.calls, [self, token, id] {
    CallResult r = self->s_.upstream.call("GetInfo", token, "");
    {
      std::lock_guard lk(self->m_);
      self->hello_pending_ = false;
      if (r.ok) {
        self->token_ = token;
        self->authed_ = true;
      }
    }
    if (!r.ok) {
      const bool auth = r.code == "UNAUTHENTICATED" || r.code == "PERMISSION_DENIED";
      self->reply(json{{"type", "refused"},
                       {"id", id},
                       {"code", r.code},
                       {"message", auth ? "shoulderd refused the token (" + r.code + "): " + r.message
                                        : "shoulderd at " + self->s_.upstream.target() + " did not answer (" + r.code +
                                              "): " + r.message}}
                      .dump());
      // Refused: the connection goes once the refusal is sent. The page connects anew with
      // another token; a socket that keeps guessing holds no slot.
      if (auto p = self->peer_.lock()) p->close("token refused");
      return;
    }
    self->s_.feed.offer_token(token);
    if (auto p = self->peer_.lock()) p->authenticated();
    self->reply("{\"type\":\"welcome\",\"id\":" + std::to_string(id) + ",\"info\":" + r.json + "}");
    if (!self->closed_)
      if (auto p = self->peer_.lock()) self->s_.hub.join(p);
  });
}

void ConsoleSession::call(std::int64_t id, const std::string& method, const std::string& request_json) {
  if (in_flight_.fetch_add(1) >= kMaxCallsInFlight && method != "EStop") {
    --in_flight_;
    return error(id, "RESOURCE_EXHAUSTED",
                 method + ": " + std::to_string(kMaxCallsInFlight) + " calls of this tab are already in flight");
  }
  auto self = shared_from_this();
  auto& pool = method == "EStop" ? s_.estop : s_.calls;
  boost::asio::post(pool, [self, id, method, request_json, tok = token()] {
    CallResult r = self->s_.upstream.call(method, tok, request_json);
    --self->in_flight_;
    if (r.ok)
      self->reply("{\"type\":\"reply\",\"id\":" + std::to_string(id) + ",\"ok\":true,\"method\":" + json(method).dump() +
                  ",\"response\":" + r.json + "}");
    else
      self->error(id, r.code, method + ": " + r.message);
  });
}

void ConsoleSession::calibrate(std::int64_t id, const std::string& request_json) {
  pb::CalibrateRequest req;
  if (!request_json.empty()) {
    auto st = google::protobuf::util::JsonStringToMessage(request_json, &req);
    if (!st.ok()) return error(id, "INVALID_ARGUMENT", "calibrate: request: " + std::string(st.message()));
  }
  auto self = shared_from_this();
  // Its own thread: a calibration streams for minutes and must not hold a call worker.
  std::thread([self, id, req, tok = token()] {
    grpc::ClientContext c;
    Upstream::prepare(c, tok, std::chrono::milliseconds(0));
    {
      std::lock_guard lk(self->m_);
      if (self->closed_) return;
      self->streams_.insert(&c);
    }
    auto reader = self->s_.upstream.stub().Calibrate(&c, req);
    pb::CalibrationProgress p;
    while (reader->Read(&p))
      self->reply("{\"type\":\"progress\",\"id\":" + std::to_string(id) + ",\"progress\":" + to_json(p) + "}");
    grpc::Status st = reader->Finish();
    {
      std::lock_guard lk(self->m_);
      self->streams_.erase(&c);
    }
    if (st.ok())
      self->reply(json{{"type", "reply"}, {"id", id}, {"ok", true}, {"method", "Calibrate"}, {"response", json::object()}}.dump());
    else
      self->error(id, code_name(st.error_code()), "Calibrate: " + st.error_message());
  }).detach();
}

void ConsoleSession::teleop_start(std::int64_t id, const std::string& request_json) {
  pb::TeleopRequest first;
  if (!request_json.empty()) {
    auto st = google::protobuf::util::JsonStringToMessage(request_json, &first);
    if (!st.ok()) return error(id, "INVALID_ARGUMENT", "teleop_start: request: " + std::string(st.message()));
  }
  auto link = std::make_shared<TeleopLink>();
  {
    std::lock_guard lk(m_);
    if (teleop_) return error(id, "FAILED_PRECONDITION", "teleop_start: this tab's teleop stream is already open");
    teleop_ = link;
  }
  Upstream::prepare(link->ctx, token(), std::chrono::milliseconds(0));
  auto self = shared_from_this();
  std::thread([self, link, first, id] {
    link->rw = self->s_.upstream.stub().Teleop(&link->ctx);
    const bool wrote = link->rw->Write(first);
    std::thread writer([link] {
      std::unique_lock lk(link->m);
      for (;;) {
        link->cv.wait(lk, [&] { return link->done || link->pending; });
        if (link->done) break;
        pb::TeleopRequest r = std::move(*link->pending);
        link->pending.reset();
        lk.unlock();
        const bool ok = link->rw->Write(r);
        lk.lock();
        if (!ok) break;
      }
      if (link->done) link->rw->WritesDone();
    });
    // The reply waits for shoulderd: ok once the session's run started (the first feedback says
    // so), else the stream's error (not an operator, not Armed, ...).
    bool replied = false;
    pb::TeleopFeedback f;
    while (wrote && link->rw->Read(&f)) {
      if (!replied && f.started()) {
        replied = true;
        self->reply(json{{"type", "reply"}, {"id", id}, {"ok", true}, {"method", "Teleop"}, {"response", {{"run_id", f.run_id()}}}}.dump());
      }
      self->reply("{\"type\":\"teleop_feedback\",\"feedback\":" + to_json(f) + "}");
    }
    {
      std::unique_lock lk(link->m);
      link->done = true;
      link->cv.notify_all();
    }
    writer.join();
    grpc::Status st = link->rw->Finish();
    {
      std::lock_guard lk(self->m_);
      if (self->teleop_ == link) self->teleop_.reset();
    }
    if (!replied) self->error(id, st.ok() ? "ABORTED" : code_name(st.error_code()),
                              "Teleop: " + (st.ok() ? std::string("the stream ended before the session started") : st.error_message()));
    self->reply(json{{"type", "teleop_end"},
                     {"id", id},
                     {"code", code_name(st.error_code())},
                     {"message", st.ok() ? "the session ended" : st.error_message()}}
                    .dump());
  }).detach();
}

void ConsoleSession::teleop_setpoint(const std::string& setpoint_json) {
  std::shared_ptr<TeleopLink> link;
  {
    std::lock_guard lk(m_);
    link = teleop_;
  }
  if (!link) return error(0, "FAILED_PRECONDITION", "teleop: no teleop stream is open (send teleop_start first)");
  pb::TeleopRequest r;
  auto st = google::protobuf::util::JsonStringToMessage(setpoint_json.empty() ? "{}" : setpoint_json, &r);
  if (!st.ok()) return error(0, "INVALID_ARGUMENT", "teleop: setpoint: " + std::string(st.message()));
  std::lock_guard lk(link->m);
  if (link->done) return;
  link->pending = std::move(r);
  link->cv.notify_all();
}

void ConsoleSession::teleop_stop() {
  std::shared_ptr<TeleopLink> link;
  {
    std::lock_guard lk(m_);
    link = teleop_;
  }
  if (!link) return;
  std::lock_guard lk(link->m);
  link->done = true;  // the writer half-closes; shoulderd ends the session as a stream end
  link->cv.notify_all();
}

void ConsoleSession::on_close() {
  closed_ = true;
  auto p = peer_.lock();
  s_.hub.leave(p.get());  // null: the tab is gone already, and leave() prunes it
  std::shared_ptr<TeleopLink> link;
  {
    std::lock_guard lk(m_);
    for (auto* c : streams_) c->TryCancel();
    link = teleop_;
  }
  if (link) {
    link->ctx.TryCancel();  // a cancelled Teleop stream ramps the rig down, as the dead-man does
    std::lock_guard lk(link->m);
    link->done = true;
    link->cv.notify_all();
  }
}

}  // namespace hasel::web
