#pragma once
// One browser tab's session: the console's message protocol over its WebSocket (docs/WEB.md,
// "The WebSocket protocol"). The tab first sends its token; shoulderd checks it (GetInfo). Then the
// tab gets the feed and may call shoulderd's unary methods, run a calibration and teleoperate.
// Every call carries the tab's token. Calls run on a worker pool, never on the network thread;
// an e-stop has a pool of its own, so it never waits behind other calls.
#include <boost/asio/thread_pool.hpp>

#include <atomic>
#include <memory>
#include <mutex>
#include <set>
#include <string>

#include "feed.h"
#include "hub.h"
#include "upstream.h"

namespace hasel::web {

struct Services {
  const Upstream& upstream;
  Hub& hub;
  Feed& feed;
  boost::asio::thread_pool& calls;
  boost::asio::thread_pool& estop;
};

class TeleopLink;

class ConsoleSession : public std::enable_shared_from_this<ConsoleSession> {
 public:
  static constexpr int kMaxCallsInFlight = 16;

  ConsoleSession(Services& s, std::weak_ptr<Peer> peer);
  ~ConsoleSession();

  /// A text frame from the tab (network thread). Never blocks.
  void on_text(const std::string& text);
  /// A binary frame: refused (the protocol is JSON text).
  void on_binary();
  /// The tab went away: its calls and streams are cancelled. A teleop stream that ends so ramps the
  /// rig down on shoulderd's side, and the heartbeats stop (the dead-man does the rest).
  void on_close();


 private:
  void reply(const std::string& text);
  void error(std::int64_t id, const std::string& code, const std::string& message);
  void hello(const std::string& token, std::int64_t id);
  void call(std::int64_t id, const std::string& method, const std::string& request_json);
  void calibrate(std::int64_t id, const std::string& request_json);
  void teleop_start(std::int64_t id, const std::string& request_json);
  void teleop_setpoint(const std::string& setpoint_json);
  void teleop_stop();
  std::string token() const;

  Services& s_;
  std::weak_ptr<Peer> peer_;
  mutable std::mutex m_;
  std::string token_;
  bool authed_ = false;
  bool hello_pending_ = false;
  std::atomic<bool> closed_{false};
  std::atomic<int> in_flight_{0};
  std::set<grpc::ClientContext*> streams_;  // cancelled on close
  std::shared_ptr<TeleopLink> teleop_;
};

}  // namespace hasel::web
