#pragma once
// Records runs without losing data: the loop pushes every tick's sample into a preallocated
// single-producer queue (never blocking, never allocating); this thread appends them to
// runs/<time>-<id>/state.csv and flushes at least every 50 ms, so after a kill -9 the file reads
// back whole but for at most its last 100 ms. meta.json is written when a run starts and
// rewritten with the final status when it ends.
//
// Which run a row belongs to, and how the run ended, come from the loop itself: every row carries
// the loop's run number, and the tick on which the rig leaves Running pushes an end marker with
// the outcome. So a run that faults on its first ticks is closed with its own fault, and one file
// never holds two runs, however late the service gets round to begin_run().
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <boost/lockfree/spsc_queue.hpp>
#include <cstdint>
#include <cstdio>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>

#include "hasel/control/tracking_metrics.h"

namespace hasel::service {

struct StateSample;

/// How a run ended, as the loop saw it on the tick the rig left Running.
/// How a run ended. kStopped: a client's Disarm (the rig ramps down); kInterrupted: shoulderd shut
/// down mid-run (SIGTERM), or the recorder stopped with the run open.
enum class RunEnd : std::uint8_t { kNone, kCompleted, kCancelled, kFault, kEStopped, kStopped, kInterrupted };

class Recorder {
 public:
  /// Writes what is queued every `flush_period` (service.recording_flush_s), and on drain().
  explicit Recorder(std::string runs_dir, std::chrono::duration<double> flush_period = std::chrono::milliseconds(50));
  ~Recorder();
  /// Starts the recorder's thread; first closes the runs a killed shoulderd left "running"
  /// (close_orphans).
  void start();
  /// Every run in the runs directory whose meta.json still says "running" is marked
  /// "interrupted", with a note. Returns how many. Only at start-up, before this process runs any.
  std::size_t close_orphans();
  /// Writes out what is queued; a run still open ends "interrupted".
  void stop();

  /// Non-loop thread: opens the directory of the loop's run `run` and writes meta.json (status
  /// "running"). Returns the run id ("<UTC time>-<n>"). The run's rows, queued since it started,
  /// are written from then on; its end marker closes it. The run's tracking metrics
  /// (control/tracking_metrics.h, the one definition shoulder-sim uses too) are accumulated over
  /// its rows, in `windows` of time since its first row, and written into meta.json at the end.
  /// Returns "" when the run cannot be recorded (full disk, runs directory gone or unwritable);
  /// then `error` says why, nothing is left open, and that run's rows are discarded as they come
  /// (never written into another run's file). Never throws: it runs on the fan-out and
  /// calibration threads, where an exception would end the process.
  std::string begin_run(std::uint32_t run, const std::string& meta_json_without_status,
                        const control::TrackingWindows& windows, std::string& error) noexcept;

  /// Loop thread: wait-free. The loop pushes every tick while Running (s.run set) and one end
  /// marker (s.run_end) on the tick the run ends.
  void push(const StateSample& s) noexcept;
  std::uint64_t dropped() const noexcept { return dropped_.load(); }
  /// Non-loop thread: writes out what is queued now (the recorder's thread does every 50 ms), and
  /// closes a run whose end marker is among it.
  void drain();
  /// The directory of the run being written, or "".
  std::string current_dir() const;
  /// The status the recorder gives `end` ("fault: <code>" takes the latched code).
  static std::string status_of(RunEnd end, std::string_view fault);

 private:
  struct File {
    std::string dir, meta;
    std::FILE* csv = nullptr;
    double t_first = -1.0;
    control::TrackingMetrics metrics;
    control::ConeBandErrors bands;  ///< the error by the reference's angle from rest (meta.json cone_bands)
  };
  void run();
  void write_pending_locked();  // mu_ held: the queue's one consumer at a time
  /// A row of state.csv; `measured`: also into the run's figures (not the end tick's row).
  void write_row_locked(File& f, const StateSample& s, bool measured);
  void measure_row_locked(File& f, const StateSample& s);
  void close_locked(File& f, const std::string& status);
  std::string runs_dir_;
  std::unique_ptr<boost::lockfree::spsc_queue<StateSample, boost::lockfree::capacity<65536>>> q_;
  std::atomic<bool> running_{false};
  std::atomic<std::uint64_t> dropped_{0};
  mutable std::mutex mu_;  // file state; never taken by the loop
  std::chrono::duration<double> flush_period_;
  std::mutex wake_mu_;  // the recorder thread's wait between flushes: stop() ends it at once
  std::condition_variable wake_;
  std::map<std::uint32_t, File> files_;  // begun and not yet closed, by the loop's run number
  std::uint32_t failed_up_to_ = 0;       // runs up to this one that could not be begun: their rows are dropped
  std::uint32_t current_ = 0;            // the run being written (0: none)
  int runs_ = 0;
  std::thread thread_;
};

}  // namespace hasel::service
