#pragma once
// The gateway's two upstream streams, shared by every browser: StreamState (every tick) and
// StreamEvents (with the last 1000 events replayed). Each is opened once, however many browsers
// watch, with the gateway's own token (--token-file) or else the newest token shoulderd accepted
// from a browser; the feed goes only to browsers whose own token was accepted.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "hub.h"
#include "upstream.h"

namespace hasel::web {

class Feed {
 public:
  Feed(const Upstream& up, Hub& hub, std::string fixed_token, std::chrono::milliseconds frame_period);
  ~Feed();
  Feed(const Feed&) = delete;
  Feed& operator=(const Feed&) = delete;

  void start();
  /// A token shoulderd just accepted from a browser: the feed uses it when it has none.
  void offer_token(const std::string& token);

  struct Stats {
    bool state_linked = false;   // StreamState is open and delivering
    std::uint64_t ticks = 0;     // relayed since start
    std::uint64_t batches = 0;   // encoded since start (each sent to every browser)
    std::uint64_t overruns = 0;  // the newest tick's count
    int state = 0;               // the newest tick's supervisor state
    std::string latched_fault = "none";
    std::map<std::string, std::uint64_t> faults;  // fault events by code, in shoulderd's history
  };
  Stats stats() const;

 private:
  void state_loop();
  void event_loop();
  std::string wait_token();
  /// A context for a stream with this token, kept in slot so that ~Feed can cancel it.
  std::shared_ptr<grpc::ClientContext> open(const std::string& token, std::shared_ptr<grpc::ClientContext>& slot);
  void token_refused(const std::string& token);
  void set_link(bool up, const std::string& why);
  bool need_token() const;

  const Upstream& up_;
  Hub& hub_;
  const std::string fixed_token_;
  const std::chrono::milliseconds frame_period_;
  mutable std::mutex m_;
  std::condition_variable cv_;
  std::string token_;
  bool need_token_ = false;  // the last token was refused: wait for another
  Stats stats_;
  std::string link_why_;
  bool link_up_ = false;
  std::atomic<bool> stop_{false};
  std::shared_ptr<grpc::ClientContext> state_ctx_, event_ctx_;
  std::thread state_thread_, event_thread_;
};

}  // namespace hasel::web
