#include "server.h"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <cctype>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <deque>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>

#include "metrics.h"

namespace hasel::web {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using Request = http::request<http::string_body>;
using Response = http::response<http::string_body>;

template <class S>
constexpr bool kTls = !std::is_same_v<S, beast::tcp_stream>;

// A tab that is this far behind on frames it must not lose (replies, events) is disconnected:
// its memory is bounded, and a tab that stopped reading cannot grow the gateway.
constexpr std::size_t kMaxQueued = 1024;
// Feed batches beyond this many waiting are dropped (about half a second at 40 batches/s).
constexpr std::size_t kMaxQueuedFeed = 20;

Response make_response(const Request& req, http::status st, std::string body, const char* type) {
  Response r{st, req.version()};
  r.set(http::field::server, "shoulder-web");
  r.set(http::field::content_type, type);
  r.set(http::field::cache_control, "no-store");
  r.set("X-Content-Type-Options", "nosniff");
  r.set("Content-Security-Policy", "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'");
  r.keep_alive(req.keep_alive());
  r.body() = std::move(body);
  r.prepare_payload();
  return r;
}

std::string bearer(const Request& req) {
  auto it = req.find(http::field::authorization);
  if (it == req.end()) return {};
  std::string v(it->value());
  return v.rfind("Bearer ", 0) == 0 ? v.substr(7) : std::string();
}

bool read_file(const std::string& path, std::string* out) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return false;
  std::ostringstream ss;
  ss << f.rdbuf();
  *out = ss.str();
  return true;
}

template <class Stream>
class WsSession final : public Peer, public std::enable_shared_from_this<WsSession<Stream>> {
 public:
  WsSession(Stream&& s, App& app) : ws_(std::move(s)), app_(app), hello_deadline_(ws_.get_executor()) {
    ++app_.tabs;
    ++app_.pending;
  }
  ~WsSession() override {
    --app_.tabs;
    if (pending_) --app_.pending;
  }

  void start(Request req) {
    // No token accepted within hello_timeout: the connection goes (its slot is not held forever).
    hello_deadline_.expires_after(app_.hello_timeout);
    hello_deadline_.async_wait([self = this->shared_from_this()](beast::error_code ec) {
      if (!ec && self->pending_) self->drop();
    });
    console_ = std::make_shared<ConsoleSession>(app_.services, this->weak_from_this());
    beast::get_lowest_layer(ws_).expires_never();
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.read_message_max(64 * 1024);
    ws_.async_accept(req, [self = this->shared_from_this()](beast::error_code ec) {
      if (ec) return self->ended();
      self->read();
    });
  }

  void send(Text t, bool droppable) override {
    net::post(ws_.get_executor(), [self = this->shared_from_this(), t = std::move(t), droppable] { self->enqueue(t, droppable); });
  }

  // Closes the connection once the queue is sent: Beast allows one write at a time, so no close
  // frame; the tab reads what was queued (a refusal), then sees the connection drop.
  void close(const std::string&) override {
    net::post(ws_.get_executor(), [self = this->shared_from_this()] {
      self->close_when_sent_ = true;
      if (!self->writing_) self->drop();
    });
  }

  void authenticated() override {
    net::post(ws_.get_executor(), [self = this->shared_from_this()] {
      if (!self->pending_) return;
      self->pending_ = false;
      --self->app_.pending;
      self->hello_deadline_.cancel();
    });
  }

