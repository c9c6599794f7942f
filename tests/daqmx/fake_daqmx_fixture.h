#pragma once
// The NI-DAQmx backend against tests/fake_nidaqmx: a per-test control file for the fake's
// switches, and the fake's observation hooks (what its AO and DO lines hold, the plant's HV).
#include <gtest/gtest.h>

#include <dlfcn.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "hasel/drivers/daqmx/daqmx_backend.h"
#include "hasel/safety/output_stage.h"

namespace hasel::test_support {

class FakeDaqmx : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    std::string name = std::string(info->test_suite_name()) + "_" + info->name();
    for (auto& ch : name)
      if (ch == '/') ch = '_';
    // Per process too: two runs of the suite on one machine (a CI run beside a developer's) must
    // not flip each other's switches through a shared /tmp file.
    control_ = ::testing::TempDir() + "fake_nidaqmx_" + std::to_string(::getpid()) + "_" + name + ".ctl";
    ::setenv("FAKE_NIDAQMX_CONTROL", control_.c_str(), 1);
    switches("free_run\n");
    // The backend dlopen()s the same path, so this is the same instance of the fake.
    lib_ = dlopen(FAKE_NIDAQMX_PATH, RTLD_NOW | RTLD_LOCAL);
    ASSERT_NE(lib_, nullptr) << dlerror();
    ao_volts_ = reinterpret_cast<double (*)(const char*)>(dlsym(lib_, "fake_nidaqmx_ao_volts"));
    do_line_ = reinterpret_cast<int (*)(const char*)>(dlsym(lib_, "fake_nidaqmx_do_line"));
    hv_kV_ = reinterpret_cast<double (*)(int)>(dlsym(lib_, "fake_nidaqmx_hv_kV"));
    running_ai_ = reinterpret_cast<int (*)()>(dlsym(lib_, "fake_nidaqmx_running_ai_tasks"));
    ai_time_ = reinterpret_cast<double (*)(const char*)>(dlsym(lib_, "fake_nidaqmx_ai_time"));
    cleared_calls_ = reinterpret_cast<long long (*)()>(dlsym(lib_, "fake_nidaqmx_cleared_handle_calls"));
    ASSERT_TRUE(ao_volts_ && do_line_ && hv_kV_ && running_ai_ && ai_time_ && cleared_calls_);
    cfg = drivers::daqmx::paper_rig_daqmx_defaults();
    cfg.library = FAKE_NIDAQMX_PATH;
  }
  void TearDown() override {
    switches("free_run\n");
    if (lib_ != nullptr) dlclose(lib_);
    std::remove(control_.c_str());  // per-process names: leave none behind
  }
  /// Replaces the fake's switches (the file is the whole state; the fake reads it on each call).
  void switches(const std::string& text) { std::ofstream(control_, std::ios::trunc) << text; }

  double ao_V(const char* line) const { return ao_volts_(line); }
  int do_line(const char* line) const { return do_line_(line); }
  double plant_hv_kV(int ch) const { return hv_kV_(ch); }
  int running_ai_tasks() const { return running_ai_(); }
  /// The rig time (rig samples) of the next sample the device's AI task reads: the fake's truth
  /// of where a device's blocks are, whatever its clock's drift.
  double ai_time(const char* device) const { return ai_time_(device); }
  /// DAQmx calls made on a task handle after it was cleared (the fake's count since it loaded).
  long long cleared_handle_calls() const { return cleared_calls_(); }
  /// Every AO at 0 V and the HV enable line low, as the fake's lines hold them.
  ::testing::AssertionResult safe_state() const {
    for (const char* l : {"myDAQ1/ao0", "myDAQ1/ao1", "myDAQ2/ao0", "myDAQ2/ao1"})
      if (ao_V(l) != 0.0) return ::testing::AssertionFailure() << l << " holds " << ao_V(l) << " V";
    if (do_line("myDAQ1/port0/line1") != 0)
      return ::testing::AssertionFailure() << "HV enable (myDAQ1/port0/line1) reads " << do_line("myDAQ1/port0/line1");
    return ::testing::AssertionSuccess();
  }

  drivers::daqmx::DaqmxConfig cfg;

 private:
  std::string control_;
  void* lib_ = nullptr;
  double (*ao_volts_)(const char*) = nullptr;
  int (*do_line_)(const char*) = nullptr;
  double (*hv_kV_)(int) = nullptr;
  int (*running_ai_)() = nullptr;
  double (*ai_time_)(const char*) = nullptr;
  long long (*cleared_calls_)() = nullptr;
};

/// Writes through the supervisor's pipeline (the only holder of the amplifiers' pass-key), with a
/// slew fast enough that one apply() reaches the request.
struct Pipeline {
  explicit Pipeline(drivers::AmplifierOutputs& amps) : stage(amps, [] {
    safety::OutputConfig c;
    for (auto& ch : c.channel) ch = {5.5, 1e6};
    return c;
  }()) {}
  safety::OutputReport write_kV(double kV) { return stage.apply({kV, kV, kV, kV}, true); }
  safety::OutputStage stage;
};

}  // namespace hasel::test_support
