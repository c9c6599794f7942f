#pragma once
// Paces the tick on absolute deadlines (clock_nanosleep TIMER_ABSTIME on CLOCK_MONOTONIC, as
// ros2_control's sleeping policy does), counts overruns, and keeps histograms of wake-up jitter and
// tick compute time. It asks for SCHED_FIFO and mlockall; without the privilege it reports why and
// carries on (libfranka's RealtimeConfig::kIgnore). The tick function is called on this thread
// only; statistics are read through atomics while it runs.
#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <thread>
#include <vector>

namespace hasel::rig {

/// Fixed-bin histogram of durations: 1 us bins to 10 ms, then one overflow bin. Written by one
/// thread, read by others (relaxed atomics: a snapshot may be a tick behind, never torn per bin).
class LatencyHistogram {
 public:
  static constexpr std::size_t kBins = 10000;  // 1 us each
  void add(std::chrono::nanoseconds d) noexcept;
  std::uint64_t count() const noexcept { return count_.load(std::memory_order_relaxed); }
  std::chrono::nanoseconds max() const noexcept { return std::chrono::nanoseconds(max_ns_.load(std::memory_order_relaxed)); }
  /// The p-quantile (0..1) at 1 us resolution; the overflow bin reports max().
  std::chrono::nanoseconds quantile(double p) const;
  void reset() noexcept;

 private:
  std::array<std::atomic<std::uint64_t>, kBins + 1> bins_{};
  std::atomic<std::uint64_t> count_{0};
  std::atomic<std::int64_t> max_ns_{0};
};

struct RealtimeConfig {
  std::chrono::nanoseconds period{std::chrono::milliseconds(5)};  ///< [P] 200 Hz; up to 1 kHz
  double time_scale = 1.0;   ///< > 1 runs a simulated rig faster than real time: the wall period is period / scale
  bool request_fifo = true;  ///< ask for SCHED_FIFO (at time_scale 1 only: see run())
  int fifo_priority = 80;
  bool lock_memory = true;   ///< ask for mlockall(MCL_CURRENT | MCL_FUTURE)
  /// The privilege calls, injectable so a test can refuse them even when it runs as root. Each
  /// returns 0 or an errno value; empty means the real mlockall / pthread_setschedparam.
  std::function<int()> lock_memory_call;
  std::function<int(int priority)> set_fifo_call;
  int cpu = -1;              ///< >= 0: pin the loop thread to this core (sched_setaffinity); -1: leave it
  /// The tick paces itself (a hardware-clocked DAQ: its read blocks until the next block is there,
  /// with a deadline): the runner never sleeps on the host clock, which would drift against the
  /// DAQ's (50 ppm puts a host-clocked loop a whole period off in under two minutes). A tick that
  /// took more than 1.5 periods, its wait for the block included, is late by what it ran over.
  bool paced_by_tick = false;
};

/// What the host granted the loop, as found at start (log it; GetInfo carries it).
struct RealtimeStatus {
  bool preempt_rt = false;     ///< the kernel is PREEMPT_RT (/sys/kernel/realtime, or uname -v)
  bool fifo_granted = false;   ///< SCHED_FIFO took
  bool fifo_skipped_for_time_scale = false;  ///< time_scale > 1: never asked (the loop never idles)
  bool mlock_granted = false;  ///< mlockall took
  bool pinned = false;         ///< the requested core took
  std::string affinity;        ///< the loop thread's CPUs, e.g. "0-1" or "1"
  std::string summary() const; ///< one line for the log
};
/// True when the running kernel is PREEMPT_RT.
bool kernel_is_preempt_rt();

class RealtimeRunner {
 public:
  /// `tick(missed_periods)` runs once per period; `missed_periods` says how many loop periods the
  /// previous tick finished past its deadline: 0 on time, 1 for a tick that ran into the next
  /// one's slot, 80 after a 400 ms stall of the whole process.
  RealtimeRunner(std::function<void(std::uint32_t missed_periods)> tick, const RealtimeConfig& cfg);
  ~RealtimeRunner();
  RealtimeRunner(const RealtimeRunner&) = delete;
  RealtimeRunner& operator=(const RealtimeRunner&) = delete;

  /// Starts the thread. Returns the privilege warnings (empty when SCHED_FIFO and mlockall took);
  /// the caller logs them.
  std::vector<std::string> start();
  void stop();
  bool running() const { return running_.load(); }

  /// What the host granted, valid once start() has returned.
  const RealtimeStatus& status() const { return status_; }
  std::uint64_t ticks() const { return ticks_.load(std::memory_order_relaxed); }
  /// Ticks that finished past their deadline, and the loop periods they ran past in all.
  std::uint64_t overruns() const { return overruns_.load(std::memory_order_relaxed); }
  std::uint64_t missed_periods() const { return missed_periods_.load(std::memory_order_relaxed); }
  /// The longest single stall seen: how far one tick finished past its deadline.
  std::chrono::nanoseconds longest_stall() const { return std::chrono::nanoseconds(longest_stall_ns_.load(std::memory_order_relaxed)); }
  const LatencyHistogram& wake_jitter() const { return jitter_; }
  const LatencyHistogram& compute_time() const { return compute_; }
  /// The last finished tick's compute time (the one running now is not known yet).
  double last_compute_s() const { return static_cast<double>(last_compute_ns_.load(std::memory_order_relaxed)) * 1e-9; }
  std::chrono::nanoseconds wall_period() const { return wall_period_; }
  /// Clears the histograms (benchmarks: one phase at a time). A tick finishing meanwhile may be
  /// counted in either phase.
  void reset_statistics() noexcept {
    jitter_.reset();
    compute_.reset();
  }

 private:
  void run();
  std::function<void(std::uint32_t)> tick_;
  RealtimeConfig cfg_;
  std::chrono::nanoseconds wall_period_;
  std::atomic<bool> running_{false};
  std::atomic<std::uint64_t> ticks_{0}, overruns_{0}, missed_periods_{0};
  std::atomic<std::int64_t> longest_stall_ns_{0};
  LatencyHistogram jitter_, compute_;
  std::atomic<std::int64_t> last_compute_ns_{0};
  std::thread thread_;
  std::vector<std::string> warnings_;
  RealtimeStatus status_;
  std::atomic<bool> started_{false};
};

}  // namespace hasel::rig
