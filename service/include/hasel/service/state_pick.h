#pragma once
// Which ticks a state subscriber is sent: the pure part of StreamState's writer (grpc_common.h),
// apart from gRPC so that it can be tested.
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <utility>

namespace hasel::service {

/// Keeps the newest `N` of the ticks offered to it, one every `every_n_ticks`, and never one at or
/// before `after_sequence`: the newest tick published when the subscription arrived.
///
/// Why the floor: the fan-out thread answers a command and then hands this round's ticks to the
/// subscribers. A client that read the answer and subscribed at once (`state()` after `reset()`)
/// could be registered before that hand-out and was sent ticks from before its own command: a
/// reset answered "disarmed", and the next state() said "fault" (CI on a busy machine, test_qtm).
/// A command runs at the start of a tick, so every tick after the newest one published when the
/// subscription arrives has seen every command answered before it.
template <typename Sample, std::size_t N>
class StatePick {
 public:
  StatePick(std::uint64_t every_n_ticks, std::optional<std::uint64_t> after_sequence)
      : every_(every_n_ticks == 0 ? 1 : every_n_ticks), after_(after_sequence) {}

  /// Whether a tick with this sequence would be kept if offered now (so a caller can skip
  /// preparing one that would not be).
  bool wants(std::uint64_t sequence) const {
    if (after_ && sequence <= *after_) return false;
    return !(have_last_ && sequence < last_sequence_ + every_);
  }
  void offer(Sample s) {
    if (!wants(s.sequence)) return;
    have_last_ = true;
    last_sequence_ = s.sequence;
    if (count_ == N) {  // drop the oldest: the sequence numbers show the gap
      head_ = (head_ + 1) % N;
      --count_;
    }
    ring_[(head_ + count_) % N] = std::move(s);
    ++count_;
  }
  /// The oldest kept tick, removed; false if none is kept.
  bool take(Sample& out) {
    if (count_ == 0) return false;
    out = std::move(ring_[head_]);
    head_ = (head_ + 1) % N;
    --count_;
    return true;
  }
  std::size_t size() const { return count_; }

 private:
  std::uint64_t every_;
  std::optional<std::uint64_t> after_;
  bool have_last_ = false;
  std::uint64_t last_sequence_ = 0;
  std::array<Sample, N> ring_{};
  std::size_t head_ = 0, count_ = 0;
};

}  // namespace hasel::service
