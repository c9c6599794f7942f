#include "hasel/rig/realtime_runner.h"

#include "hasel/common/thread_name.h"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <sys/utsname.h>
#include <time.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>

#include "hasel/common/error.h"

namespace hasel::rig {

namespace {
timespec to_timespec(std::int64_t ns) {
  timespec t{};
  t.tv_sec = static_cast<time_t>(ns / 1000000000);
  t.tv_nsec = static_cast<long>(ns % 1000000000);
  return t;
}
std::int64_t mono_ns() {
  timespec t{};
  clock_gettime(CLOCK_MONOTONIC, &t);
  return static_cast<std::int64_t>(t.tv_sec) * 1000000000 + t.tv_nsec;
}
/// "0-1,3": the CPUs of a set, as ranges.
std::string cpu_list(const cpu_set_t& set) {
  std::string out;
  for (int c = 0; c < CPU_SETSIZE; ++c) {
    if (!CPU_ISSET(c, &set)) continue;
    int end = c;
    while (end + 1 < CPU_SETSIZE && CPU_ISSET(end + 1, &set)) ++end;
    if (!out.empty()) out += ',';
    out += std::to_string(c);
    if (end > c) out += '-' + std::to_string(end);
    c = end;
  }
  return out.empty() ? "?" : out;
}
}  // namespace

bool kernel_is_preempt_rt() {
  std::ifstream rt("/sys/kernel/realtime");  // "1" on a PREEMPT_RT kernel
  int v = 0;
  if (rt >> v) return v == 1;
  utsname u{};
  return uname(&u) == 0 && std::strstr(u.version, "PREEMPT_RT") != nullptr;
}

std::string RealtimeStatus::summary() const {
  return std::string("kernel ") + (preempt_rt ? "PREEMPT_RT" : "not PREEMPT_RT (use the standard timing profile)") +
         ", SCHED_FIFO " +
         (fifo_skipped_for_time_scale ? "not asked for (faster than real time, the loop never idles)"
                                      : fifo_granted ? "granted" : "refused") +
         ", mlockall " + (mlock_granted ? "granted" : "refused") +
         ", loop CPUs " + affinity + (pinned ? " (pinned)" : "");
}

void LatencyHistogram::add(std::chrono::nanoseconds d) noexcept {
  const std::int64_t ns = std::max<std::int64_t>(0, d.count());
  const auto bin = std::min<std::uint64_t>(static_cast<std::uint64_t>(ns / 1000), kBins);
  bins_[bin].fetch_add(1, std::memory_order_relaxed);
  count_.fetch_add(1, std::memory_order_relaxed);
  if (ns > max_ns_.load(std::memory_order_relaxed)) max_ns_.store(ns, std::memory_order_relaxed);
}

std::chrono::nanoseconds LatencyHistogram::quantile(double p) const {
  const std::uint64_t n = count();
  if (n == 0) return std::chrono::nanoseconds(0);
  const auto target = static_cast<std::uint64_t>(std::ceil(std::clamp(p, 0.0, 1.0) * static_cast<double>(n)));
  std::uint64_t seen = 0;
  for (std::size_t b = 0; b < kBins; ++b) {
    seen += bins_[b].load(std::memory_order_relaxed);
    if (seen >= std::max<std::uint64_t>(target, 1)) return std::chrono::microseconds(static_cast<std::int64_t>(b + 1));
  }
  return max();
}

void LatencyHistogram::reset() noexcept {
  for (auto& b : bins_) b.store(0, std::memory_order_relaxed);
  count_.store(0);
  max_ns_.store(0);
}

RealtimeRunner::RealtimeRunner(std::function<void(std::uint32_t)> tick, const RealtimeConfig& cfg) : tick_(std::move(tick)), cfg_(cfg) {
  require(cfg.period >= std::chrono::milliseconds(1) && cfg.period <= std::chrono::milliseconds(20), "loop.period",
          cfg.period.count(), "must be 1..20 ms (50 Hz .. 1 kHz), ns given");
  require(cfg.cpu >= -1 && cfg.cpu < CPU_SETSIZE, "loop.cpu", cfg.cpu, "must be -1 (no pinning) or a CPU number");
  require(std::isfinite(cfg.time_scale) && cfg.time_scale >= 1.0 && cfg.time_scale <= 1000.0, "time_scale",
          cfg.time_scale, "must be in [1, 1000]");
  wall_period_ = std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(cfg.period.count()) / cfg.time_scale));
}

RealtimeRunner::~RealtimeRunner() { stop(); }

std::vector<std::string> RealtimeRunner::start() {
  if (running_.exchange(true)) return {};
  warnings_.clear();
  started_ = false;
  thread_ = std::thread([this] {
    name_this_thread("hasel-loop");
    run();
  });
  while (!started_.load(std::memory_order_acquire)) std::this_thread::yield();
  return warnings_;
}

