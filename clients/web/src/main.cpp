// shoulder-web: the operator console. A Boost.Beast HTTP and WebSocket gateway that serves the
// page and is a gRPC client of shoulderd; it never links the runtime. docs/WEB.md.
#include <CLI/CLI.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/ssl/context.hpp>
#include <boost/asio/thread_pool.hpp>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <sstream>
#include <tuple>
#include <vector>

#include "hasel/common/loopback.h"
#include "server.h"

#ifndef HASEL_WEB_ROOT
#define HASEL_WEB_ROOT "clients/web/static"
#endif
#ifndef HASEL_WEB_VENDOR
#define HASEL_WEB_VENDOR "clients/web/node_modules/uplot/dist"
#endif

namespace {

using hasel::is_loopback;
using hasel::web::read_file;
using hasel::web::Upstream;

std::string trim(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"shoulder-web: the operator console, a browser gateway to shoulderd (docs/WEB.md)"};
  std::string target = "127.0.0.1:50051", listen = "127.0.0.1:8080", token_file, tls_cert, tls_key;
  hasel::web::UpstreamOptions up_opts;
  std::string web_root = HASEL_WEB_ROOT, vendor_root = HASEL_WEB_VENDOR;
  double feed_Hz = 40;
  bool insecure = false;
  int max_tabs = 64;
  std::vector<std::string> allowed_hosts;
  double hello_timeout_s = 5;
  app.add_option("--target", target, "shoulderd's gRPC address, HOST:PORT")->capture_default_str();
  app.add_option("--listen", listen, "HOST:PORT to serve the console on (port 0: a free one)")->capture_default_str();
  app.add_option("--token-file", token_file,
                 "the gateway's own bearer token, for the shared feed and for /metrics scrapes without one");
  app.add_option("--tls-cert", tls_cert, "serve HTTPS/WSS with this certificate chain (PEM)")->check(CLI::ExistingFile);
  app.add_option("--tls-key", tls_key, "its private key (PEM)")->check(CLI::ExistingFile);
  app.add_option("--target-tls-ca", up_opts.tls_ca, "talk TLS to shoulderd, trusting this CA (PEM)")->check(CLI::ExistingFile);
  app.add_option("--target-tls-cert", up_opts.tls_cert, "client certificate for shoulderd's mTLS (PEM)")->check(CLI::ExistingFile);
  app.add_option("--target-tls-key", up_opts.tls_key, "its private key (PEM)")->check(CLI::ExistingFile);
  app.add_option("--web-root", web_root, "the page's files")->capture_default_str();
  app.add_option("--vendor-root", vendor_root, "uPlot's dist/ folder (npm)")->capture_default_str();
  app.add_option("--feed-rate-Hz", feed_Hz, "feed batches per second to each browser (every tick is in one)")
      ->check(CLI::Range(10.0, 200.0))
      ->capture_default_str();
  app.add_option("--max-tabs", max_tabs, "open WebSockets at most (more are refused, HTTP 503)")
      ->check(CLI::Range(1, 4096))
      ->capture_default_str();
  app.add_option("--hello-timeout-s", hello_timeout_s, "a WebSocket whose token is not accepted by then is closed")
      ->check(CLI::Range(0.2, 60.0))
      ->capture_default_str();
  app.add_option("--allowed-host", allowed_hosts,
                 "another name browsers reach this console by (its Host header; repeatable). Always allowed: "
                 "localhost, 127.0.0.1, ::1 and the --listen address");
  app.add_flag("--insecure", insecure, "allow a non-loopback address without TLS and a shoulderd that requires tokens");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }

  try {
    const auto colon = listen.rfind(':');
    if (colon == std::string::npos) throw std::runtime_error("--listen " + listen + ": use HOST:PORT");
    std::string host = listen.substr(0, colon);
    const std::string port_s = listen.substr(colon + 1);
    if (host.size() > 1 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
    unsigned long port = 0;
    try {
      std::size_t used = 0;
      port = std::stoul(port_s, &used);
      if (used != port_s.size() || port > 65535) throw std::out_of_range("port");
    } catch (const std::exception&) {
      throw std::runtime_error("--listen " + listen + ": port \"" + port_s + "\" is not 0..65535");
    }
    const bool tls = !tls_cert.empty() || !tls_key.empty();
    if (tls && (tls_cert.empty() || tls_key.empty()))
      throw std::runtime_error("--tls-cert and --tls-key: give both (got " + std::string(tls_cert.empty() ? "--tls-key" : "--tls-cert") + " only)");
    for (const auto& [flag, dir, file] : {std::tuple{"--web-root", web_root, "index.html"},
                                          std::tuple{"--vendor-root", vendor_root, "uPlot.iife.min.js"}})
      if (!std::ifstream(dir + "/" + file))
        throw std::runtime_error(std::string(flag) + " " + dir + ": has no " + file +
                                 (std::string(flag) == "--vendor-root" ? " (scripts/setup.sh installs uPlot with npm)" : ""));
    up_opts.target = target;
    const std::string own_token = token_file.empty() ? std::string() : trim(read_file("--token-file", token_file));
    Upstream upstream(up_opts);

    if (!is_loopback(host) && !insecure) {
      // As shoulderd: a console on the network needs TLS, and a shoulderd that checks tokens, or
      // anyone who reaches the port drives the rig.
      if (!tls)
        throw std::runtime_error("--listen " + listen + ": a non-loopback address needs TLS (--tls-cert, --tls-key) and a "
                                 "shoulderd with tokens; --insecure to allow it anyway");
      grpc::ClientContext c;
      Upstream::prepare(c, "", std::chrono::milliseconds(5000));
      hasel::shoulder::v1::RigInfo info;
      const grpc::Status st = upstream.stub().GetInfo(&c, {}, &info);
      if (st.error_code() != grpc::UNAUTHENTICATED)
        throw std::runtime_error("--listen " + listen + ": a non-loopback address needs a shoulderd that requires tokens, "
                                 "but " + target + (st.ok() ? " answered a call without one" : " did not answer (" +
                                 hasel::web::code_name(st.error_code()) + ": " + st.error_message() + ")") +
                                 "; --insecure to allow it anyway");
    }

    boost::asio::io_context ioc;
    std::unique_ptr<boost::asio::ssl::context> ssl;
    if (tls) {
      ssl = std::make_unique<boost::asio::ssl::context>(boost::asio::ssl::context::tls_server);
      ssl->set_options(boost::asio::ssl::context::default_workarounds | boost::asio::ssl::context::no_sslv2 |
                       boost::asio::ssl::context::no_sslv3 | boost::asio::ssl::context::no_tlsv1 |
                       boost::asio::ssl::context::no_tlsv1_1);
      const std::string cert = read_file("--tls-cert", tls_cert), key = read_file("--tls-key", tls_key);
      try {
        ssl->use_certificate_chain(boost::asio::buffer(cert));
      } catch (const boost::system::system_error& e) {
        throw std::runtime_error("--tls-cert " + tls_cert + ": not a PEM certificate chain (" + e.code().message() + ")");
      }
      try {
        ssl->use_private_key(boost::asio::buffer(key), boost::asio::ssl::context::pem);
      } catch (const boost::system::system_error& e) {
        throw std::runtime_error("--tls-key " + tls_key + ": not a PEM private key matching --tls-cert (" + e.code().message() + ")");
      }
    }
    hasel::web::Hub hub;
    hasel::web::Feed feed(upstream, hub, own_token, std::chrono::milliseconds(static_cast<int>(1000.0 / feed_Hz)));
    boost::asio::thread_pool calls(4), estop(1);
    hasel::web::Services services{upstream, hub, feed, calls, estop};
    std::vector<std::string> names = {"localhost", "127.0.0.1", "::1"};
    if (host != "0.0.0.0" && host != "::") names.push_back(host);
    names.insert(names.end(), allowed_hosts.begin(), allowed_hosts.end());
    hasel::web::App web{services, {web_root, vendor_root, own_token, tls, names, 0}};
    web.max_tabs = max_tabs;
    web.hello_timeout = std::chrono::milliseconds(static_cast<long>(hello_timeout_s * 1000));

    boost::system::error_code ec;
    auto addr = boost::asio::ip::make_address(host == "localhost" ? "127.0.0.1" : host, ec);
    if (ec) throw std::runtime_error("--listen " + listen + ": \"" + host + "\" is not an IP address (" + ec.message() + ")");
    unsigned short bound = 0;
    try {
      bound = hasel::web::listen(ioc, {addr, static_cast<unsigned short>(port)}, ssl.get(), web);
    } catch (const boost::system::system_error& e) {
      throw std::runtime_error("--listen " + listen + ": " + e.code().message());
    }
    web.config.port = bound;
    feed.start();
    boost::asio::signal_set signals(ioc, SIGINT, SIGTERM);
    signals.async_wait([&](const boost::system::error_code&, int) { ioc.stop(); });
    const std::string shown = host.find(':') != std::string::npos ? "[" + host + "]" : host;
    std::printf("serving on %s://%s:%u (shoulderd at %s)\n", tls ? "https" : "http", shown.c_str(), bound, target.c_str());
    std::fflush(stdout);
    ioc.run();
    // Out now, without unwinding: a tab's calibration or teleop thread may still be blocked in
    // gRPC, holding references to what main() owns. The streams to shoulderd end with the process;
    // shoulderd ramps down a Teleop stream that ends so, and the tabs' heartbeats stop.
    std::fflush(stdout);
    std::_Exit(0);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "shoulder-web: %s\n", e.what());
    return 2;
  }
}
