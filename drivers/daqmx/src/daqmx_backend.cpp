#include "hasel/drivers/daqmx/daqmx_backend.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>
#include <utility>

#include "backend_impl.h"
#include "daqmx_devices.h"
#include "hasel/common/error.h"

namespace hasel::drivers::daqmx {

namespace {
template <std::size_t N>
void copy_text(std::array<char, N>& dst, const char* src) noexcept {
  std::snprintf(dst.data(), N, "%s", src != nullptr ? src : "");
}
}  // namespace

DaqmxBackend::Impl::Impl(const DaqmxConfig& c, MotionCapture* m) : cfg(c), mocap(m) {
  devices = std::make_unique<DaqmxDevices>(*this);
}

DaqmxBackend::Impl::~Impl() { clear_tasks(); }

void DaqmxBackend::Impl::note_error(int32 code, const char* operation, const char* device) noexcept {
  // DAQmx keeps the extended error text per thread: it must be fetched here, on the thread that
  // got the error. A fixed buffer on the stack; nothing of ours allocates.
  char text[2048] = {};
  if (api != nullptr && api->GetExtendedErrorInfo != nullptr) api->GetExtendedErrorInfo(text, sizeof text);
  char where[160];
  std::snprintf(where, sizeof where, "%s on %s", operation, device);
  const ErrorKind kind = classify(code);
  if (err_mu.try_lock()) {
    err.code = code;
    err.kind = kind;
    copy_text(err.where, where);
    copy_text(err.text, text);
    err_mu.unlock();
  }
  err_kind.store(kind, std::memory_order_release);
  err_count.fetch_add(1, std::memory_order_acq_rel);
}

void DaqmxBackend::Impl::note_custom(ErrorKind kind, const char* operation, const char* text) noexcept {
  if (err_mu.try_lock()) {
    err.code = 0;
    err.kind = kind;
    copy_text(err.where, operation);
    copy_text(err.text, text);
    err_mu.unlock();
  }
  err_kind.store(kind, std::memory_order_release);
  err_count.fetch_add(1, std::memory_order_acq_rel);
}

void DaqmxBackend::Impl::note_consequence(ErrorKind kind, const char* operation, const char* text) noexcept {
  if (err_kind.load(std::memory_order_acquire) == ErrorKind::kNone) {
    note_custom(kind, operation, text);
    return;
  }
  err_count.fetch_add(1, std::memory_order_acq_rel);
}

void DaqmxBackend::Impl::rescue_outputs() noexcept {
  // The output tasks' handles are gone (DAQmx answered "invalid task"), so 0 V and HV off cannot
  // be written through them. Drive the safe state through fresh, temporary tasks instead. This
  // allocates and blocks in the driver: it runs only on this failure path, once per episode (the
  // loop has already faulted), because leaving HV on is worse. recover() rebuilds the real tasks.
  if (api == nullptr || rescued.exchange(true)) return;
  try {
    TaskHandle t = nullptr;
    if (api->CreateTask("hasel_rescue_hv", &t) >= 0) {
      const uInt8 off = cfg.hv_enable.active_high ? 0 : 1;
      int32 n = 0;
      if (api->CreateDOChan(t, cfg.hv_enable.line.c_str(), "", kValChanForAllLines) >= 0)
        api->WriteDigitalLines(t, 1, 1, 0.01, kValGroupByChannel, &off, &n, nullptr);
      api->ClearTask(t);
    }
    for (std::size_t c = 0; c < kNumChannels; ++c) {
      t = nullptr;
      if (api->CreateTask("hasel_rescue_ao", &t) < 0) continue;
      const double r = cfg.channel[c].amplifier.input_range_V, zero = 0.0;
      int32 n = 0;
      if (api->CreateAOVoltageChan(t, cfg.channel[c].ao.c_str(), "", -r, r, kValVolts, nullptr) >= 0)
        api->WriteAnalogF64(t, 1, 1, 0.01, kValGroupByChannel, &zero, &n, nullptr);
      api->ClearTask(t);
    }
  } catch (...) {
  }
}

bool DaqmxBackend::Impl::write_zero() noexcept {
  if (api == nullptr) return false;
  const OutputUse use(output_users);
  bool ok = true, lost = false;
  for (const auto& d : ao) {
    const double zeros[kNumChannels] = {};
    int32 written = 0;
    // No handle: a restart has taken it, after driving the outputs to 0 V (clear_tasks), and
    // brings them up at 0 V. Nothing to write through, and nothing to rescue.
    const TaskHandle task = d->task.load();
    if (task == nullptr) {
      ok = false;
      for (const auto c : d->channels) written_V[c].store(0.0, std::memory_order_relaxed);
      continue;
    }
    const auto rc = api->WriteAnalogF64(task, 1, 1, 0.01, kValGroupByChannel, zeros, &written, nullptr);
    if (rc < 0) {
      note_error(rc, "DAQmxWriteAnalogF64 (0 V)", d->name.c_str());
      ok = false;
      lost = lost || classify(rc) == ErrorKind::kInvalidTask;
    }
    for (const auto c : d->channels) written_V[c].store(0.0, std::memory_order_relaxed);
  }
  if (lost) rescue_outputs();
  return ok;
}

bool DaqmxBackend::Impl::write_hv(bool on) noexcept {
  // Off is recorded first: if the write fails the line's state is unknown, and "on" must never be
  // believed then.
  if (!on) hv_on.store(false, std::memory_order_release);
  if (api == nullptr) return false;
  const uInt8 level = (on == cfg.hv_enable.active_high) ? 1 : 0;
  int32 written = 0;
  const OutputUse use(output_users);
  const TaskHandle task = do_task.load();
  if (task == nullptr) {
    // Taken by a restart (clear_tasks drove the line off first) or not yet created (start-up
    // drives it off through temporary tasks): off it is, on it cannot be.
    hv_on.store(false, std::memory_order_release);
    return false;
  }
  const auto rc = api->WriteDigitalLines(task, 1, 1, 0.01, kValGroupByChannel, &level, &written, nullptr);
  if (rc < 0) {
    note_error(rc, "DAQmxWriteDigitalLines (HV enable)", cfg.hv_enable.line.c_str());
    hv_on.store(false, std::memory_order_release);
    if (!on && classify(rc) == ErrorKind::kInvalidTask) rescue_outputs();
    return false;
  }
  if (on) hv_on.store(true, std::memory_order_release);
  return true;
}

bool DaqmxBackend::Impl::read_interlock() noexcept {
  if (api == nullptr) return false;
  uInt8 v = 0;
  int32 got = 0, bytes = 0;
  const auto rc = api->ReadDigitalLines(di_task.load(std::memory_order_acquire), 1, 0.01, kValGroupByChannel, &v, 1,
                                        &got, &bytes, nullptr);
  if (rc < 0 || got != 1) {
    if (rc < 0) note_error(rc, "DAQmxReadDigitalLines (interlock)", cfg.interlock.line.c_str());
    interlock_closed.store(false, std::memory_order_release);  // unreadable counts as open
    return false;
  }
  interlock_closed.store((v != 0) == cfg.interlock.active_high, std::memory_order_release);
  return true;
}

void DaqmxBackend::Impl::create_tasks() {
  rescued.store(false);
  // Every failure names the config key of what failed and carries DAQmx's own text.
  auto check = [&](int32 rc, const std::string& key, const std::string& value, const char* op) {
    if (rc >= 0) return;
    char text[2048] = {};
    api->GetExtendedErrorInfo(text, sizeof text);
    note_error(rc, op, value.c_str());
    throw IoError(field_message(key, value, std::string(op) + " failed (" + std::to_string(rc) + ", " +
                                                to_string(classify(rc)) + "): " + text));
  };
  const auto key_of = [](std::size_t c, const char* what) {
    return "daqmx.channels." + std::string(kChannelNames[c]) + "." + what;
  };
  const double range = cfg.ai_range_V;
  ai.clear();
  for (const auto& dev : cfg.ai_devices()) {
    AiDevice d;
    d.name = dev;
    for (std::size_t c = 0; c < kNumChannels; ++c)
      if (device_of(cfg.channel[c].ai) == dev) d.channels.push_back(c);
    const std::size_t c0 = d.channels.front();
    check(api->CreateTask(("hasel_ai_" + dev).c_str(), &d.task), key_of(c0, "ai"), cfg.channel[c0].ai, "DAQmxCreateTask");
    ai.push_back(std::move(d));
    auto& a = ai.back();
    for (const auto c : a.channels)
      check(api->CreateAIVoltageChan(a.task, cfg.channel[c].ai.c_str(), std::string(kChannelNames[c]).c_str(),
                                     kValCfgDefault, -range, range, kValVolts, nullptr),
            key_of(c, "ai"), cfg.channel[c].ai, "DAQmxCreateAIVoltageChan");
    check(api->CfgSampClkTiming(a.task, "", cfg.sample_rate_Hz, kValRising, kValContSamps, cfg.block_size()),
          "daqmx.sample_rate_Hz", std::to_string(cfg.sample_rate_Hz), "DAQmxCfgSampClkTiming");
    check(api->CfgInputBuffer(a.task, static_cast<uInt32>(std::lround(cfg.sample_rate_Hz * cfg.input_buffer_s))),
          "daqmx.input_buffer_s", std::to_string(cfg.input_buffer_s), "DAQmxCfgInputBuffer");
    for (const auto c : a.channels) {
      // The device's own code-to-volts polynomial for this channel and range.
      const std::string name(kChannelNames[c]);
      const int32 count = api->GetAIDevScalingCoeff(a.task, name.c_str(), nullptr, 0);
      check(count, key_of(c, "ai"), cfg.channel[c].ai, "DAQmxGetAIDevScalingCoeff");
      if (count < 2 || count > 4)
        throw IoError(field_message(key_of(c, "ai"), cfg.channel[c].ai,
                                    "the device reports " + std::to_string(count) +
                                        " scaling coefficients; 2 to 4 are supported"));
      std::array<double, 4> coeff{};
      check(api->GetAIDevScalingCoeff(a.task, name.c_str(), coeff.data(), static_cast<uInt32>(count)), key_of(c, "ai"),
            cfg.channel[c].ai, "DAQmxGetAIDevScalingCoeff");
      require(std::isfinite(coeff[1]) && coeff[1] > 0.0, key_of(c, "ai"), cfg.channel[c].ai,
              "the device's scaling gain is not a positive number");
      poly[c] = coeff;
    }
    char product[256] = {};
    if (api->GetDevProductType(dev.c_str(), product, sizeof product) >= 0) a.product = product;
    a.buffer.assign((cfg.block_size() + 1) * a.channels.size(), 0);  // + a slip's extra sample
  }
  mean_gain_V = 0.0;
  for (const auto& p : poly) mean_gain_V += p[1] / static_cast<double>(kNumChannels);

  // The AO devices are built once and live as long as the backend: emergency_zero() walks them
  // from any thread, also while a reset restarts the tasks. Regression (an outside test's review):
  // a restart rebuilt the vector under it, a segfault in write_zero() when an e-stop met a reset.
  // A restart recreates their tasks only.
  if (ao.empty())
    for (const auto& dev : cfg.ao_devices()) {
      auto d = std::make_unique<AoDevice>();
      d->name = dev;
      for (std::size_t c = 0; c < kNumChannels; ++c)
        if (device_of(cfg.channel[c].ao) == dev) d->channels.push_back(c);
      ao.push_back(std::move(d));
    }
  // An output task's handle is published only once its channels exist, so another thread's write
  // never reaches a half-built task; one that fails part-way is cleared here.
  const auto build = [&](const std::string& name, const std::string& key, const std::string& value, const auto& add) {
    TaskHandle t = nullptr;
    check(api->CreateTask(name.c_str(), &t), key, value, "DAQmxCreateTask");
    try {
      add(t);
    } catch (...) {
      api->ClearTask(t);
      throw;
    }
    return t;
  };
  for (auto& d : ao) {
    const std::size_t c0 = d->channels.front();
    d->task.store(build("hasel_ao_" + d->name, key_of(c0, "ao"), cfg.channel[c0].ao, [&](TaskHandle t) {
      for (const auto c : d->channels) {
        const double r = cfg.channel[c].amplifier.input_range_V;
        check(api->CreateAOVoltageChan(t, cfg.channel[c].ao.c_str(), std::string(kChannelNames[c]).c_str(), -r, r,
                                       kValVolts, nullptr),
              key_of(c, "ao"), cfg.channel[c].ao, "DAQmxCreateAOVoltageChan");
      }
    }));
  }
  di_task.store(build("hasel_interlock", "daqmx.interlock.line", cfg.interlock.line, [&](TaskHandle t) {
    check(api->CreateDIChan(t, cfg.interlock.line.c_str(), "interlock", kValChanForAllLines), "daqmx.interlock.line",
          cfg.interlock.line, "DAQmxCreateDIChan");
  }));
  do_task.store(build("hasel_hv_enable", "daqmx.hv_enable.line", cfg.hv_enable.line, [&](TaskHandle t) {
    check(api->CreateDOChan(t, cfg.hv_enable.line.c_str(), "hv_enable", kValChanForAllLines), "daqmx.hv_enable.line",
          cfg.hv_enable.line, "DAQmxCreateDOChan");
  }));
  // Outputs to their safe state before anything else can happen.
  if (!write_hv(false)) throw IoError(field_message("daqmx.hv_enable.line", cfg.hv_enable.line, "cannot be driven off"));
  if (!write_zero()) throw IoError("daqmx.channels: the amplifier inputs cannot be set to 0 V");
}

void DaqmxBackend::Impl::clear_tasks() noexcept {
  if (api == nullptr) return;
  // Safe state first, as far as the handles still reach. Before the first create_tasks (or after
  // one that failed before the HV-enable task) there is no handle to write through: whatever a
  // previous process left on the lines is driven off through temporary tasks, and no "invalid
  // task" is recorded for writes that never reached a task.
  if (do_task.load(std::memory_order_acquire) == nullptr) {
    rescue_outputs();
  } else {
    write_hv(false);
    write_zero();
  }
  for (auto& d : ai) {
    if (d.task != nullptr) {
      api->StopTask(d.task);
      api->ClearTask(d.task);
    }
    d.task = nullptr;
  }
  fold_counters();
  // The output handles out of other threads' reach first, then the writes that had already taken
  // one (an e-stop's drop) may finish, and only then are the tasks cleared: no DAQmx call ever
  // goes to a cleared handle (in the real driver, a use after free). Each such write is bounded
  // by its 10 ms DAQmx timeout. The outputs were driven to their safe state above.
  for (auto& d : ao) d->taken = d->task.exchange(nullptr);  // no allocation here: it is noexcept
  const TaskHandle do_taken = do_task.exchange(nullptr);
  while (output_users.load() != 0) std::this_thread::yield();
  for (auto& d : ao)
    if (auto task = std::exchange(d->taken, nullptr)) api->ClearTask(task);
  if (do_taken != nullptr) api->ClearTask(do_taken);
  if (auto task = di_task.exchange(nullptr)) api->ClearTask(task);  // the loop's alone
  active = false;
}

void DaqmxBackend::Impl::fold_counters() noexcept {
  if (!ai.empty()) sample_base += ai[0].read;
  for (auto& d : ai) {
    d.read = 0;
    d.slip = false;  // restarted together: aligned again
  }
  skew.store(0, std::memory_order_relaxed);
  peak_skew.store(0, std::memory_order_relaxed);
}

bool DaqmxBackend::Impl::start() noexcept {
  if (!write_hv(false) || !write_zero()) return false;
  for (auto& d : ai) {
    const auto rc = api->StartTask(d.task);
    if (rc < 0) {
      note_error(rc, "DAQmxStartTask", d.name.c_str());
      for (auto& s : ai) api->StopTask(s.task);
      return false;
    }
  }
  // A restart begins the devices' counters at 0; the block's first_sample carries on from where
  // it was, so the supervisor's stale-counter check sees it advance.
  fold_counters();
  if (!align_starts()) {
    for (auto& s : ai) api->StopTask(s.task);
    return false;
  }
  active = true;
  // What went wrong before this start is behind us: the tasks are fresh (needs_recovery()). An
  // interlock read that fails next counts against them.
  err_count_at_start.store(err_count.load(std::memory_order_acquire), std::memory_order_release);
  read_interlock();
  return true;
}

bool DaqmxBackend::Impl::align_starts() noexcept {
  // The devices' DAQmxStartTask calls run one after the other; over USB they can be milliseconds
  // apart, more than max_skew_samples (1 ms), and the first block's counter check would fault.
  // Each device's acquired count, taken right after the starts, says how much earlier it started
  // than the last one: its sample k was taken that many samples before the last device's sample
  // k. Reading (and dropping) the excess from the earlier devices lines their blocks up in time,
  // as the slips do for drift; a gap within slip_skew_samples is left to the slips. This blocks
  // at most until the dropped samples are read (they are acquired already), before the loop runs.
  std::array<long long, kNumChannels> total{};
  const std::size_t nd = std::min(ai.size(), total.size());
  long long lo = 0;
  for (std::size_t i = 0; i < nd; ++i) {
    uInt64 t = 0;
    const auto rc = api->GetReadTotalSampPerChanAcquired(ai[i].task, &t);
    if (rc < 0) {
      note_error(rc, "DAQmxGetReadTotalSampPerChanAcquired (start alignment)", ai[i].name.c_str());
      return false;
    }
    total[i] = static_cast<long long>(t);
    lo = i == 0 ? total[i] : std::min(lo, total[i]);
  }
  long long gap = 0;
  for (std::size_t i = 0; i < nd; ++i) gap = std::max(gap, total[i] - lo);
  start_gap.store(static_cast<long>(gap), std::memory_order_relaxed);
  if (gap <= cfg.slip_skew_samples) return true;
  for (std::size_t i = 0; i < nd; ++i) {
    auto& d = ai[i];
    const std::size_t chunk_max = d.buffer.size() / std::max<std::size_t>(d.channels.size(), 1);
    for (long long left = total[i] - lo; left > 0;) {
      const auto chunk = static_cast<std::size_t>(std::min<long long>(left, static_cast<long long>(chunk_max)));
      const double timeout_s = static_cast<double>(chunk) / cfg.sample_rate_Hz + cfg.read_margin_s;
      int32 got = 0;
      const auto rc = api->ReadBinaryI16(d.task, static_cast<int32>(chunk), timeout_s, kValGroupByScanNumber, d.buffer.data(),
                                         static_cast<uInt32>(d.buffer.size()), &got, nullptr);
      if (rc < 0 || got != static_cast<int32>(chunk)) {
        if (rc < 0) note_error(rc, "DAQmxReadBinaryI16 (start alignment)", d.name.c_str());
        else note_custom(ErrorKind::kOther, "DAQmxReadBinaryI16 (start alignment)", "a short read");
        return false;
      }
      d.read += chunk;
      left -= static_cast<long long>(chunk);
    }
  }
  return true;
}

DaqmxBackend::DaqmxBackend(const DaqmxConfig& cfg, MotionCapture* mocap) : impl_(std::make_unique<Impl>(cfg, mocap)) {}

DaqmxBackend::~DaqmxBackend() = default;

void DaqmxBackend::configure() {
  auto& b = *impl_;
  validate(b.cfg);
  if (!b.lib) {
    b.lib = std::make_unique<Library>(b.cfg.library, "daqmx.library");
    b.api = &b.lib->api();
  }
  b.clear_tasks();
  b.configured = false;
  try {
    b.create_tasks();
  } catch (...) {
    b.clear_tasks();
    throw;
  }
  b.configured = true;
}

bool DaqmxBackend::activate() {
  auto& b = *impl_;
  if (!b.configured) {
    b.note_custom(ErrorKind::kInvalidTask, "activate", "not configured");
    return false;
  }
  if (b.active) return true;
  return b.start();
}

void DaqmxBackend::deactivate() noexcept {
  auto& b = *impl_;
  if (b.api == nullptr) return;
  b.write_hv(false);
  b.write_zero();
  for (auto& d : b.ai)
    if (d.task != nullptr) b.api->StopTask(d.task);
  b.active = false;
}

bool DaqmxBackend::recover() {
  auto& b = *impl_;
  if (b.api == nullptr) return false;
  b.clear_tasks();
  b.configured = false;
  try {
    b.create_tasks();
  } catch (const Error& e) {
    b.clear_tasks();
    b.note_custom(ErrorKind::kOther, "recover", e.what());
    return false;
  }
  b.configured = true;
  return b.start();
}

std::string DaqmxBackend::last_error() const {
  const auto& b = *impl_;
  std::lock_guard<std::mutex> lock(b.err_mu);
  if (b.err.kind == ErrorKind::kNone) return {};
  std::string s = std::string(b.err.where.data()) + ": ";
  if (b.err.code != 0) s += "DAQmx " + std::string(b.err.code < 0 ? "error " : "warning ") + std::to_string(b.err.code) + ", ";
  s += std::string(to_string(b.err.kind)) + ": " + b.err.text.data();
  return s;
}

SensingDaq& DaqmxBackend::daq() { return impl_->devices->daq; }
AmplifierOutputs& DaqmxBackend::amplifiers() { return impl_->devices->amps; }
MotionCapture& DaqmxBackend::mocap() { return impl_->mocap != nullptr ? *impl_->mocap : impl_->devices->no_mocap; }
InterlockInput& DaqmxBackend::interlock() { return impl_->devices->interlock; }
HvEnableOutput& DaqmxBackend::hv_enable() { return impl_->devices->hv; }
const DaqmxConfig& DaqmxBackend::config() const { return impl_->cfg; }
bool DaqmxBackend::needs_recovery() const noexcept {
  return impl_->err_count.load(std::memory_order_acquire) != impl_->err_count_at_start.load(std::memory_order_acquire);
}
std::uint64_t DaqmxBackend::error_count() const noexcept { return impl_->err_count.load(std::memory_order_acquire); }
ErrorKind DaqmxBackend::last_error_kind() const noexcept { return impl_->err_kind.load(std::memory_order_acquire); }
ClockAlignment DaqmxBackend::clock_alignment() const noexcept {
  return {impl_->slips.load(std::memory_order_relaxed), impl_->skew.load(std::memory_order_relaxed),
          impl_->peak_skew.load(std::memory_order_relaxed), impl_->start_gap.load(std::memory_order_relaxed)};
}

BackendInfo DaqmxBackend::info() const {
  const auto& b = *impl_;
  BackendInfo i;
  i.name = "daqmx";
  i.pacing = LoopPacing::kDaqClock;
  i.excitation_nominal_Hz = b.cfg.excitation_frequency_Hz;
  std::vector<std::string> names = b.cfg.ai_devices();
  for (const auto& d : b.cfg.ao_devices())
    if (std::find(names.begin(), names.end(), d) == names.end()) names.push_back(d);
  for (const auto& n : names) {
    DeviceInfo d;
    d.name = n;
    for (std::size_t c = 0; c < kNumChannels; ++c) {
      const auto& ch = b.cfg.channel[c];
      if (device_of(ch.ai) == n) d.role += (d.role.empty() ? "" : ", ") + ch.ai + " <- " + std::string(kChannelNames[c]) + " sensing";
      if (device_of(ch.ao) == n) d.role += (d.role.empty() ? "" : ", ") + ch.ao + " -> " + ch.amplifier.model + " (" + std::string(kChannelNames[c]) + ")";
    }
    if (device_of(b.cfg.interlock.line) == n) d.role += (d.role.empty() ? "" : ", ") + b.cfg.interlock.line + " <- interlock";
    if (device_of(b.cfg.hv_enable.line) == n) d.role += (d.role.empty() ? "" : ", ") + b.cfg.hv_enable.line + " -> HV enable";
    for (const auto& a : b.ai)
      if (a.name == n) d.description = a.product;
    if (d.description.empty()) d.description = b.configured ? "NI-DAQmx device" : "not opened";
    i.devices.push_back(std::move(d));
  }
  for (std::size_t c = 0; c < kNumChannels; ++c) i.amplifiers[c] = b.cfg.channel[c].amplifier;
  if (b.ai.size() > 1) i.clock_alignment = clock_alignment();
  return i;
}

}  // namespace hasel::drivers::daqmx
