// A fake NI-DAQmx C library for tests without hardware (issue 12, section 5). It exports the C
// functions drivers/daqmx calls, with the signatures of drivers/daqmx/daqmx_api.h, and runs the
// project's simulated rig behind them: AO writes drive the simulated amplifiers, the HV-enable
// line gates them, and AI reads return the simulated sensing circuits' codes. Switches for
// errors come from a control file (FAKE_NIDAQMX_CONTROL); docs/HARDWARE.md documents them and
// tests/fake_nidaqmx/README.md lists them.
//
// Wiring (fixed, matches config/paper-rig-daqmx.yaml's placeholders): device i of
// FAKE_NIDAQMX_DEVICES (default "myDAQ1,myDAQ2") has ai0/ai1 and ao0/ao1 on simulated channels
// 2i and 2i+1 (phi1, phi2 on the first; theta1, theta2 on the second). Every DI line reads the
// interlock (1 = closed); every DO line is the HV enable (1 = on).
//
// Clocks: by default every device samples on the rig's (the generator's) time base, like one
// shared clock. `drift DEV PPM` makes DEV's sample clock run PPM fast (or slow, negative), as two
// myDAQs' independent crystals do: its counter gains on the other's and its samples fall between
// the rig's. Free-running, a virtual clock stands in for the host's: a read advances it to when the
// reading device's clock has taken the block, so counters diverge without the test taking time.
//
// Motion capture (FAKE_NIDAQMX_QTM_PORT, a base port; 0 picks free ones): the simulated rig's
// cameras are served as a Qualisys QTM RT server on 127.0.0.1 (drivers/sim SimQtmCameras, the
// server shoulderd's simulated QTM and qtm-sim use), so shoulderd on this fake reads them with its
// real QTM client (mocap.source qtm), as it would a lab's QTM. The cameras report in a lab frame
// (kLabR_MR, kLabP_MR_mm below: tests/integration/fake-daqmx-rig.yaml has the inverse as R_RM,
// p_RM_mm). Each AI read offers the frames the rig's cameras captured meanwhile.
// FAKE_NIDAQMX_QTM_PORT_FILE names a file the chosen base port is written to.
//
// Line states for tests in another process (FAKE_NIDAQMX_STATUS names a file): rewritten at every
// change of the HV enable line or of the interlock as read, with the first device's AI read
// position (samples) at each edge, so a test can tell whether HV enable dropped before the next
// block was read (the same tick) after the interlock was first read open.
#include <sys/stat.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "hasel/drivers/daqmx/daqmx_api.h"
#include "hasel/drivers/sim/sim_qtm_cameras.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/safety/output_stage.h"

#define FAKE_EXPORT extern "C" __attribute__((visibility("default")))

namespace {
using namespace hasel::drivers::daqmx;
using Clock = std::chrono::steady_clock;
namespace sim = hasel::drivers::sim;

/// The control file's state. The file is the whole state: a switch not in it is off.
struct Switches {
  bool free_run = false, timeout = false, overflow = false, interlock_open = false, invalidate = false;
  std::set<std::string> removed;               ///< device names
  std::set<std::string> stuck;                 ///< physical AI channels
  std::map<std::string, double> dc_V;          ///< physical AI channel -> constant volts
  std::map<std::string, long long> skew;       ///< device -> acquired-counter offset, samples
  std::map<std::string, double> drift_ppm;     ///< device -> its sample clock's error, ppm (+ = fast)
  std::map<std::string, long long> start_delay;  ///< device -> its StartTask takes this many samples longer
  long long clear_delay_ms = 0;  ///< each DAQmxClearTask of an AI task takes this long (a slow USB restart)
  long long fail_delay_ms = 0;   ///< a read of an overflowed task takes this long to fail (the driver's own time)
};

// Where the fake's rig hangs in the simulated lab (the cameras' frame, z up): 1.2 m up, turned
// 90 degrees about z, as config/sim-rig-qtm.yaml's simulated lab: a QTM's frame is never the rig's.
const Eigen::Matrix3d kLabR_MR = (Eigen::Matrix3d() << 0, -1, 0, 1, 0, 0, 0, 0, 1).finished();
const Eigen::Vector3d kLabP_MR_mm(400, -250, 1200);

enum class Kind { kNone, kAI, kAO, kDI, kDO };

struct Chan {
  std::string physical;  ///< "myDAQ1/ai0"
  std::string name;      ///< name assigned (or the physical name)
  int device = -1;
  int sim_channel = -1;  ///< AI/AO: the simulated rig's channel
};

struct Task {
  std::uint64_t generation = 0;
  std::string name;
  Kind kind = Kind::kNone;
  std::vector<Chan> chans;
  double rate_Hz = 0.0;
  std::uint64_t buffer = 0;
  bool running = false, overflowed = false;
  std::uint64_t start_sample = 0;  ///< the simulated rig's sample index at StartTask
  std::uint64_t read = 0;          ///< samples per channel read since StartTask
  Clock::time_point t0;
  // The task's own sample clock against the rig's (the generator's) time, both counted from
  // StartTask: its sample k is taken at rig time anchor_tau + (k - anchor_k) / (1 + ppm 1e-6),
  // in rig samples. A drift change re-anchors at the present, so the counter never jumps.
  double ppm = 0.0, anchor_tau = 0.0, anchor_k = 0.0;
  double k_at(double tau) const { return anchor_k + (tau - anchor_tau) * (1.0 + ppm * 1e-6); }
  double tau_of(double k) const { return anchor_tau + (k - anchor_k) / (1.0 + ppm * 1e-6); }
};

constexpr std::size_t kRingBlocks = 64;

class Fake {
 public:
  Fake() : rig_(sim::SimRigParams::paper_defaults(1)), stage_(rig_.amplifiers(), stage_config()) {
    const char* devs = std::getenv("FAKE_NIDAQMX_DEVICES");
    std::stringstream ss(devs != nullptr && *devs != '\0' ? devs : "myDAQ1,myDAQ2");
    for (std::string d; std::getline(ss, d, ',');)
      if (!d.empty()) devices_.push_back(d);
    const char* fr = std::getenv("FAKE_NIDAQMX_FREE_RUN");
    env_free_run_ = fr != nullptr && std::string(fr) == "1";
    rig_.daq().allocate(block_);
    vpc_ = 2.0 * rig_.params().sensing.adc_range_V / std::ldexp(1.0, rig_.params().sensing.adc_bits);
    ring_.assign(kRingBlocks * block_.num_samples * hasel::kNumChannels, 0);
    rig_.amplifiers().emergency_zero();  // HV enable starts off
    start_cameras();
    write_status();  // HV enable off, the interlock closed: before the first task exists
    for (std::size_t i = 0; i < hasel::kNumChannels; ++i) {
      // The device's scaling polynomial, distinct per channel, with a real offset and a square
      // term, so a backend that assumed a linear volts-per-code would read the wrong volts.
      const double g = vpc_ * (1.0 + 0.002 * static_cast<double>(i));
      coeff_[i] = {0.004 * static_cast<double>(i + 1) - 0.006, g, 1.0e-12 * static_cast<double>(i + 1), 0.0};
    }
  }

