#pragma once
// Records runs without losing data: the loop pushes every tick's sample into a preallocated
// single-producer queue (never blocking, never allocating); this thread appends them to
// runs/<time>-<id>/state.csv and flushes at least every 50 ms, so after a kill -9 the file reads
// back whole but for at most its last 100 ms. meta.json is written when a run starts and
// rewritten with the final status when it ends.
#include <atomic>
#include <boost/lockfree/spsc_queue.hpp>
#include <cstdio>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

namespace hasel::service {

struct StateSample;

class Recorder {
 public:
  explicit Recorder(std::string runs_dir);
  ~Recorder();
  void start();
  void stop();

  /// Non-loop thread: opens a new run directory and writes meta.json (status "running").
  /// Returns the run id ("<UTC time>-<n>"), or "" when the run cannot be recorded (full disk,
  /// runs directory gone or unwritable); then `error` says why, nothing is left open, and the
  /// samples the loop pushes for that run are discarded. Never throws: it runs on the fan-out
  /// and calibration threads, where an exception would end the process.
  /// The run's RMSE (reference and estimate against mocap) is accumulated over the rows from
  /// `lead_in_s` after its first and written into meta.json at the end.
  std::string begin_run(const std::string& meta_json_without_status, double lead_in_s, std::string& error) noexcept;
  /// After a failed begin_run, once the rig has left Running (no more samples of that run can
  /// come): drops what is queued, so the next run's file starts with the next run's first tick.
  void discard_pending() noexcept;
  /// Non-loop thread: drains, closes, rewrites meta.json with the final status.
  void end_run(const std::string& final_status);

  /// Loop thread: wait-free. The loop pushes every tick while Running; samples wait in the queue
  /// until begin_run() has opened the file, so none of the run's first ticks is lost.
  void push(const StateSample& s) noexcept;
  bool recording() const noexcept { return recording_.load(std::memory_order_acquire); }
  /// The last begin_run failed and discard_pending() has not been called since.
  bool failed() const noexcept { return failed_.load(std::memory_order_acquire); }
  std::uint64_t dropped() const noexcept { return dropped_.load(); }
  std::string current_dir() const;

 private:
  void run();
  void drain();
  void write_pending_locked();  // mu_ held: the queue's one consumer at a time
  void discard_locked() noexcept;  // mu_ held
  std::string runs_dir_;
  std::unique_ptr<boost::lockfree::spsc_queue<StateSample, boost::lockfree::capacity<65536>>> q_;
  std::atomic<bool> recording_{false}, running_{false};
  std::atomic<bool> failed_{false};  // the last begin_run failed; its samples are dropped, not written
  std::atomic<std::uint64_t> dropped_{0};
  mutable std::mutex mu_;  // file state; never taken by the loop
  std::FILE* csv_ = nullptr;
  std::string dir_, meta_;
  int runs_ = 0;
  double lead_in_s_ = 0.0, t_first_ = -1.0, se_ref_ = 0.0, se_est_ = 0.0;
  std::uint64_t n_measured_ = 0;
  std::thread thread_;
};

}  // namespace hasel::service
