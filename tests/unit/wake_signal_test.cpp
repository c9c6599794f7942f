// The loop's wake-up of the fan-out thread (hasel/common/wake_signal.h): a binary semaphore must
// never be released while its count is 1 (undefined behaviour). Before the fix a wait that timed
// out cleared the flag, so a release that raced the timeout was followed by a second one.
#include <gtest/gtest.h>

#include <atomic>
#include <functional>
#include <utility>
#include <semaphore>

#include "hasel/common/wake_signal.h"

namespace {

/// A semaphore that counts releases made while a unit was already pending, and can run a hook
/// when a wait times out: the loop's notify() landing between the timeout and what follows it.
class CheckedSemaphore {
 public:
  explicit CheckedSemaphore(std::ptrdiff_t n) : sem_(n), count_(n) {}
  void release() {
    if (count_.fetch_add(1) >= 1) over_.fetch_add(1);
    sem_.release();
  }
  template <typename D>
  bool try_acquire_for(D d) {
    if (!sem_.try_acquire_for(d)) {
      if (on_timeout) on_timeout();
      return false;
    }
    count_.fetch_sub(1);
    return true;
  }
  int over_releases() const { return over_.load(); }
  std::function<void()> on_timeout;

 private:
  std::counting_semaphore<1 << 20> sem_;
  std::atomic<std::ptrdiff_t> count_;
  std::atomic<int> over_{0};
};

TEST(WakeSignal, ANotifyThatRacesATimedOutWaitIsNotFollowedByASecondRelease) {
  hasel::BasicWakeSignal<CheckedSemaphore> w;
  bool once = true;
  w.semaphore().on_timeout = [&] {
    if (std::exchange(once, false)) w.notify();  // the loop publishes just as the wait times out
  };
  EXPECT_FALSE(w.wait_for(std::chrono::microseconds(0)));
  w.notify();  // the loop's next tick
  EXPECT_EQ(w.semaphore().over_releases(), 0) << "release() was called while a wake was already pending";
  EXPECT_TRUE(w.wait_for(std::chrono::microseconds(0)));  // the raced wake is not lost
}

TEST(WakeSignal, AWakeIsTakenOnceAndATimedOutWaitKeepsALateOne) {
  hasel::WakeSignal w;
  EXPECT_FALSE(w.wait_for(std::chrono::microseconds(0)));
  w.notify();
  w.notify();  // coalesced
  EXPECT_TRUE(w.wait_for(std::chrono::microseconds(0)));
  EXPECT_FALSE(w.wait_for(std::chrono::microseconds(0)));
  w.notify();
  EXPECT_TRUE(w.wait_for(std::chrono::microseconds(0)));
}

}  // namespace