 private:
  void read() {
    ws_.async_read(buf_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->ended();
      if (!self->ws_.got_text())
        self->console_->on_binary();
      else
        self->console_->on_text(beast::buffers_to_string(self->buf_.data()));
      self->buf_.consume(self->buf_.size());
      self->read();
    });
  }

  void enqueue(const Text& t, bool droppable) {
    if (closed_) return;
    if (droppable && feed_queued_ >= kMaxQueuedFeed) return;  // the page sees the sequence gap
    if (q_.size() >= kMaxQueued) return drop();  // too slow: the tab stopped reading
    q_.push_back({t, droppable});
    if (droppable) ++feed_queued_;
    if (!writing_) write();
  }

  void write() {
    writing_ = true;
    ws_.text(true);
    ws_.async_write(net::buffer(*q_.front().first), [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (self->q_.front().second) --self->feed_queued_;
      self->q_.pop_front();
      if (ec) return self->ended();
      if (self->q_.empty() || self->closed_) {
        self->writing_ = false;
        if (self->close_when_sent_) self->drop();
      } else {
        self->write();
      }
    });
  }

  void drop() {
    ended();
    hello_deadline_.cancel();
    beast::error_code ec;
    beast::get_lowest_layer(ws_).socket().close(ec);  // pending reads and writes end with an error
  }

  void ended() {
    if (closed_) return;
    closed_ = true;
    hello_deadline_.cancel();  // its handler holds this session: the slot comes back now, not at the deadline
    console_->on_close();
  }

  websocket::stream<Stream> ws_;
  App& app_;
  beast::flat_buffer buf_;
  std::shared_ptr<ConsoleSession> console_;
  std::deque<std::pair<Text, bool>> q_;
  std::size_t feed_queued_ = 0;
  bool writing_ = false, closed_ = false, close_when_sent_ = false, pending_ = true;
  net::steady_timer hello_deadline_;
};

template <class Stream>
class HttpSession final : public std::enable_shared_from_this<HttpSession<Stream>> {
 public:
  HttpSession(Stream&& s, App& app) : stream_(std::move(s)), app_(app) {}