  std::mutex mu;

  int32 fail(int32 code, const std::string& what) {
    // A restart that fails (a device still unplugged) ends its window: what follows is no restart.
    if (restarting_ && std::this_thread::get_id() == restart_tid_) restarting_ = false;
    thread_error_ = "fake NI-DAQmx: " + what + "\nStatus Code: " + std::to_string(code);
    return code;
  }

  // ---- tasks ----
  int32 create_task(const char* name, TaskHandle* out) {
    if (out == nullptr) return fail(-200220, "DAQmxCreateTask: no task handle pointer");
    const auto id = next_id_++;
    Task t;
    t.generation = generation_;
    t.name = name != nullptr ? name : "";
    tasks_[id] = t;
    *out = reinterpret_cast<TaskHandle>(id);
    return 0;
  }
  /// The task behind a handle, or an error code (invalid task, removed device).
  int32 task(TaskHandle h, Task*& out, const char* op) {
    apply_control();
    note_call(false);
    return lookup(h, out, op);
  }
  /// Another thread's call inside a restart window. A write of the safe state (0 V, HV enable
  /// off) is the e-stop's emergency path, which may come from any thread at any time (it never
  /// waits for a restart): counted apart, as safe_writes_during_restart.
  void note_call(bool safe_write) {
    if (!restarting_ || std::this_thread::get_id() == restart_tid_) return;
    ++(safe_write ? safe_writes_during_restart_ : calls_during_restart_);
  }
  int32 lookup(TaskHandle h, Task*& out, const char* op) {
    const auto id = reinterpret_cast<std::uintptr_t>(h);
    const auto it = tasks_.find(id);
    // A call on a handle after its DAQmxClearTask: the real driver may have freed what it points
    // to (ids are never reused here, so every such call is seen and counted).
    if (id >= 0x1000 && id < next_id_ && it == tasks_.end()) ++cleared_handle_calls_;
    if (h == nullptr || it == tasks_.end() || it->second.generation != generation_)
      return fail(kErrInvalidTask, std::string(op) + ": the task specified is invalid or does not exist (it may have been cleared)");
    out = &it->second;
    for (const auto& c : out->chans)
      if (sw_.removed.count(devices_[static_cast<std::size_t>(c.device)]))
        return fail(kErrDevCannotBeAccessed, std::string(op) + ": device " + devices_[static_cast<std::size_t>(c.device)] +
                                                 " cannot be accessed: it is no longer present in the system (task " + out->name + ")");
    return 0;
  }
  int32 clear(TaskHandle h, std::unique_lock<std::mutex>& lock) {
    apply_control();
    // A restart window opens with the first AI task cleared and closes when the AI tasks all run
    // again (start()). Any other thread's DAQmx call inside it is counted (calls_during_restart
    // in the status file): the loop must leave the devices to the thread restarting them.
    if (const auto f = tasks_.find(reinterpret_cast<std::uintptr_t>(h)); f != tasks_.end() && f->second.kind == Kind::kAI) {
      if (!restarting_) {
        restarting_ = true;
        restart_tid_ = std::this_thread::get_id();
      }
      if (sw_.clear_delay_ms > 0) {
        lock.unlock();
        std::this_thread::sleep_for(std::chrono::milliseconds(sw_.clear_delay_ms));
        lock.lock();
      }
    }
    const auto it = tasks_.find(reinterpret_cast<std::uintptr_t>(h));
    if (it == tasks_.end() || it->second.generation != generation_)
      return fail(kErrInvalidTask, "DAQmxClearTask: the task specified is invalid or does not exist");
    tasks_.erase(it);
    return 0;
  }
  int32 start(TaskHandle h, std::unique_lock<std::mutex>& lock) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxStartTask")) return rc;
    // Free-running, the fake keeps a virtual clock (now_): a task starts at the present.
    auto start_sample = std::max(produced_, static_cast<std::uint64_t>(std::ceil(now_)));
    // `start_delay DEV N`: the call takes N samples longer before DEV's clock starts (USB): its
    // samples begin N rig samples later, and a device started before it has N more acquired.
    // On the host clock the call sleeps, and the samples begin as late as the sleep really took.
    if (const long long delay = start_delay_of(*t, sw_); delay > 0 && t->kind == Kind::kAI && t->rate_Hz > 0.0) {
      if (!(env_free_run_ || sw_.free_run)) {
        const double rate = t->rate_Hz;
        const auto began = Clock::now();
        lock.unlock();
        std::this_thread::sleep_for(std::chrono::duration<double>(static_cast<double>(delay) / rate));
        lock.lock();
        if (const auto rc = lookup(h, t, "DAQmxStartTask")) return rc;
        start_sample += static_cast<std::uint64_t>(std::llround(std::chrono::duration<double>(Clock::now() - began).count() * rate));
      } else {
        start_sample += static_cast<std::uint64_t>(delay);
      }
    }
    t->running = true;
    t->overflowed = false;
    t->read = 0;
    t->start_sample = start_sample;
    now_ = std::max(now_, static_cast<double>(t->start_sample));
    t->t0 = Clock::now();
    t->anchor_tau = t->anchor_k = 0.0;
    t->ppm = drift_of(*t, sw_);
    if (restarting_ && t->kind == Kind::kAI && running_ai_tasks() == live_ai_tasks()) {
      restarting_ = false;
      write_status();
    }
    return 0;
  }
  int32 stop(TaskHandle h) {
    Task* t = nullptr;
    const auto rc = task(h, t, "DAQmxStopTask");
    if (t != nullptr) t->running = false;
    return rc;
  }

