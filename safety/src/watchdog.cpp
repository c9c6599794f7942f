#include "hasel/safety/watchdog.h"

#include "hasel/common/thread_name.h"

namespace hasel::safety {

namespace {
std::int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
}  // namespace

Watchdog::Watchdog(drivers::AmplifierOutputs& amps, std::chrono::nanoseconds stale, std::chrono::nanoseconds period)
    : amps_(amps), stale_(stale), period_(period) {}

Watchdog::~Watchdog() { stop(); }

void Watchdog::start() {
  if (running_.exchange(true)) return;
  heartbeat();
  thread_ = std::thread([this] {
    name_this_thread("hasel-watchdog");
    run();
  });
}

void Watchdog::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

void Watchdog::heartbeat() noexcept { last_beat_ns_.store(now_ns(), std::memory_order_release); }

void Watchdog::rearm() noexcept {
  heartbeat();
  tripped_.store(false, std::memory_order_release);
}

void Watchdog::run() {
  while (running_.load(std::memory_order_acquire)) {
    std::this_thread::sleep_for(period_);
    const std::int64_t age = now_ns() - last_beat_ns_.load(std::memory_order_acquire);
    if (age > stale_.count() && !tripped_.load(std::memory_order_acquire)) {
      if (hv_ != nullptr) hv_->drop();  // first: the enable line, then the outputs; bookkeeping after
      amps_.emergency_zero();
      trip_age_ns_.store(age);
      tripped_.store(true, std::memory_order_release);
    }
  }
}

}  // namespace hasel::safety