  void run() {
    if constexpr (kTls<Stream>) {
      beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(15));
      stream_.async_handshake(net::ssl::stream_base::server, [self = this->shared_from_this()](beast::error_code ec) {
        if (!ec) self->read();
      });
    } else {
      net::dispatch(stream_.get_executor(), [self = this->shared_from_this()] { self->read(); });
    }
  }

 private:
  void read() {
    parser_.emplace();
    parser_->header_limit(16 * 1024);
    parser_->body_limit(16 * 1024);
    beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(30));
    http::async_read(stream_, buf_, *parser_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return;  // closed, timed out, or a request over the limits: the connection goes
      self->handle(self->parser_->release());
    });
  }

  void send(Response r) {
    auto sp = std::make_shared<Response>(std::move(r));
    http::async_write(stream_, *sp, [self = this->shared_from_this(), sp](beast::error_code ec, std::size_t) {
      if (ec) return;
      if (!sp->keep_alive()) {
        if constexpr (!kTls<Stream>) {
          beast::error_code e;
          self->stream_.socket().shutdown(tcp::socket::shutdown_send, e);
        }
        return;
      }
      self->read();
    });
  }

  // From a worker thread: back onto this connection's strand.
  void send_later(Response r) {
    net::post(stream_.get_executor(), [self = this->shared_from_this(), r = std::move(r)]() mutable { self->send(std::move(r)); });
  }

  void handle(Request req) {
    const std::string target(req.target());
    const std::string path = target.substr(0, target.find('?'));
    // Every request names this console in its Host header (a DNS-rebinding page does not).
    {
      auto host = req.find(http::field::host);
      const std::string h = host != req.end() ? std::string(host->value()) : std::string();
      if (!host_allowed(app_.config, h))
        return send(make_response(req, http::status::misdirected_request,
                                  "Host \"" + h + "\" is not a name of this console (shoulder-web --allowed-host adds one)\n",
                                  "text/plain"));
    }
    if (websocket::is_upgrade(req)) {
      if (path != "/ws") return send(make_response(req, http::status::not_found, "the console's WebSocket is /ws\n", "text/plain"));
      // A page from another origin must not drive the rig through a tab on this machine (a
      // shoulderd without tokens trusts loopback): the Origin, when a browser sends one, must be
      // this console by one of its names.
      auto origin = req.find(http::field::origin);
      if (origin != req.end()) {
        const std::string o(origin->value());
        const std::string scheme = app_.config.tls ? "https://" : "http://";
        if (o.rfind(scheme, 0) != 0 || !host_allowed(app_.config, std::string_view(o).substr(scheme.size())))
          return send(make_response(req, http::status::forbidden, "Origin " + o + " is not this console\n", "text/plain"));
      }
      if (app_.tabs.load() >= app_.max_tabs)
        return send(make_response(req, http::status::service_unavailable,
                                  std::to_string(app_.max_tabs) + " tabs are open on this console already\n", "text/plain"));
      if (app_.pending.load() >= app_.max_pending)
        return send(make_response(req, http::status::service_unavailable,
                                  std::to_string(app_.max_pending) + " connections are waiting to authenticate; try again\n",
                                  "text/plain"));
      auto ws = std::make_shared<WsSession<Stream>>(std::move(stream_), app_);
      ws->start(std::move(req));
      return;
    }
    if (req.method() != http::verb::get && req.method() != http::verb::head)
      return send(make_response(req, http::status::method_not_allowed, "GET only\n", "text/plain"));
    static const std::map<std::string, std::pair<int, const char*>> files = {
        {"/", {0, "text/html; charset=utf-8"}},
        {"/index.html", {0, "text/html; charset=utf-8"}},
        {"/app.js", {0, "text/javascript; charset=utf-8"}},
        {"/style.css", {0, "text/css; charset=utf-8"}},
        {"/heartbeat.js", {0, "text/javascript; charset=utf-8"}},
        {"/vendor/uPlot.iife.min.js", {1, "text/javascript; charset=utf-8"}},
        {"/vendor/uPlot.min.css", {1, "text/css; charset=utf-8"}},
    };
    if (auto it = files.find(path); it != files.end()) {
      const std::string name = path == "/" ? "/index.html" : path.substr(it->second.first ? 7 : 0);
      const std::string file = (it->second.first ? app_.config.vendor_root : app_.config.web_root) + name;
      std::string body;
      if (!read_file(file, &body))
        return send(make_response(req, http::status::internal_server_error,
                                  file + " cannot be read (scripts/setup.sh installs uPlot under clients/web/node_modules)\n",
                                  "text/plain"));
      return send(make_response(req, http::status::ok, std::move(body), it->second.second));
    }
    if (path == "/healthz") return send(make_response(req, http::status::ok, "ok\n", "text/plain"));
    if (path == "/metrics") return metrics(std::move(req));
    if (path.rfind("/api/runs/", 0) == 0) return download(std::move(req), path.substr(10));
    send(make_response(req, http::status::not_found, "not found: " + path + "\n", "text/plain"));
  }

  void metrics(Request req) {
    std::string token = bearer(req);
    if (token.empty()) token = app_.config.own_token;
    net::post(app_.services.calls, [self = this->shared_from_this(), req = std::move(req), token] {
      grpc::ClientContext c;
      Upstream::prepare(c, token, std::chrono::milliseconds(2000));
      pb::RigInfo info;
      const grpc::Status st = self->app_.services.upstream.stub().GetInfo(&c, pb::GetInfoRequest(), &info);
      std::string body = st.ok() ? metrics_text(info, self->app_.services.feed.stats(), self->app_.services.hub.viewers())
                                 : metrics_refused(st);
      self->send_later(make_response(req, http::status::ok, std::move(body), "text/plain; version=0.0.4; charset=utf-8"));
    });
  }

  // GET /api/runs/<run_id>/<state.csv|meta.json>, with the tab's token as a bearer token.
  void download(Request req, const std::string& rest) {
    const auto slash = rest.find('/');
    if (slash == std::string::npos)
      return send(make_response(req, http::status::not_found, "use /api/runs/<run_id>/<state.csv|meta.json>\n", "text/plain"));
    pb::DownloadRunRequest dr;
    dr.set_run_id(rest.substr(0, slash));
    dr.set_file(rest.substr(slash + 1));
    std::string token = bearer(req);  // before req is moved into the task
    net::post(app_.services.calls, [self = this->shared_from_this(), req = std::move(req), dr, token = std::move(token)] {
      grpc::ClientContext c;
      Upstream::prepare(c, token, std::chrono::milliseconds(60000));
      auto reader = self->app_.services.upstream.stub().DownloadRun(&c, dr);
      pb::FileChunk chunk;
      std::string body;
      constexpr std::size_t kMax = 512u << 20;  // bounded: a bigger file is refused, not buffered
      bool too_big = false;
      while (reader->Read(&chunk)) {
        if (body.size() + chunk.data().size() > kMax) {
          too_big = true;
          c.TryCancel();
          break;
        }
        body += chunk.data();
      }
      const grpc::Status st = reader->Finish();
      if (too_big)
        return self->send_later(make_response(req, http::status::payload_too_large,
                                              "over 512 MiB: use shoulderctl runs download\n", "text/plain"));
      if (!st.ok()) {
        auto code = st.error_code() == grpc::NOT_FOUND           ? http::status::not_found
                    : st.error_code() == grpc::INVALID_ARGUMENT  ? http::status::bad_request
                    : st.error_code() == grpc::UNAUTHENTICATED   ? http::status::unauthorized
                    : st.error_code() == grpc::PERMISSION_DENIED ? http::status::forbidden
                                                                 : http::status::bad_gateway;
        return self->send_later(
            make_response(req, code, "DownloadRun: " + code_name(st.error_code()) + ": " + st.error_message() + "\n", "text/plain"));
      }
      auto r = make_response(req, http::status::ok, std::move(body),
                             dr.file() == "meta.json" ? "application/json" : "text/csv; charset=utf-8");
      r.set(http::field::content_disposition, "attachment; filename=\"" + dr.run_id() + "-" + dr.file() + "\"");
      self->send_later(std::move(r));
    });
  }

  Stream stream_;
  App& app_;
  beast::flat_buffer buf_;
  std::optional<http::request_parser<http::string_body>> parser_;
};