  // ---- channels ----
  int32 add_chan(TaskHandle h, const char* physical, const char* name, Kind kind, const char* op) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, op)) return rc;
    const std::string p = physical != nullptr ? physical : "";
    const std::string dev = p.substr(0, p.find('/'));
    const auto d = std::find(devices_.begin(), devices_.end(), dev);
    if (d == devices_.end() || sw_.removed.count(dev))
      return fail(kErrDevCannotBeAccessed, std::string(op) + ": device " + dev + " cannot be accessed or does not exist");
    Chan c;
    c.physical = p;
    c.name = name != nullptr && *name != '\0' ? name : p;
    c.device = static_cast<int>(d - devices_.begin());
    if (kind == Kind::kAI || kind == Kind::kAO) {
      const std::string tail = p.substr(dev.size() + 1);
      const std::string prefix = kind == Kind::kAI ? "ai" : "ao";
      if (tail != prefix + "0" && tail != prefix + "1")
        return fail(kErrPhysicalChanDoesNotExist, std::string(op) + ": physical channel " + p + " does not exist (a myDAQ has " +
                                                      prefix + "0 and " + prefix + "1)");
      c.sim_channel = 2 * c.device + (tail.back() - '0');
      if (c.sim_channel >= static_cast<int>(hasel::kNumChannels))
        return fail(kErrPhysicalChanDoesNotExist, std::string(op) + ": " + p + " is not wired to the simulated rig");
    }
    if (kind == Kind::kDI || kind == Kind::kDO) {
      // A myDAQ's DIO: port0/line0 to port0/line7. Before, the fake took any name (port0/line9,
      // port1/line0) and read the interlock from it, where DAQmx refuses the channel.
      const std::string tail = p.substr(dev.size() + 1);
      if (tail.size() != 11 || tail.rfind("port0/line", 0) != 0 || tail[10] < '0' || tail[10] > '7')
        return fail(kErrPhysicalChanDoesNotExist, std::string(op) + ": physical channel " + p +
                                                      " does not exist (a myDAQ has port0/line0 to port0/line7)");
    }
    if (t->kind != Kind::kNone && t->kind != kind) return fail(-200559, std::string(op) + ": a task holds one kind of channel");
    t->kind = kind;
    t->chans.push_back(c);
    return 0;
  }
  int32 timing(TaskHandle h, double rate, std::uint64_t samps) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxCfgSampClkTiming")) return rc;
    if (t->kind != Kind::kAI || rate <= 0.0 || rate > 200000.0)
      return fail(-200077, "DAQmxCfgSampClkTiming: rate " + std::to_string(rate) + " is not supported (myDAQ AI: up to 200 kS/s)");
    t->rate_Hz = rate;
    t->buffer = std::max<std::uint64_t>(t->buffer, samps);
    return 0;
  }
  int32 input_buffer(TaskHandle h, uInt32 n) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxCfgInputBuffer")) return rc;
    t->buffer = n;
    return 0;
  }
  int32 scaling(TaskHandle h, const char* channel, float64* data, uInt32 size) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxGetAIDevScalingCoeff")) return rc;
    for (const auto& c : t->chans) {
      if (c.name != (channel != nullptr ? channel : "") && c.physical != (channel != nullptr ? channel : "")) continue;
      if (data == nullptr || size == 0) return 4;  // the C reference: NULL/0 returns the size needed
      for (uInt32 i = 0; i < std::min<uInt32>(size, 4); ++i) data[i] = coeff_[static_cast<std::size_t>(c.sim_channel)][i];
      return 0;
    }
    return fail(-200486, "DAQmxGetAIDevScalingCoeff: channel " + std::string(channel != nullptr ? channel : "") + " is not in the task");
  }

  // ---- analog in ----
  int32 read_i16(TaskHandle h, int32 n, double timeout_s, bool32 fill, int16* out, uInt32 size, int32* got,
                 std::unique_lock<std::mutex>& lock) {
    if (got != nullptr) *got = 0;
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxReadBinaryI16")) return keep_rig_moving(rc);
    if (t->kind != Kind::kAI || !t->running) return fail(-200473, "DAQmxReadBinaryI16: the task is not running");
    const std::size_t m = t->chans.size();
    if (n <= 0 || static_cast<std::size_t>(n) * m > size) return fail(-200229, "DAQmxReadBinaryI16: the read buffer is too small");
    if (sw_.overflow) t->overflowed = true;
    if (t->overflowed && sw_.fail_delay_ms > 0) {
      lock.unlock();
      std::this_thread::sleep_for(std::chrono::milliseconds(sw_.fail_delay_ms));
      lock.lock();
      if (const auto rc = lookup(h, t, "DAQmxReadBinaryI16")) return keep_rig_moving(rc);
    }
    if (t->overflowed)
      return keep_rig_moving(fail(kErrSamplesNoLongerAvailable, "DAQmxReadBinaryI16: attempted to read samples that are no longer available; "
                                                "the acquisition overwrote them (task " + t->name + ", read position " +
                                                std::to_string(t->read) + ")"));
    const bool free_run = env_free_run_ || sw_.free_run;
    if (sw_.timeout || !free_run) {
      // The sample clock: samples exist once the host clock says they were taken.
      const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
      for (;;) {
        if (!sw_.timeout && (free_run || acquired(*t) >= t->read + static_cast<std::uint64_t>(n))) break;
        if (Clock::now() >= deadline)
          return keep_rig_moving(fail(kErrSamplesNotYetAvailable, "DAQmxReadBinaryI16: wait timed out before the requested samples were available (task " +
                                                      t->name + ", " + std::to_string(n) + " samples, timeout " + std::to_string(timeout_s) + " s)"));
        // Sleep until the block is due (or the deadline), without the lock: the other threads'
        // calls (the emergency path's writes) go on meanwhile.
        auto wake = deadline;
        if (!sw_.timeout && !free_run)
          wake = std::min(wake, t->t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
                                           t->tau_of(static_cast<double>(t->read + static_cast<std::uint64_t>(n))) / t->rate_Hz)));
        lock.unlock();
        std::this_thread::sleep_until(wake);
        lock.lock();
        if (const auto rc = lookup(h, t, "DAQmxReadBinaryI16")) return keep_rig_moving(rc);  // it may have been cleared meanwhile
      }
      if (!free_run && acquired(*t) - t->read > t->buffer) {
        t->overflowed = true;
        return fail(kErrSamplesNoLongerAvailable, "DAQmxReadBinaryI16: the input buffer (" + std::to_string(t->buffer) +
                                                      " samples) overflowed; the samples are no longer available");
      }
    }
    // Free-running, the read "waits" in virtual time: the clock moves on to when this task's
    // clock has taken the block's last sample (a slow device's read moves it furthest).
    if (free_run) now_ = std::max(now_, static_cast<double>(t->start_sample) + t->tau_of(static_cast<double>(t->read + static_cast<std::uint64_t>(n))));
    // The rig times of the block's samples: a task whose clock drifts samples the rig between
    // its samples (interpolated; exact rig samples without drift).
    const double tau0 = static_cast<double>(t->start_sample) + t->tau_of(static_cast<double>(t->read));
    const double tau_last = static_cast<double>(t->start_sample) + t->tau_of(static_cast<double>(t->read + static_cast<std::uint64_t>(n) - 1));
    const auto first = static_cast<std::uint64_t>(std::floor(tau0));
    const std::size_t ns = block_.num_samples;
    while (produced_ < static_cast<std::uint64_t>(std::floor(tau_last)) + 3) produce();
    if (cams_) cams_->offer_captures(rig_);  // the frames the cameras took while the rig moved on
    anchor_time_ = Clock::now();  // where the rig is on the host clock, for keep_rig_moving()
    anchor_sample_ = produced_;
    anchored_ = true;
    if (first + kRingBlocks * ns < produced_) {
      t->overflowed = true;
      return fail(kErrSamplesNoLongerAvailable, "DAQmxReadBinaryI16: samples no longer available (the fake's ring)");
    }
    for (std::size_t k = 0; k < m; ++k) {
      const auto& c = t->chans[k];
      const auto sc = static_cast<std::size_t>(c.sim_channel);
      const auto dc = sw_.dc_V.find(c.physical);
      const bool stuck = sw_.stuck.count(c.physical) > 0;
      auto& frozen = frozen_[c.physical];
      if (!stuck) frozen.clear();
      if (stuck && frozen.empty()) {
        frozen.resize(static_cast<std::size_t>(n));
        for (int32 s = 0; s < n; ++s) frozen[static_cast<std::size_t>(s)] = code_at(sample_tau(*t, s), sc, dc);
      }
      for (int32 s = 0; s < n; ++s) {
        const auto v = stuck ? frozen[static_cast<std::size_t>(s) % frozen.size()] : code_at(sample_tau(*t, s), sc, dc);
        const auto idx = fill == kValGroupByScanNumber ? static_cast<std::size_t>(s) * m + k : k * static_cast<std::size_t>(n) + static_cast<std::size_t>(s);
        out[idx] = v;
      }
    }
    t->read += static_cast<std::uint64_t>(n);
    if (got != nullptr) *got = n;
    return 0;
  }
  int32 total_acquired(TaskHandle h, uInt64* data) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxGetReadTotalSampPerChanAcquired")) return rc;
    long long skew = 0;
    if (!t->chans.empty()) {
      const auto s = sw_.skew.find(devices_[static_cast<std::size_t>(t->chans[0].device)]);
      if (s != sw_.skew.end()) skew = s->second;
    }
    const long long base = static_cast<long long>(acquired(*t));
    *data = static_cast<uInt64>(std::max(0LL, base + skew));
    return 0;
  }

  // ---- analog out, digital lines ----
  int32 write_ao(TaskHandle h, int32 n, bool32 layout, const float64* v) {
    Task* t = nullptr;
    apply_control();
    if (const auto rc = lookup(h, t, "DAQmxWriteAnalogF64")) {
      note_call(false);
      return rc;
    }
    note_call(std::all_of(t->chans.begin(), t->chans.end(), [&](const Chan& c) { return v[&c - t->chans.data()] == 0.0; }));
    if (t->kind != Kind::kAO || n != 1) return fail(-200524, "DAQmxWriteAnalogF64: the fake supports on-demand AO, one sample");
    (void)layout;
    for (std::size_t k = 0; k < t->chans.size(); ++k) {
      if (!std::isfinite(v[k]) || std::abs(v[k]) > 10.0)
        return fail(-200561, "DAQmxWriteAnalogF64: " + std::to_string(v[k]) + " V is outside the channel's range");
      ao_V_[static_cast<std::size_t>(t->chans[k].sim_channel)] = v[k];
      ao_by_name_[t->chans[k].physical] = v[k];
    }
    drive_rig();
    return 0;
  }
  int32 read_di(TaskHandle h, uInt8* out, uInt32 size, int32* got, int32* bytes) {
    Task* t = nullptr;
    if (const auto rc = task(h, t, "DAQmxReadDigitalLines")) return rc;
    if (t->kind != Kind::kDI || size < 1) return fail(-200229, "DAQmxReadDigitalLines: not a DI task or no room");
    out[0] = sw_.interlock_open ? 0 : 1;
    if (sw_.interlock_open != interlock_read_open_) {
      interlock_read_open_ = sw_.interlock_open;
      (interlock_read_open_ ? interlock_open_at_ : interlock_closed_at_) = first_device_read();
      write_status();
    }
    if (got != nullptr) *got = 1;
    if (bytes != nullptr) *bytes = 1;
    return 0;
  }
  int32 write_do(TaskHandle h, const uInt8* v) {
    Task* t = nullptr;
    apply_control();
    if (const auto rc = lookup(h, t, "DAQmxWriteDigitalLines")) {
      note_call(false);
      return rc;
    }
    note_call(v[0] == 0);  // the fake's rig: HV on while the line is high
    if (t->kind != Kind::kDO) return fail(-200524, "DAQmxWriteDigitalLines: not a DO task");
    for (const auto& c : t->chans) do_by_name_[c.physical] = v[0] != 0;
    const bool was = hv_enable_;
    hv_enable_ = v[0] != 0;
    if (was != hv_enable_) {
      (hv_enable_ ? hv_on_at_ : hv_off_at_) = first_device_read();
      ++hv_edges_;
      write_status();
    }
    if (hv_enable_) rig_.amplifiers().release_emergency();
    else rig_.amplifiers().emergency_zero();
    return 0;
  }
  int32 product(const char* dev, char* out, uInt32 size) {
    const std::string d = dev != nullptr ? dev : "";
    if (std::find(devices_.begin(), devices_.end(), d) == devices_.end() || sw_.removed.count(d))
      return fail(kErrDevCannotBeAccessed, "DAQmxGetDevProductType: device " + d + " cannot be accessed");
    std::snprintf(out, size, "%s", "NI myDAQ (fake)");
    return 0;
  }
  int32 extended(char* out, uInt32 size) {
    if (out == nullptr || size == 0) return static_cast<int32>(thread_error_.size() + 1);
    std::snprintf(out, size, "%s", thread_error_.c_str());
    return 0;
  }

  // ---- observation for tests ----
  // A removed myDAQ is unpowered (USB): its outputs read 0 V / low.
  bool removed(const std::string& physical) const { return sw_.removed.count(physical.substr(0, physical.find('/'))) > 0; }
  double ao_volts(const char* physical) {
    if (physical != nullptr && removed(physical)) return 0.0;
    const auto it = ao_by_name_.find(physical != nullptr ? physical : "");
    return it == ao_by_name_.end() ? std::nan("") : it->second;
  }
  int do_line(const char* physical) {
    if (physical != nullptr && removed(physical)) return 0;
    const auto it = do_by_name_.find(physical != nullptr ? physical : "");
    return it == do_by_name_.end() ? -1 : (it->second ? 1 : 0);
  }
  double hv_kV(int ch) { return rig_.truth().hv_kV[static_cast<std::size_t>(ch)]; }
  int live_ai_tasks() const {
    int n = 0;
    for (const auto& [id, t] : tasks_) n += t.kind == Kind::kAI && t.generation == generation_ ? 1 : 0;
    return n;
  }
  int running_ai_tasks() {
    int n = 0;
    for (const auto& [id, t] : tasks_) n += t.kind == Kind::kAI && t.running && t.generation == generation_ ? 1 : 0;
    return n;
  }
  /// The rig time (in rig samples) of the next sample the device's running AI task will read:
  /// two devices whose blocks are aligned give the same value. NaN if it has no running task.
  long long cleared_handle_calls() const { return cleared_handle_calls_; }
  double ai_time(const char* device) {
    for (const auto& [id, t] : tasks_) {
      if (t.kind != Kind::kAI || !t.running || t.generation != generation_ || t.chans.empty()) continue;
      if (devices_[static_cast<std::size_t>(t.chans[0].device)] != (device != nullptr ? device : "")) continue;
      return static_cast<double>(t.start_sample) + t.tau_of(static_cast<double>(t.read));
    }
    return std::nan("");
  }
  int live_tasks() {
    int n = 0;
    for (const auto& [id, t] : tasks_) n += t.generation == generation_ ? 1 : 0;
    return n;
  }

 private:
  static hasel::safety::OutputConfig stage_config() {
    // Only a way in to the simulated amplifiers (their write takes the pipeline's pass-key): the
    // fake's own limits are the compiled-in ceiling and no slew limit to speak of. The backend
    // under test, not this, is what the supervisor limits.
    hasel::safety::OutputConfig c;
    for (auto& ch : c.channel) ch = {hasel::safety::kHardCeiling_kV, 1e9};
    return c;
  }
  /// The rig's time since the task started, in rig samples: the host clock's, or free-running
  /// the virtual clock's.
  double rig_elapsed(const Task& t, bool free_run) const {
    if (free_run) return now_ - static_cast<double>(t.start_sample);
    return std::chrono::duration<double>(Clock::now() - t.t0).count() * t.rate_Hz;
  }
  /// Samples the task's own clock has taken (the slack absorbs rounding at a block's end).
  std::uint64_t acquired(const Task& t) const {
    const double k = t.k_at(rig_elapsed(t, env_free_run_ || sw_.free_run));
    return k > 0.0 ? static_cast<std::uint64_t>(k + 1e-6) : 0;
  }
  double sample_tau(const Task& t, int32 s) const {
    return static_cast<double>(t.start_sample) + t.tau_of(static_cast<double>(t.read + static_cast<std::uint64_t>(s)));
  }
  long long start_delay_of(const Task& t, const Switches& s) const {
    if (t.kind != Kind::kAI || t.chans.empty()) return 0;
    const auto it = s.start_delay.find(devices_[static_cast<std::size_t>(t.chans[0].device)]);
    return it == s.start_delay.end() ? 0 : it->second;
  }
  /// Samples the first device's running AI task has read: the fake's count of blocks (ticks),
  /// -1 with no running task.
  long long first_device_read() const {
    for (const auto& [id, t] : tasks_)
      if (t.kind == Kind::kAI && t.running && t.generation == generation_ && !t.chans.empty() && t.chans[0].device == 0)
        return static_cast<long long>(t.read);
    return -1;
  }
  /// FAKE_NIDAQMX_STATUS: the lines' states, rewritten whole (write, then rename: a reader never
  /// sees half a file). Only at an edge, never per block.
  void write_status() const {
    const char* path = std::getenv("FAKE_NIDAQMX_STATUS");
    if (path == nullptr || *path == '\0') return;
    const std::string tmp = std::string(path) + ".tmp";
    {
      std::ofstream out(tmp, std::ios::trunc);
      out << "hv_enable " << (hv_enable_ ? 1 : 0) << "\n"
          << "hv_edges " << hv_edges_ << "\n"
          << "hv_on_at_read " << hv_on_at_ << "\n"
          << "hv_off_at_read " << hv_off_at_ << "\n"
          << "interlock " << (interlock_read_open_ ? "open" : "closed") << "\n"
          << "interlock_open_at_read " << interlock_open_at_ << "\n"
          << "interlock_closed_at_read " << interlock_closed_at_ << "\n"
          << "sample_rate_Hz " << first_rate_Hz() << "\n"
          << "calls_during_restart " << calls_during_restart_ << "\n"
          << "safe_writes_during_restart " << safe_writes_during_restart_ << "\n"
          << "cleared_handle_calls " << cleared_handle_calls_ << "\n";
    }
    std::rename(tmp.c_str(), path);
  }
  double first_rate_Hz() const {
    for (const auto& [id, t] : tasks_)
      if (t.kind == Kind::kAI && t.generation == generation_ && !t.chans.empty() && t.chans[0].device == 0) return t.rate_Hz;
    return 0.0;
  }
  void start_cameras() {
    const char* port = std::getenv("FAKE_NIDAQMX_QTM_PORT");
    if (port == nullptr || *port == '\0') return;
    char* end = nullptr;
    const long base = std::strtol(port, &end, 10);
    if (*end != '\0' || base < 0 || base > 65533) {
      std::fprintf(stderr, "fake NI-DAQmx: FAKE_NIDAQMX_QTM_PORT=%s: not a base port (0..65533); no QTM\n", port);
      return;
    }
    sim::SimQtmCamerasConfig k;
    k.server.base_port = static_cast<std::uint16_t>(base);
    k.server.rate_Hz = rig_.params().mocap.rate_Hz;
    k.R_MR = kLabR_MR;
    k.p_MR_mm = kLabP_MR_mm;
    try {
      cams_ = std::make_unique<sim::SimQtmCameras>(k);
      cams_->start();
    } catch (const std::exception& e) {  // a C library: nothing may escape
      std::fprintf(stderr, "fake NI-DAQmx: the simulated QTM cannot start on base port %ld: %s\n", base, e.what());
      cams_.reset();
      return;
    }
    const int chosen = cams_->server().little_endian_port() - 1;
    std::fprintf(stderr, "fake NI-DAQmx: the rig's cameras as a QTM on 127.0.0.1, base port %d\n", chosen);
    if (const char* f = std::getenv("FAKE_NIDAQMX_QTM_PORT_FILE"); f != nullptr && *f != '\0') {
      const std::string tmp = std::string(f) + ".tmp";
      std::ofstream(tmp, std::ios::trunc) << chosen << "\n";
      std::rename(tmp.c_str(), f);
    }
  }
  double drift_of(const Task& t, const Switches& s) const {
    if (t.kind != Kind::kAI || t.chans.empty()) return 0.0;
    const auto it = s.drift_ppm.find(devices_[static_cast<std::size_t>(t.chans[0].device)]);
    return it == s.drift_ppm.end() ? 0.0 : it->second;
  }
  void drive_rig() {
    hasel::PerChannel kV{};
    for (std::size_t c = 0; c < hasel::kNumChannels; ++c)
      kV[c] = ao_V_[c] * rig_.amplifiers().info(static_cast<hasel::Channel>(c)).gain_V_per_V * 1e-3;
    stage_.apply(kV, true);
  }
  /// A read that fails (an overflowed, removed or invalid task, a timeout) still lets the rig move
  /// on to the host clock's present: the real arm does not stop with the DAQ, nor do the cameras
  /// or QTM's stream. Before, the plant moved only as reads took its samples, so while reads
  /// failed the fake's cameras stood still and its QTM link timed out and reconnected over and
  /// over (an outside test). Free-running (virtual time) there is no present to move on to.
  int32 keep_rig_moving(int32 rc) {
    if (env_free_run_ || sw_.free_run || !anchored_) return rc;
    const double elapsed_s = std::chrono::duration<double>(Clock::now() - anchor_time_).count();
    const auto present = anchor_sample_ + static_cast<std::uint64_t>(elapsed_s * block_.sample_rate_Hz);
    // At most 2 s of the rig per call (the lock is held): a long stop catches up over a few reads.
    for (int k = 0; k < 400 && produced_ + block_.num_samples <= present; ++k) produce();
    if (cams_) cams_->offer_captures(rig_);
    return rc;
  }
  void produce() {
    rig_.daq().read_block(block_);
    const std::size_t ns = block_.num_samples;
    const std::size_t slot = static_cast<std::size_t>((produced_ / ns) % kRingBlocks);
    std::copy(block_.codes.begin(), block_.codes.begin() + static_cast<long>(ns * hasel::kNumChannels),
              ring_.begin() + static_cast<long>(slot * ns * hasel::kNumChannels));
    produced_ += ns;
  }
  double ring_V(std::uint64_t sample, std::size_t ch) const {
    const std::size_t ns = block_.num_samples;
    const std::size_t slot = static_cast<std::size_t>((sample / ns) % kRingBlocks);
    return ring_[(slot * ns + sample % ns) * hasel::kNumChannels + ch] * vpc_;
  }
  /// The signal at rig time `tau` (rig samples). Between rig samples: 4-point Lagrange
  /// interpolation. (Linear interpolation attenuates the 2 kHz carrier by p(1-p) w^2/2, up to
  /// 0.012 %, with p the fraction between rig samples: a drifting device's p sweeps 0..1 once per
  /// slip, so its slipped blocks would sit at one p and read a different amplitude. The cubic's
  /// error is ~w^4/24, 4e-8.)
  double rig_V_at(double tau, std::size_t ch) const {
    const double i0 = std::floor(tau), p = tau - i0;
    const auto s0 = static_cast<std::uint64_t>(i0);
    if (p == 0.0) return ring_V(s0, ch);
    if (s0 == 0) return (1.0 - p) * ring_V(0, ch) + p * ring_V(1, ch);
    const double wm = -p * (p - 1.0) * (p - 2.0) / 6.0, w0 = (p + 1.0) * (p - 1.0) * (p - 2.0) / 2.0,
                 w1 = -(p + 1.0) * p * (p - 2.0) / 2.0, w2 = (p + 1.0) * p * (p - 1.0) / 6.0;
    return wm * ring_V(s0 - 1, ch) + w0 * ring_V(s0, ch) + w1 * ring_V(s0 + 1, ch) + w2 * ring_V(s0 + 2, ch);
  }
  /// The code the device reads at rig time `tau`.
  int16 code_at(double tau, std::size_t ch, std::map<std::string, double>::const_iterator dc) {
    const double v = dc != sw_.dc_V.end() ? dc->second : rig_V_at(tau, ch);
    // The device's polynomial inverted by Newton's method: the code whose scaled value is v.
    const auto& c = coeff_[ch];
    double x = (v - c[0]) / c[1];
    for (int i = 0; i < 3; ++i) x -= (c[0] + x * (c[1] + x * (c[2] + x * c[3])) - v) / (c[1] + x * (2 * c[2] + 3 * x * c[3]));
    return static_cast<int16>(std::clamp(std::lround(x), -32768L, 32767L));
  }
  /// The control file is read again only when it may have changed: every DAQmx call comes here
  /// (a dozen a tick), and opening and parsing a file on the loop thread 2000 times a second put
  /// the file system's latency into the loop's (a real DAQmx does no file I/O). A stat costs no
  /// allocation and touches no inode. Unchanged means the same inode, size and mtime, and an mtime
  /// older than the file system's timestamp granularity (a rewrite within it can keep the mtime).
  bool control_unchanged(const char* path) {
    struct stat st {};
    const bool exists = ::stat(path, &st) == 0;
    const auto mtime_ns = exists ? static_cast<long long>(st.st_mtim.tv_sec) * 1'000'000'000LL + st.st_mtim.tv_nsec : -1LL;
    const auto key = std::make_tuple(exists, exists ? st.st_ino : 0, exists ? st.st_size : 0, mtime_ns);
    timespec now{};
    clock_gettime(CLOCK_REALTIME, &now);
    const auto now_ns = static_cast<long long>(now.tv_sec) * 1'000'000'000LL + now.tv_nsec;
    const bool settled = !exists || now_ns - mtime_ns > 100'000'000LL;  // 100 ms: coarse clocks and NFS alike
    const bool same = control_key_ == key && settled;
    control_key_ = key;
    return same;
  }
  void apply_control() {
    const char* path = std::getenv("FAKE_NIDAQMX_CONTROL");
    if (path != nullptr && *path != '\0' && control_read_ && control_unchanged(path)) return;
    control_read_ = true;
    Switches s;
    if (path != nullptr && *path != '\0') {
      std::ifstream in(path);
      for (std::string line; std::getline(in, line);) {
        if (const auto h = line.find('#'); h != std::string::npos) line.resize(h);
        std::istringstream ls(line);
        std::string word, a, b;
        if (!(ls >> word)) continue;
        ls >> a >> b;
        if (word == "free_run") s.free_run = true;
        else if (word == "timeout") s.timeout = true;
        else if (word == "overflow") s.overflow = true;
        else if (word == "invalidate") s.invalidate = true;
        else if (word == "interlock") s.interlock_open = a == "open";
        else if (word == "remove") s.removed.insert(a);
        else if (word == "stuck") s.stuck.insert(a);
        else if (word == "dc") s.dc_V[a] = std::atof(b.c_str());
        else if (word == "skew") s.skew[a] = std::atoll(b.c_str());
        else if (word == "clear_delay_ms") {
          const long long n = std::atoll(a.c_str());
          if (n >= 0 && n <= 10'000) s.clear_delay_ms = n;
          else std::fprintf(stderr, "fake NI-DAQmx: %s: clear_delay_ms %s: must be within 0..10000; ignored\n", path, a.c_str());
        }
        else if (word == "fail_delay_ms") {
          const long long n = std::atoll(a.c_str());
          if (n >= 0 && n <= 10'000) s.fail_delay_ms = n;
          else std::fprintf(stderr, "fake NI-DAQmx: %s: fail_delay_ms %s: must be within 0..10000; ignored\n", path, a.c_str());
        }
        else if (word == "start_delay") {
          const long long n = std::atoll(b.c_str());
          if (n >= 0 && n <= 10'000'000) s.start_delay[a] = n;
          else std::fprintf(stderr, "fake NI-DAQmx: %s: start_delay %s %s: samples must be within 0..1e7; ignored\n", path, a.c_str(), b.c_str());
        }
        else if (word == "drift") {
          const double ppm = std::atof(b.c_str());
          if (std::isfinite(ppm) && std::abs(ppm) < 1e5) s.drift_ppm[a] = ppm;
          else std::fprintf(stderr, "fake NI-DAQmx: %s: drift %s %s: ppm must be within +-100000; ignored\n", path, a.c_str(), b.c_str());
        }
        else std::fprintf(stderr, "fake NI-DAQmx: %s: unknown switch '%s' ignored\n", path, word.c_str());
      }
    }
    // Invalidation is an edge: the tasks that existed when the line appeared die; new ones live.
    if (s.invalidate && !sw_.invalidate) ++generation_;
    // A drift change re-anchors each running task's clock at the present: its counter goes on
    // from where it was, at the new rate.
    const bool free_run = env_free_run_ || s.free_run;
    for (auto& [id, t] : tasks_) {
      const double ppm = drift_of(t, s);
      if (ppm == t.ppm) continue;
      if (t.running) {
        const double tau = rig_elapsed(t, free_run);
        t.anchor_k = t.k_at(tau);
        t.anchor_tau = tau;
      }
      t.ppm = ppm;
    }
    sw_ = std::move(s);
  }

  std::tuple<bool, ino_t, off_t, long long> control_key_{};  ///< the control file as last read
  bool control_read_ = false;
  bool restarting_ = false;              ///< a restart window (clear()): AI tasks cleared, not yet all running
  std::thread::id restart_tid_;          ///< the thread restarting
  long long cleared_handle_calls_ = 0;   ///< calls on a handle after its DAQmxClearTask
  long long calls_during_restart_ = 0;
  long long safe_writes_during_restart_ = 0;  ///< of those, the safe state's writes (an e-stop's)   ///< other threads' calls inside a restart window
  sim::SimRig rig_;
  hasel::safety::OutputStage stage_;
  hasel::drivers::SensingBlock block_;
  std::vector<int16> ring_;
  double vpc_ = 0.0;  ///< the simulated ADC's volts per code
  std::uint64_t produced_ = 0;
  Clock::time_point anchor_time_{};  // the last good read: the host time ...
  std::uint64_t anchor_sample_ = 0;  // ... and the rig sample it had produced to
  bool anchored_ = false;
  double now_ = 0.0;  ///< free-running: the virtual clock, rig samples
  std::array<std::array<double, 4>, hasel::kNumChannels> coeff_{};
  std::vector<std::string> devices_;
  bool env_free_run_ = false;
  std::map<std::uintptr_t, Task> tasks_;
  std::uintptr_t next_id_ = 0x1000;
  std::uint64_t generation_ = 1;
  Switches sw_;
  hasel::PerChannel ao_V_{};
  std::map<std::string, double> ao_by_name_;
  std::map<std::string, bool> do_by_name_;
  std::map<std::string, std::vector<int16>> frozen_;
  bool hv_enable_ = false;
  // FAKE_NIDAQMX_STATUS's edges, in the first device's AI read position (samples).
  bool interlock_read_open_ = false;
  long long hv_on_at_ = -1, hv_off_at_ = -1, interlock_open_at_ = -1, interlock_closed_at_ = -1;
  std::uint64_t hv_edges_ = 0;
  // Declared last: destroyed first, so the server's I/O thread is gone before the rig.
  std::unique_ptr<sim::SimQtmCameras> cams_;
  static thread_local std::string thread_error_;
};
thread_local std::string Fake::thread_error_;

Fake& fake() {
  static Fake f;
  return f;
}
}  // namespace

