#pragma once
// DaqmxBackend's state, shared by the lifecycle (daqmx_backend.cpp) and the devices the loop uses
// (daqmx_devices.cpp). Private to drivers/daqmx.
#include <array>
#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "hasel/drivers/daqmx/daqmx_backend.h"

namespace hasel::drivers::daqmx {

/// One myDAQ's sensing task: its rig channels in task order and a block buffer, allocated once.
struct AiDevice {
  std::string name, product;
  TaskHandle task = nullptr;
  std::vector<std::size_t> channels;   ///< rig channel of each task channel
  std::vector<int16> buffer;           ///< [sample][task channel], room for a slip's extra sample
  std::uint64_t read = 0;              ///< samples per channel read since the task started
  bool slip = false;                   ///< the next block reads one extra sample and drops its oldest
};

/// One device's amplifier-input task (on-demand, no timing).
struct AoDevice {
  std::string name;
  std::atomic<TaskHandle> task{nullptr};  ///< also used by emergency_zero() from other threads
  TaskHandle taken = nullptr;             ///< clear_tasks(): the handle it took, until it clears it
  std::vector<std::size_t> channels;
};

/// One write through the output task handles (any thread): pins them against clear_tasks().
/// Sequentially consistent with the handles' exchange: a write either took its handle before
/// the exchange (and clear_tasks waits for it) or finds none.
struct OutputUse {
  explicit OutputUse(std::atomic<int>& n) noexcept : n_(n) { n_.fetch_add(1); }
  ~OutputUse() { n_.fetch_sub(1); }
  OutputUse(const OutputUse&) = delete;
  OutputUse& operator=(const OutputUse&) = delete;

 private:
  std::atomic<int>& n_;
};

/// The last error, for last_error() off the loop. Filled under try_lock: the loop never waits for
/// a reader; if one holds the lock the text is skipped (the count still moves).
struct ErrorSlot {
  int32 code = 0;
  ErrorKind kind = ErrorKind::kNone;
  std::array<char, 160> where{};
  std::array<char, 2048> text{};
};

class DaqmxDevices;

struct DaqmxBackend::Impl {
  explicit Impl(const DaqmxConfig& c, MotionCapture* m);
  ~Impl();

  // Lifecycle helpers (daqmx_backend.cpp). create_tasks throws IoError naming the key.
  void create_tasks();
  void clear_tasks() noexcept;
  bool start() noexcept;
  void fold_counters() noexcept;  ///< the devices' counters restart at 0: keep first_sample monotonic
  bool align_starts() noexcept;   ///< reads away the start gap from the devices that started first

  // Used by the devices (daqmx_devices.cpp). Any thread; never allocate.
  void note_error(int32 code, const char* operation, const char* device) noexcept;
  void note_custom(ErrorKind kind, const char* operation, const char* text) noexcept;
  /// A consequence of an error already noted (a read while the devices are down after a failed
  /// restart): counted, but the first error's text stays, so the next reset names the real cause.
  void note_consequence(ErrorKind kind, const char* operation, const char* text) noexcept;
  bool write_zero() noexcept;
  bool write_hv(bool on) noexcept;
  bool read_interlock() noexcept;
  void rescue_outputs() noexcept;

  DaqmxConfig cfg;
  std::unique_ptr<Library> lib;
  const Api* api = nullptr;
  std::vector<AiDevice> ai;
  std::vector<std::unique_ptr<AoDevice>> ao;
  std::atomic<TaskHandle> di_task{nullptr}, do_task{nullptr};
  /// Writes through the output handles in flight, from any thread (OutputUse): clear_tasks()
  /// takes the handles away, then waits for these to end before it clears the tasks.
  std::atomic<int> output_users{0};
  std::array<std::array<double, 4>, kNumChannels> poly{};
  double mean_gain_V = 0.0;
  std::uint64_t sample_base = 0;       ///< samples read before the last (re)start: first_sample stays monotonic
  bool configured = false, active = false;

  std::atomic<bool> forced_zero{false};
  std::atomic<bool> rescued{false};     ///< rescue_outputs() ran since the tasks were (re)created
  std::atomic<bool> hv_on{false};
  std::atomic<bool> interlock_closed{false};
  std::array<std::atomic<double>, kNumChannels> written_V{};

  mutable std::mutex err_mu;
  ErrorSlot err;
  std::atomic<std::uint64_t> err_count{0};
  std::atomic<std::uint64_t> err_count_at_start{0};  ///< err_count when the tasks last started
  std::atomic<ErrorKind> err_kind{ErrorKind::kNone};

  std::atomic<std::uint64_t> slips{0};
  std::atomic<long> skew{0}, peak_skew{0};
  std::atomic<long> start_gap{0};       ///< the devices' start offset at the last (re)start, samples

  MotionCapture* mocap = nullptr;
  std::unique_ptr<DaqmxDevices> devices;
};

}  // namespace hasel::drivers::daqmx
