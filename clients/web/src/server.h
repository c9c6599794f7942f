#pragma once
// shoulder-web's HTTP and WebSocket side (Boost.Beast): the page's files, /metrics, run downloads
// and the console's WebSocket at /ws. One template for plain TCP and for TLS, as in Beast's
// advanced_server_flex example; the console's logic is in ConsoleSession, not here.
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl/context.hpp>
#include <atomic>
#include <chrono>
#include <string>
#include <string_view>
#include <vector>

#include "console_session.h"

namespace hasel::web {

struct ServerConfig {
  std::string web_root;     // index.html, app.js, style.css
  std::string vendor_root;  // uPlot's dist/ (node_modules/uplot/dist)
  std::string own_token;    // --token-file: for /metrics scrapes that carry none
  bool tls = false;
  // The names a browser may reach this console by, without the port (the Host header, and the
  // Origin of a WebSocket upgrade). Anything else is refused: a DNS-rebinding page at
  // evil.example resolved to 127.0.0.1 carries Host and Origin evil.example.
  std::vector<std::string> allowed_hosts;
  unsigned short port = 0;  // the bound port (set once listening)
};

/// "HOST[:PORT]" (a Host header, or an Origin without its scheme) names this console.
bool host_allowed(const ServerConfig& c, std::string_view host_port);

struct App {
  Services& services;
  ServerConfig config;
  // Open WebSockets: past max_tabs a new one is refused (503), so that a client opening
  // connections in a loop cannot grow the gateway without bound.
  std::atomic<int> tabs{0};
  int max_tabs = 64;
  // Of those, the ones whose token shoulderd has not accepted yet: at most max_pending, each
  // closed after hello_timeout, so that sockets that never say hello cannot fill max_tabs.
  std::atomic<int> pending{0};
  int max_pending = 16;
  std::chrono::milliseconds hello_timeout{5000};
};

/// Accepts on `endpoint` until the io_context stops; returns the port it listens on.
unsigned short listen(boost::asio::io_context& ioc, const boost::asio::ip::tcp::endpoint& endpoint,
                      boost::asio::ssl::context* tls, App& app);

}  // namespace hasel::web
