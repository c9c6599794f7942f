#pragma once
// The browsers that get the live feed, and what the feed sends them. Each tick batch and each
// event is encoded once and the same bytes go to every browser (issue 14 item 4): a browser that
// cannot keep up loses whole batches (the page counts the sequence gaps), never delays another.
#include <cstddef>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace hasel::web {

using Text = std::shared_ptr<const std::string>;

/// One browser's WebSocket as the console's logic sees it. Thread-safe.
class Peer {
 public:
  virtual ~Peer() = default;
  /// Queues a text frame. A droppable one (a feed batch) is dropped when the browser is behind;
  /// any other is kept, and a browser that falls too far behind on those is disconnected.
  virtual void send(Text text, bool droppable) = 0;
  /// Closes the connection once what is queued has been sent (a refusal the tab must read).
  virtual void close(const std::string& reason) = 0;
  /// shoulderd accepted the tab's token: it no longer counts as waiting to authenticate.
  virtual void authenticated() {}
};

class Hub {
 public:
  explicit Hub(std::size_t event_history = 200) : event_history_(event_history) {}

  /// A browser whose token shoulderd accepted: it gets the feed from now on, after the recent
  /// events and the newest link state.
  void join(const std::shared_ptr<Peer>& p);
  void leave(const Peer* p);
  std::size_t viewers() const;

  void ticks(Text batch);  // droppable
  void event(Text e);      // kept, and remembered for browsers that join later
  void link(Text l);
  /// The event stream reopened and replays shoulderd's history: forget ours, tell the pages.
  void reset_events();       // the gateway's link to shoulderd: kept, remembered

 private:
  void broadcast(const Text& t, bool droppable);
  mutable std::mutex m_;
  std::vector<std::weak_ptr<Peer>> peers_;
  std::deque<Text> events_;
  std::size_t event_history_;
  Text link_;
};

}  // namespace hasel::web