class Listener : public std::enable_shared_from_this<Listener> {
 public:
  Listener(net::io_context& ioc, const tcp::endpoint& ep, net::ssl::context* tls, App& app)
      : ioc_(ioc), acceptor_(ioc), tls_(tls), app_(app) {
    acceptor_.open(ep.protocol());
    acceptor_.set_option(net::socket_base::reuse_address(true));
    acceptor_.bind(ep);
    acceptor_.listen(net::socket_base::max_listen_connections);
  }
  unsigned short port() const { return acceptor_.local_endpoint().port(); }
  void accept() {
    acceptor_.async_accept(net::make_strand(ioc_), [self = shared_from_this()](beast::error_code ec, tcp::socket s) {
      if (!ec) {
        // Small frames (a reply, an e-stop's answer) go out at once: with Nagle's algorithm and
        // the browser's delayed ACK they waited 40 ms (bench/web_console.mjs: e-stop reply p50
        // 42.5 ms before, docs/PERFORMANCE.md "The web console").
        beast::error_code nd;
        s.set_option(tcp::no_delay(true), nd);
        if (self->tls_)
          std::make_shared<HttpSession<beast::ssl_stream<beast::tcp_stream>>>(
              beast::ssl_stream<beast::tcp_stream>(std::move(s), *self->tls_), self->app_)
              ->run();
        else
          std::make_shared<HttpSession<beast::tcp_stream>>(beast::tcp_stream(std::move(s)), self->app_)->run();
      }
      if (ec != net::error::operation_aborted) self->accept();
    });
  }

 private:
  net::io_context& ioc_;
  tcp::acceptor acceptor_;
  net::ssl::context* tls_;
  App& app_;
};

}  // namespace

bool host_allowed(const ServerConfig& c, std::string_view hp) {
  std::string_view host = hp, port;
  if (!hp.empty() && hp.front() == '[') {  // [v6]:port
    const auto close = hp.find(']');
    if (close == std::string_view::npos) return false;
    host = hp.substr(1, close - 1);
    if (close + 1 < hp.size()) {
      if (hp[close + 1] != ':') return false;
      port = hp.substr(close + 2);
    }
  } else if (const auto colon = hp.rfind(':'); colon != std::string_view::npos) {
    host = hp.substr(0, colon);
    port = hp.substr(colon + 1);
  }
  const unsigned default_port = c.tls ? 443 : 80;
  unsigned p = default_port;
  if (!port.empty()) {
    p = 0;
    for (char ch : port) {
      if (ch < '0' || ch > '9' || p > 65535) return false;
      p = p * 10 + static_cast<unsigned>(ch - '0');
    }
  }
  if (p != c.port) return false;
  auto lower = [](std::string_view v) {
    std::string o(v);
    for (auto& ch : o) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    return o;
  };
  const std::string h = lower(host);
  for (const auto& a : c.allowed_hosts)
    if (lower(a) == h) return true;
  return false;
}

unsigned short listen(net::io_context& ioc, const tcp::endpoint& endpoint, net::ssl::context* tls, App& app) {
  auto l = std::make_shared<Listener>(ioc, endpoint, tls, app);
  l->accept();
  return l->port();
}

}  // namespace hasel::web