// The C API. Each takes the one lock: DAQmx is callable from any thread.
#define LOCKED std::unique_lock<std::mutex> lock(fake().mu)

FAKE_EXPORT int32 DAQmxCreateTask(const char taskName[], TaskHandle* taskHandle) { LOCKED; return fake().create_task(taskName, taskHandle); }
FAKE_EXPORT int32 DAQmxStartTask(TaskHandle t) { LOCKED; return fake().start(t, lock); }
FAKE_EXPORT int32 DAQmxStopTask(TaskHandle t) { LOCKED; return fake().stop(t); }
FAKE_EXPORT int32 DAQmxClearTask(TaskHandle t) { LOCKED; return fake().clear(t, lock); }
FAKE_EXPORT int32 DAQmxCreateAIVoltageChan(TaskHandle t, const char physicalChannel[], const char nameToAssignToChannel[],
                                           int32, float64, float64, int32, const char[]) {
  LOCKED;
  return fake().add_chan(t, physicalChannel, nameToAssignToChannel, Kind::kAI, "DAQmxCreateAIVoltageChan");
}
FAKE_EXPORT int32 DAQmxCreateAOVoltageChan(TaskHandle t, const char physicalChannel[], const char nameToAssignToChannel[],
                                           float64, float64, int32, const char[]) {
  LOCKED;
  return fake().add_chan(t, physicalChannel, nameToAssignToChannel, Kind::kAO, "DAQmxCreateAOVoltageChan");
}
FAKE_EXPORT int32 DAQmxCreateDIChan(TaskHandle t, const char lines[], const char name[], int32) {
  LOCKED;
  return fake().add_chan(t, lines, name, Kind::kDI, "DAQmxCreateDIChan");
}
FAKE_EXPORT int32 DAQmxCreateDOChan(TaskHandle t, const char lines[], const char name[], int32) {
  LOCKED;
  return fake().add_chan(t, lines, name, Kind::kDO, "DAQmxCreateDOChan");
}
FAKE_EXPORT int32 DAQmxCfgSampClkTiming(TaskHandle t, const char[], float64 rate, int32, int32, uInt64 samps) {
  LOCKED;
  return fake().timing(t, rate, samps);
}
FAKE_EXPORT int32 DAQmxCfgInputBuffer(TaskHandle t, uInt32 n) { LOCKED; return fake().input_buffer(t, n); }
FAKE_EXPORT int32 DAQmxReadBinaryI16(TaskHandle t, int32 n, float64 timeout, bool32 fill, int16 readArray[], uInt32 size,
                                     int32* got, bool32*) {
  LOCKED;
  return fake().read_i16(t, n, timeout, fill, readArray, size, got, lock);
}
FAKE_EXPORT int32 DAQmxGetAIDevScalingCoeff(TaskHandle t, const char channel[], float64* data, uInt32 size) {
  LOCKED;
  return fake().scaling(t, channel, data, size);
}
FAKE_EXPORT int32 DAQmxGetReadTotalSampPerChanAcquired(TaskHandle t, uInt64* data) { LOCKED; return fake().total_acquired(t, data); }
FAKE_EXPORT int32 DAQmxWriteAnalogF64(TaskHandle t, int32 n, bool32, float64, bool32 layout, const float64 v[], int32* written,
                                      bool32*) {
  LOCKED;
  const auto rc = fake().write_ao(t, n, layout, v);
  if (written != nullptr) *written = rc == 0 ? n : 0;
  return rc;
}
FAKE_EXPORT int32 DAQmxReadDigitalLines(TaskHandle t, int32, float64, bool32, uInt8 readArray[], uInt32 size, int32* got,
                                        int32* bytes, bool32*) {
  LOCKED;
  return fake().read_di(t, readArray, size, got, bytes);
}
FAKE_EXPORT int32 DAQmxWriteDigitalLines(TaskHandle t, int32 n, bool32, float64, bool32, const uInt8 v[], int32* written, bool32*) {
  LOCKED;
  const auto rc = fake().write_do(t, v);
  if (written != nullptr) *written = rc == 0 ? n : 0;
  return rc;
}
FAKE_EXPORT int32 DAQmxGetExtendedErrorInfo(char errorString[], uInt32 bufferSize) { LOCKED; return fake().extended(errorString, bufferSize); }
FAKE_EXPORT int32 DAQmxGetDevProductType(const char device[], char* data, uInt32 bufferSize) {
  LOCKED;
  return fake().product(device, data, bufferSize);
}

