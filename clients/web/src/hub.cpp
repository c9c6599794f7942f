#include "hub.h"

#include <algorithm>

namespace hasel::web {

void Hub::join(const std::shared_ptr<Peer>& p) {
  std::lock_guard lk(m_);
  for (const auto& e : events_) p->send(e, false);
  if (link_) p->send(link_, false);
  peers_.push_back(p);
}

void Hub::leave(const Peer* p) {
  std::lock_guard lk(m_);
  std::erase_if(peers_, [p](const std::weak_ptr<Peer>& w) {
    auto s = w.lock();
    return !s || s.get() == p;
  });
}

std::size_t Hub::viewers() const {
  std::lock_guard lk(m_);
  return static_cast<std::size_t>(std::count_if(peers_.begin(), peers_.end(), [](const auto& w) { return !w.expired(); }));
}

void Hub::broadcast(const Text& t, bool droppable) {
  // Called with m_ held: Peer::send only queues (it posts to the browser's strand), so it never
  // blocks the feed's thread on a slow browser.
  for (const auto& w : peers_)
    if (auto p = w.lock()) p->send(t, droppable);
}

void Hub::ticks(Text batch) {
  std::lock_guard lk(m_);
  broadcast(batch, true);
}

void Hub::event(Text e) {
  std::lock_guard lk(m_);
  events_.push_back(e);
  while (events_.size() > event_history_) events_.pop_front();
  broadcast(e, false);
}

void Hub::reset_events() {
  static const Text reset = std::make_shared<const std::string>("{\"type\":\"events_reset\"}");
  std::lock_guard lk(m_);
  events_.clear();
  broadcast(reset, false);
}

void Hub::link(Text l) {
  std::lock_guard lk(m_);
  link_ = l;
  broadcast(l, false);
}

}  // namespace hasel::web
