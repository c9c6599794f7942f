// The backend's extras (service/backend_extras.h): what only the simulated rig can do stays with
// it, and a hardware backend refuses it, naming the key.
#include "hasel/service/backend_extras.h"

#include <gtest/gtest.h>

#include "hasel/common/error.h"
#include "hasel/drivers/sim/sim_backend.h"

namespace {
using namespace hasel;

/// A backend that is not the simulated rig (as the daqmx backend is not), with the simulated
/// rig's devices behind it.
class OtherBackend final : public drivers::RigBackend {
 public:
  OtherBackend() : inner_(drivers::sim::SimRigParams::paper_defaults()) {}
  void configure() override {}
  bool activate() override { return inner_.activate(); }
  void deactivate() noexcept override { inner_.deactivate(); }
  bool recover() override { return true; }
  std::string last_error() const override { return {}; }
  drivers::SensingDaq& daq() override { return inner_.daq(); }
  drivers::AmplifierOutputs& amplifiers() override { return inner_.amplifiers(); }
  drivers::MotionCapture& mocap() override { return inner_.mocap(); }
  drivers::InterlockInput& interlock() override { return inner_.interlock(); }
  drivers::HvEnableOutput& hv_enable() override { return inner_.hv_enable(); }
  drivers::BackendInfo info() const override {
    auto i = inner_.info();
    i.name = "other";
    return i;
  }

 private:
  drivers::sim::SimBackend inner_;
};

service::BackendExtrasConfig config() {
  service::BackendExtrasConfig c;
  c.params = drivers::sim::SimRigParams::paper_defaults();
  return c;
}

std::string refusal(std::unique_ptr<drivers::RigBackend> b, const service::BackendExtrasConfig& c) {
  try {
    (void)service::make_backend_extras(b, c);
  } catch (const InvalidArgument& e) {
    return e.what();
  }
  return "(accepted)";
}

TEST(BackendExtras, NoBackendMeansTheSimulatedRigWithItsExtras) {
  std::unique_ptr<drivers::RigBackend> b;
  auto x = service::make_backend_extras(b, config());
  ASSERT_NE(dynamic_cast<drivers::sim::SimBackend*>(b.get()), nullptr) << "the simulated rig was not built";
  EXPECT_TRUE(x->fault_injection());
  drivers::sim::FaultScript script = drivers::sim::FaultScript::parse("t 1.0 - interlock_open");
  std::vector<bool> fired(script.events.size(), false);
  EXPECT_TRUE(x->inject(script, fired, true).ok);
  EXPECT_TRUE(script.events.empty()) << "the rig's old (empty) script did not come back";
  // The rig's clock is the plant's, not ticks x period.
  EXPECT_EQ(x->rig_time(99, 0.005), dynamic_cast<drivers::sim::SimBackend&>(*b).rig().now());
}

TEST(BackendExtras, AHardwareBackendRefusesWhatOnlyASimulatorCanDo) {
  std::unique_ptr<drivers::RigBackend> b = std::make_unique<OtherBackend>();
  auto x = service::make_backend_extras(b, config());
  EXPECT_FALSE(x->fault_injection());
  drivers::sim::FaultScript script = drivers::sim::FaultScript::parse("t 1.0 - interlock_open");
  std::vector<bool> fired(script.events.size(), false);
  const auto r = x->inject(script, fired, false);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message().find("simulated rig"), std::string_view::npos) << r.message();
  EXPECT_EQ(script.events.size(), 1u) << "the script was taken";
  EXPECT_FALSE(x->hold_tick(nullptr));
  EXPECT_EQ(x->lockstep_waits(), 0u);
  // Its clock: the loop's ticks, one DAQ block each.
  EXPECT_EQ(x->rig_time(199, 0.005), std::chrono::seconds(1));
}

TEST(BackendExtras, AHardwareBackendRefusesATimeScaleAndTheSimulatedQtmNamingTheKey) {
  auto c = config();
  c.time_scale = 20.0;
  EXPECT_NE(refusal(std::make_unique<OtherBackend>(), c).find("--time-scale = 20:"), std::string::npos);
  c.time_scale = 1.0000001;  // the value as given, not rounded to "1" (an outside test)
  const auto near_one = refusal(std::make_unique<OtherBackend>(), c);
  EXPECT_NE(near_one.find("--time-scale = 1.0000001"), std::string::npos) << near_one;
  c = config();
  c.mocap.source = rig::MocapSource::kQtm;
  c.mocap.simulated_qtm = true;
  const auto e = refusal(std::make_unique<OtherBackend>(), c);
  EXPECT_NE(e.find("mocap.simulated_qtm.enabled"), std::string::npos) << e;
  EXPECT_NE(e.find("other"), std::string::npos) << "the backend is not named: " << e;
  // The simulated rig takes both.
  EXPECT_EQ(refusal(nullptr, c), "(accepted)");
}

TEST(BackendExtras, OnlyTheSimulatedRigsStartUpModelIsFittedOnTheRigItDrives) {
  const auto p = experiments::default_protocol_config(1);
  std::unique_ptr<drivers::RigBackend> sim;
  const auto s = service::make_backend_extras(sim, config())->startup_model(p);
  EXPECT_TRUE(s.fitted_on_this_rig) << s.provenance;
  ASSERT_NE(s.fit, nullptr);
  std::unique_ptr<drivers::RigBackend> hw = std::make_unique<OtherBackend>();
  const auto h = service::make_backend_extras(hw, config())->startup_model(p);
  EXPECT_FALSE(h.fitted_on_this_rig) << "a nominal model passed off as this rig's: " << h.provenance;
  EXPECT_NE(h.provenance.find("nominal"), std::string::npos) << h.provenance;
  ASSERT_NE(h.fit, nullptr);
  EXPECT_FALSE(h.fit->inverse.empty());
}

}  // namespace