void RealtimeRunner::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

void RealtimeRunner::run() {
  // Privileges first, on this thread, before the first deadline.
  status_ = RealtimeStatus{};
  status_.preempt_rt = kernel_is_preempt_rt();
  if (cfg_.lock_memory) {
    const int rc = cfg_.lock_memory_call ? cfg_.lock_memory_call()
                                         : (mlockall(MCL_CURRENT | MCL_FUTURE) == 0 ? 0 : errno);
    status_.mlock_granted = rc == 0;
    if (rc != 0) warnings_.push_back(std::string("mlockall failed (") + std::strerror(rc) + "): pages may fault in the loop");
  }
  // A faster-than-real-time loop (a simulated rig under --time-scale) computes tick after tick
  // with no idle time between them. At SCHED_FIFO it would hold its core against everything else
  // at normal priority, the threads serving its own clients included: two such daemons on a
  // 2-core host left a client's heartbeat unanswered past the 0.5 s dead-man. Its time is
  // virtual, so a real-time priority buys it nothing; it runs at normal priority.
  status_.fifo_skipped_for_time_scale = cfg_.request_fifo && cfg_.time_scale != 1.0;
  if (cfg_.request_fifo && !status_.fifo_skipped_for_time_scale) {
    int rc = 0;
    if (cfg_.set_fifo_call) {
      rc = cfg_.set_fifo_call(cfg_.fifo_priority);
    } else {
      sched_param sp{};
      sp.sched_priority = cfg_.fifo_priority;
      rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    }
    status_.fifo_granted = rc == 0;
    if (rc != 0)
      warnings_.push_back(std::string("SCHED_FIFO refused (") + std::strerror(rc) +
                          "): running at normal priority; give the process CAP_SYS_NICE or an rtprio limit");
  }
  if (cfg_.cpu >= 0) {
    cpu_set_t want;
    CPU_ZERO(&want);
    CPU_SET(cfg_.cpu, &want);
    const int rc = pthread_setaffinity_np(pthread_self(), sizeof(want), &want);
    status_.pinned = rc == 0;
    if (rc != 0)
      warnings_.push_back("pinning the loop to CPU " + std::to_string(cfg_.cpu) + " refused (" + std::strerror(rc) + ")");
  }
  cpu_set_t have;
  CPU_ZERO(&have);
  status_.affinity = pthread_getaffinity_np(pthread_self(), sizeof(have), &have) == 0 ? cpu_list(have) : "?";
  started_.store(true, std::memory_order_release);

  const std::int64_t period = wall_period_.count();
  std::int64_t next = mono_ns() + period;
  std::uint32_t missed = 0;
  const auto count_late = [&](std::int64_t late_ns) {
    const std::int64_t periods = 1 + late_ns / period;
    missed = static_cast<std::uint32_t>(std::min<std::int64_t>(periods, std::numeric_limits<std::uint32_t>::max()));
    overruns_.fetch_add(1, std::memory_order_relaxed);
    missed_periods_.fetch_add(missed, std::memory_order_relaxed);
    if (late_ns > longest_stall_ns_.load(std::memory_order_relaxed)) longest_stall_ns_.store(late_ns, std::memory_order_relaxed);
  };
  if (cfg_.paced_by_tick) {
    // The DAQ's clock paces: each tick waits in its read for the next block. No host deadline;
    // a tick is late when it ran over 1.5 periods in all (the next blocks are then waiting).
    while (running_.load(std::memory_order_acquire)) {
      const std::int64_t start = mono_ns();
      tick_(missed);
      const std::int64_t done = mono_ns();
      compute_.add(std::chrono::nanoseconds(done - start));
      last_compute_ns_.store(done - start, std::memory_order_relaxed);
      ticks_.fetch_add(1, std::memory_order_relaxed);
      missed = 0;
      if (done - start > period + period / 2) count_late(done - start - period);
    }
    return;
  }
  while (running_.load(std::memory_order_acquire)) {
    const timespec ts = to_timespec(next);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    const std::int64_t wake = mono_ns();
    jitter_.add(std::chrono::nanoseconds(wake - next));
    tick_(missed);
    const std::int64_t done = mono_ns();
    compute_.add(std::chrono::nanoseconds(done - wake));
    last_compute_ns_.store(static_cast<std::int64_t>(done - wake), std::memory_order_relaxed);
    ticks_.fetch_add(1, std::memory_order_relaxed);
    next += period;
    // This tick ran into the next one's deadline: by how many periods? A whole-process stall
    // (SIGSTOP, swapping) lands here as one late tick whose lateness is the stall.
    missed = 0;
    if (done > next) {
      count_late(done - next);
      // Far behind (a stall): do not try to catch up with a burst of ticks; start afresh.
      if (done > next + 4 * period) next = done + period;
    }
  }
}

}  // namespace hasel::rig
