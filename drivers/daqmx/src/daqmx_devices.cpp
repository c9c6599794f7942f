#include "daqmx_devices.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <numbers>

namespace hasel::drivers::daqmx {

// Clock drift and sample slips. The two myDAQs run on independent crystals (a myDAQ can neither
// import nor export a sample clock), so one takes ~10-20 samples a second more than the other
// (50-100 ppm at 200 kS/s): reading equal blocks from both, the fast one's blocks fall further and
// further behind in time. Each block the backlogs (acquired - read) are compared; a device whose
// backlog exceeds the smallest by more than slip_skew_samples is behind in time, and its next read
// takes n + 1 samples and drops the oldest. Drift moves the skew by ~0.1 sample per block; a slip
// takes one, so the blocks stay within slip_skew_samples + 1 samples of each other.
//
// Why a slip leaves the sensing amplitude alone: the dropped sample lies before the block, so
// every block the front end sees is n contiguous samples of its device's clock, as without a
// slip. What changes is where the block starts against the lock-in's tracked carrier (which
// the front end follows in the first device's samples): one sample, 3.6 degrees of the 2 kHz carrier, for that
// device's channels from then on (and the drift itself turns that phase by 0.36 degrees a block in
// between). The lock-in takes the magnitude of I and Q over whole carrier periods, sqrt(I^2 + Q^2),
// which does not depend on the carrier's phase against the reference: a constant phase offset
// within a block changes the angle, not the amplitude. (A phase-sensitive detector that took I
// alone would lose 1 - cos(3.6 deg) = 0.2 % per sample of skew; a reference-free tracker sees a
// 3.6 degree step per slip, well inside the +-0.5 % detuning it follows.) The drift itself, slips
// or not, puts a device's carrier |e| off the tracked carrier in its own samples (the tracker
// follows the four channels together, across both devices' clocks): the I/Q sums' image
// term then leaks up to |e|/2 of the amplitude, 5e-5 at 100 ppm, as a generator detuned by as much
// would. tests/daqmx/daqmx_drift_test.cpp checks slipped blocks' amplitudes against their
// neighbours' and the devices' amplitude ratio against a run without drift.
//
// Skew vs a jump: slips absorb at most one sample per block (200 samples a second, 1000 ppm: ten
// times a crystal's error). A spread beyond max_skew_samples cannot be drift: a device stalled or
// stopped, restarted on its own or lost a block. That stays an error (daq_error), never slipped.
DaqStatus DaqmxSensing::read_block(SensingBlock& out) {
  const std::size_t n = block_size();
  if (out.codes.size() < n * kNumChannels) return DaqStatus::kError;
  if (!b_.active || b_.api == nullptr) {
    b_.note_consequence(ErrorKind::kInvalidTask, "read_block", "the DAQ is not active (activate() or recover() first)");
    return DaqStatus::kError;
  }
  const Api& api = *b_.api;
  // The block's first sample in the first device's count (a slipped read's dropped sample is not
  // in the block: the excitation phase below follows the samples that are).
  const std::uint64_t first = b_.sample_base + b_.ai[0].read + (b_.ai[0].slip ? 1 : 0);
  // 1. One block from each device, one sample more from a device that slips. The first read waits
  // on the sample clock (the loop's pacing); the others find theirs ready or nearly so (same rate,
  // started together).
  for (auto& d : b_.ai) {
    const std::size_t want = n + (d.slip ? 1 : 0);
    const double timeout_s = static_cast<double>(want) / b_.cfg.sample_rate_Hz + b_.cfg.read_margin_s;
    int32 got = 0;
    const auto rc = api.ReadBinaryI16(d.task, static_cast<int32>(want), timeout_s, kValGroupByScanNumber, d.buffer.data(),
                                      static_cast<uInt32>(d.buffer.size()), &got, nullptr);
    if (rc < 0) {
      b_.note_error(rc, "DAQmxReadBinaryI16", d.name.c_str());
      return classify(rc) == ErrorKind::kTimeout ? DaqStatus::kTimeout : DaqStatus::kError;
    }
    if (rc > 0) b_.note_error(rc, "DAQmxReadBinaryI16", d.name.c_str());  // a warning: the data is good
    if (got != static_cast<int32>(want)) {
      b_.note_custom(ErrorKind::kOther, "DAQmxReadBinaryI16", "a short block: fewer samples than asked for");
      return DaqStatus::kError;
    }
    d.read += want;
  }
  std::uint64_t slipped = 0;
  for (const auto& d : b_.ai) slipped += d.slip ? 1 : 0;
  if (slipped != 0) b_.slips.fetch_add(slipped, std::memory_order_relaxed);
  // 2. The devices' sample counters against each other. Each has acquired `total` and we have
  // read `read` of them (this block included); a larger backlog means that device's blocks are
  // older. The spread is drift (slipped below) or, beyond max_skew_samples, a fault.
  std::array<long long, kNumChannels> backlog{};  // one AI device per channel at most
  const std::size_t nd = std::min(b_.ai.size(), backlog.size());
  long long lo = 0, hi = 0;
  for (std::size_t i = 0; i < nd; ++i) {
    auto& d = b_.ai[i];
    uInt64 total = 0;
    const auto rc = api.GetReadTotalSampPerChanAcquired(d.task, &total);
    if (rc < 0) {
      b_.note_error(rc, "DAQmxGetReadTotalSampPerChanAcquired", d.name.c_str());
      return DaqStatus::kError;
    }
    backlog[i] = static_cast<long long>(total) - static_cast<long long>(d.read);
    lo = i == 0 ? backlog[i] : std::min(lo, backlog[i]);
    hi = i == 0 ? backlog[i] : std::max(hi, backlog[i]);
  }
  const long long spread = hi - lo;
  b_.skew.store(static_cast<long>(spread), std::memory_order_relaxed);
  if (spread > b_.peak_skew.load(std::memory_order_relaxed)) b_.peak_skew.store(static_cast<long>(spread), std::memory_order_relaxed);
  if (spread > b_.cfg.max_skew_samples) {
    std::size_t ahead = 0, behind = 0;
    for (std::size_t i = 0; i < nd; ++i) {
      if (backlog[i] == hi) behind = i;
      if (backlog[i] == lo) ahead = i;
    }
    char msg[320];
    std::snprintf(msg, sizeof msg,
                  "sample counters disagree: %s has %lld samples waiting, %s %lld: a jump of %lld samples (max skew %ld), "
                  "not clock drift (slips absorb one sample per block): a device stalled, restarted or lost samples",
                  b_.ai[behind].name.c_str(), backlog[behind], b_.ai[ahead].name.c_str(), backlog[ahead], spread,
                  b_.cfg.max_skew_samples);
    b_.note_custom(ErrorKind::kOther, "sample counter check", msg);
    for (auto& d : b_.ai) d.slip = false;  // nothing to slip towards: recover() restarts the tasks
    return DaqStatus::kError;
  }
  // 3. Scatter the devices' interleaved samples into the block's [sample][rig channel], skipping a
  // slipped read's oldest sample.
  for (const auto& d : b_.ai) {
    const std::size_t m = d.channels.size(), skip = d.slip ? 1 : 0;
    for (std::size_t k = 0; k < m; ++k) {
      const std::size_t c = d.channels[k];
      for (std::size_t s = 0; s < n; ++s) out.codes[s * kNumChannels + c] = d.buffer[(s + skip) * m + k];
    }
  }
  // The next block's slips. Only the devices behind in time (larger backlog) slip, so the spread
  // shrinks by one per block.
  for (std::size_t i = 0; i < b_.ai.size(); ++i) b_.ai[i].slip = i < nd && backlog[i] - lo > b_.cfg.slip_skew_samples;
  out.first_sample = first;
  out.timestamp = std::chrono::nanoseconds(
      static_cast<std::int64_t>(std::llround(static_cast<double>(first) * 1e9 / b_.cfg.sample_rate_Hz)));
  out.sample_rate_Hz = b_.cfg.sample_rate_Hz;
  out.num_samples = n;
  out.polynomial_scaling = true;
  out.volts_poly = b_.poly;
  out.volts_per_code = b_.mean_gain_V;
  out.channel_ok.fill(true);
  // Nothing on the rig samples the generator ([P] Fig. 2B: the SGF-1013 is not wired to the DAQ):
  // the block says so, and the lock-in tracks the real frequency and phase from the four signals
  // around the config's nominal one (BackendInfo::excitation_nominal_Hz; issue 12 section 3). Only
  // the amplitude is known, as set on the generator; the supervisor's sensing checks scale with it.
  // (Before, the nominal frequency went out as if sampled, with a phase extrapolated from the
  // first device's counter, and the front end demodulated against it: a generator off its dial
  // setting, or drifting, leaked into every amplitude.)
  out.excitation = {0.0, b_.cfg.excitation_amplitude_V, std::numeric_limits<double>::quiet_NaN(), false};
  // 4. The interlock, once per block (closed() returns this).
  b_.read_interlock();
  return DaqStatus::kOk;
}

bool DaqmxAmplifiers::write(const AmplifierCommand& cmd) {
  if (b_.forced_zero.load(std::memory_order_acquire)) return b_.write_zero();
  if (!b_.configured || b_.api == nullptr) return false;  // on-demand AO: no need to be active
  bool ok = true;
  const OutputUse use(b_.output_users);  // pinned against a restart's clear_tasks()
  for (const auto& d : b_.ao) {
    double v[kNumChannels] = {};
    for (std::size_t k = 0; k < d->channels.size(); ++k) v[k] = cmd.input_V()[d->channels[k]];
    int32 written = 0;
    const TaskHandle task = d->task.load();
    if (task == nullptr) {  // a restart has it (and holds the outputs at 0 V)
      ok = false;
      continue;
    }
    const auto rc = b_.api->WriteAnalogF64(task, 1, 1, 0.01, kValGroupByChannel, v, &written, nullptr);
    if (rc < 0) {
      b_.note_error(rc, "DAQmxWriteAnalogF64", d->name.c_str());
      ok = false;
      continue;  // the supervisor latches driver_write and writes 0 V next (write_zero rescues a lost task)
    }
    for (std::size_t k = 0; k < d->channels.size(); ++k) b_.written_V[d->channels[k]].store(v[k], std::memory_order_relaxed);
  }
  // The emergency path may have fired while we wrote: make sure its zeros are the last word.
  if (b_.forced_zero.load(std::memory_order_acquire)) return b_.write_zero();
  return ok;
}

AmplifierStatus DaqmxAmplifiers::status(Channel ch) const {
  const auto i = static_cast<std::size_t>(ch);
  const double kV = b_.hv_on.load(std::memory_order_acquire)
                        ? b_.written_V[i].load(std::memory_order_relaxed) * b_.cfg.channel[i].amplifier.gain_V_per_V * 1e-3
                        : 0.0;
  return {false, kV};
}

void DaqmxAmplifiers::emergency_zero() noexcept {
  b_.forced_zero.store(true, std::memory_order_release);
  // HV enable first: it gates every amplifier at once; then the inputs to 0 V.
  b_.write_hv(false);
  b_.write_zero();
}

bool DaqmxHvEnable::set(bool on) noexcept {
  if (on && b_.forced_zero.load(std::memory_order_acquire)) {
    b_.write_hv(false);
    return false;
  }
  return b_.write_hv(on);
}

}  // namespace hasel::drivers::daqmx
