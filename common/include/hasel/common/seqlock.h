#pragma once
// A single-writer latest-value slot: the loop publishes, any number of readers copy the newest
// value without ever blocking the writer (realtime_tools' RealtimeBuffer idea, without its
// try-lock). The payload lives in atomic words, so concurrent reads are well defined (and clean
// under ThreadSanitizer); a reader retries while a write is in flight.
#include <array>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace hasel {

template <typename T>
class SeqlockSlot {
  static_assert(std::is_trivially_copyable_v<T>, "the payload is copied word by word");
  static constexpr std::size_t kWords = (sizeof(T) + 7) / 8;

 public:
  /// Writer only (one thread). Wait-free.
  void publish(const T& v) noexcept {
    std::array<std::uint64_t, kWords> w{};
    std::memcpy(w.data(), &v, sizeof(T));
    const std::uint64_t s = seq_.load(std::memory_order_relaxed);
    seq_.store(s + 1, std::memory_order_relaxed);  // odd: a write is in flight
    std::atomic_thread_fence(std::memory_order_release);
    for (std::size_t i = 0; i < kWords; ++i) words_[i].store(w[i], std::memory_order_relaxed);
    seq_.store(s + 2, std::memory_order_release);
  }
  /// Any thread. Returns false when nothing was published yet; otherwise a consistent copy and the
  /// number of publications so far.
  bool read(T& out, std::uint64_t* version = nullptr) const noexcept {
    std::array<std::uint64_t, kWords> w{};
    for (;;) {
      const std::uint64_t s1 = seq_.load(std::memory_order_acquire);
      if (s1 == 0) return false;
      if (s1 & 1) continue;
      for (std::size_t i = 0; i < kWords; ++i) w[i] = words_[i].load(std::memory_order_relaxed);
      std::atomic_thread_fence(std::memory_order_acquire);
      if (seq_.load(std::memory_order_relaxed) == s1) {
        std::memcpy(static_cast<void*>(&out), w.data(), sizeof(T));  // T is trivially copyable (asserted)
        if (version != nullptr) *version = s1 / 2;
        return true;
      }
    }
  }

 private:
  std::atomic<std::uint64_t> seq_{0};
  std::array<std::atomic<std::uint64_t>, kWords> words_{};
};

}  // namespace hasel
