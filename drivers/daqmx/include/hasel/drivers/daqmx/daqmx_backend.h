#pragma once
// The paper's rig on NI-DAQmx (issue 12): two NI myDAQ, hardware-timed AI at 200 kS/s on the four
// sensing circuits, on-demand AO to the four HV amplifiers' inputs, a digital interlock input and
// an HV-enable output. The DAQmx C library is dlopen()ed at configure time (daqmx.library), so the
// project builds and tests without NI software; tests run it against tests/fake_nidaqmx.
//
// The loop is paced by the DAQ's sample clock (LoopPacing::kDaqClock): read_block() waits for the
// next block with a deadline. Every DAQmx error becomes a DaqStatus (and so the supervisor's
// daq_timeout / daq_error faults); its extended text is kept for last_error(), read off the loop.
// Nothing in read_block() or write() allocates, logs or throws.
#include <cstdint>
#include <memory>
#include <string>

#include "hasel/drivers/daqmx/daqmx_api.h"
#include "hasel/drivers/daqmx/daqmx_config.h"
#include "hasel/drivers/rig_backend.h"

namespace hasel::drivers::daqmx {

/// How the two devices' blocks are kept aligned against their clocks' drift (read_block's slips);
/// the start gap is read away at a (re)start when it is past slip_skew_samples.
using drivers::ClockAlignment;

class DaqmxBackend final : public RigBackend {
 public:
  /// `mocap`: the motion capture the rig uses (e.g. a QtmClient the rig assembly owns); null gives
  /// one that never has a frame. Nothing is opened until configure().
  explicit DaqmxBackend(const DaqmxConfig& cfg, MotionCapture* mocap = nullptr);
  ~DaqmxBackend() override;
  DaqmxBackend(const DaqmxBackend&) = delete;
  DaqmxBackend& operator=(const DaqmxBackend&) = delete;

  /// Validates the config, loads the library (IoError "daqmx.library = <path>: cannot be loaded:
  /// <dlerror>"), creates every task with the outputs at 0 V and HV enable off, reads each AI
  /// channel's scaling coefficients. A DAQmx error is an IoError naming the config key of the
  /// line that failed and DAQmx's extended error text.
  void configure() override;
  bool activate() override;
  void deactivate() noexcept override;
  /// Clears and recreates every task (a removed device or an invalid task needs new handles),
  /// then activates: outputs at 0 V, HV enable off. Blocks for the driver calls: run it on an
  /// explicit reset, never inside a tick.
  bool recover() override;
  /// A DAQmx error since the tasks last started: the tasks are suspect (stopped, invalid, a device
  /// gone) and only a restart is trusted.
  bool needs_recovery() const noexcept override;
  /// The last DAQmx error: where, the code, what it means and DAQmx's extended error text.
  std::string last_error() const override;

  SensingDaq& daq() override;
  AmplifierOutputs& amplifiers() override;
  MotionCapture& mocap() override;
  InterlockInput& interlock() override;
  HvEnableOutput& hv_enable() override;
  BackendInfo info() const override;

  const DaqmxConfig& config() const;
  /// DAQmx errors seen so far (a logger polls this and reads last_error() when it moves).
  std::uint64_t error_count() const noexcept;
  ErrorKind last_error_kind() const noexcept;
  /// Any thread, lock-free (for GetInfo and the logs).
  ClockAlignment clock_alignment() const noexcept;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace hasel::drivers::daqmx