// Observation for the tests (not DAQmx functions).
FAKE_EXPORT double fake_nidaqmx_ao_volts(const char* physical) { LOCKED; return fake().ao_volts(physical); }
FAKE_EXPORT int fake_nidaqmx_do_line(const char* physical) { LOCKED; return fake().do_line(physical); }
FAKE_EXPORT double fake_nidaqmx_hv_kV(int channel) { LOCKED; return fake().hv_kV(channel); }
FAKE_EXPORT int fake_nidaqmx_running_ai_tasks() { LOCKED; return fake().running_ai_tasks(); }
FAKE_EXPORT int fake_nidaqmx_live_tasks() { LOCKED; return fake().live_tasks(); }
FAKE_EXPORT double fake_nidaqmx_ai_time(const char* device) { LOCKED; return fake().ai_time(device); }
FAKE_EXPORT long long fake_nidaqmx_cleared_handle_calls() { LOCKED; return fake().cleared_handle_calls(); }

// The declarations in daqmx_api.h and these definitions must agree.
static_assert(std::is_same_v<decltype(&DAQmxReadBinaryI16), ReadBinaryI16Fn>);
static_assert(std::is_same_v<decltype(&DAQmxCreateAIVoltageChan), CreateAIVoltageChanFn>);
static_assert(std::is_same_v<decltype(&DAQmxCreateAOVoltageChan), CreateAOVoltageChanFn>);
static_assert(std::is_same_v<decltype(&DAQmxCfgSampClkTiming), CfgSampClkTimingFn>);
static_assert(std::is_same_v<decltype(&DAQmxWriteAnalogF64), WriteAnalogF64Fn>);
static_assert(std::is_same_v<decltype(&DAQmxReadDigitalLines), ReadDigitalLinesFn>);
static_assert(std::is_same_v<decltype(&DAQmxWriteDigitalLines), WriteDigitalLinesFn>);
static_assert(std::is_same_v<decltype(&DAQmxGetAIDevScalingCoeff), GetAIDevScalingCoeffFn>);
static_assert(std::is_same_v<decltype(&DAQmxGetReadTotalSampPerChanAcquired), GetReadTotalSampPerChanAcquiredFn>);
static_assert(std::is_same_v<decltype(&DAQmxCreateTask), CreateTaskFn>);
static_assert(std::is_same_v<decltype(&DAQmxStartTask), TaskFn>);
static_assert(std::is_same_v<decltype(&DAQmxCreateDIChan), CreateDigitalChanFn>);
static_assert(std::is_same_v<decltype(&DAQmxCfgInputBuffer), CfgInputBufferFn>);
static_assert(std::is_same_v<decltype(&DAQmxGetExtendedErrorInfo), GetExtendedErrorInfoFn>);
static_assert(std::is_same_v<decltype(&DAQmxGetDevProductType), GetDevProductTypeFn>);
