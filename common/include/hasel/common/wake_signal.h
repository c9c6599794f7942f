#pragma once
// A wake-up from a real-time thread to one waiting thread. notify() never blocks: a futex wake at
// most, and only when the last wake was taken. A binary semaphore released while its count is
// already 1 is undefined behaviour, so the flag that gates release() is cleared only by a wait that
// took the count (a wait that timed out leaves it set: a release may have raced the timeout, and
// the next wait takes it at once).
#include <atomic>
#include <chrono>
#include <semaphore>

namespace hasel {

template <typename Semaphore = std::binary_semaphore>
class BasicWakeSignal {
 public:
  /// Any thread, wait-free but for the wake itself.
  void notify() noexcept {
    if (!signalled_.exchange(true, std::memory_order_acq_rel)) sem_.release();
  }
  /// The one waiting thread: true once notified since the last wake, false after `timeout`.
  bool wait_for(std::chrono::microseconds timeout) {
    if (!sem_.try_acquire_for(timeout)) return false;
    signalled_.store(false, std::memory_order_release);
    return true;
  }
  Semaphore& semaphore() noexcept { return sem_; }  // tests

 private:
  Semaphore sem_{0};
  std::atomic<bool> signalled_{false};
};

using WakeSignal = BasicWakeSignal<>;

}  // namespace hasel
