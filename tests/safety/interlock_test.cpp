// The interlock suite (issue 3) on the simulated rig. Every injected fault gets a test, and each
// asserts the five properties of tests/support/interlock_properties.h (one definition, shared with
// the suite on the NI-DAQmx backend's fake, tests/daqmx/daqmx_interlock_test.cpp):
//   1. the right fault code is latched (and its channel);
//   2. outputs are 0, or ramp at the discharge rate, within 2 ticks of detection;
//   3. no analog-out write exceeds a limit or a slew rate (a property observer wraps the amplifiers);
//   4. only an explicit reset clears the fault, and only once the cause is gone;
//   5. arming is refused while the fault is latched.
#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <array>
#include <atomic>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/sim/sim_qtm_cameras.h"
#include "hasel/drivers/sim/sim_backend.h"
#include "hasel/drivers/sim/sim_rig.h"
#include "hasel/rig/rig_assembly.h"
#include "hasel/experiments/protocol.h"
#include "hasel/safety/fault_log.h"
#include "hasel/safety/watchdog.h"
#include "support/interlock_properties.h"

namespace {
using namespace hasel;
using drivers::sim::FaultScript;
using safety::FaultCode;
using safety::SupervisorState;

using test_support::PropertyObserver;

const experiments::CalibrationResult& calibration() {
  static const auto cal = experiments::run_calibration(experiments::default_protocol_config(1));
  return cal;
}

/// Mocap over the real RT protocol (issue 6): the rig's cameras served by a simulated QTM on
/// loopback, read back by the QtmClient, as shoulderd does with config/sim-rig-qtm.yaml. The test
/// runs the loop in virtual time, far faster than the network: in lock-step, each tick waits
/// (bounded) until the client has the frames offered after the last one, so the loop sees what a
/// 200 Hz loop would. A test that breaks the link turns lock-step off.
struct QtmPath {
  explicit QtmPath(drivers::sim::SimRig& r) : rig(r), cams([] {
      drivers::sim::SimQtmCamerasConfig k;
      k.R_MR = Eigen::AngleAxisd(0.5 * M_PI, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      k.p_MR_mm = Eigen::Vector3d(400.0, -250.0, 1200.0);
      return k;
    }()) {
    cams.start();
    drivers::qtm::QtmClientConfig c;
    c.base_port = static_cast<std::uint16_t>(cams.server().little_endian_port() - 1);
    c.R_RM = Eigen::AngleAxisd(-0.5 * M_PI, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    c.p_RM_mm = -(c.R_RM * Eigen::Vector3d(400.0, -250.0, 1200.0));
    c.backoff_min = std::chrono::milliseconds(20);
    c.backoff_max = std::chrono::milliseconds(100);
    client = std::make_unique<drivers::qtm::QtmClient>(c, [this] { return std::chrono::nanoseconds(now_ns.load()); });
    client->start();
    wait_connected();
  }
  void wait_connected() {
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (!client->connected() && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    EXPECT_TRUE(client->connected()) << client->stats().last_error;
  }
  /// After each tick: the clock, the block's camera frames out, and (lock-step) wait for them.
  void after_tick() {
    now_ns.store(rig.now().count());
    const auto before = cams.last_offered();
    cams.offer_captures(rig);
    const auto last = cams.last_offered();
    if (last == before || !lockstep) return;
    const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(200);
    drivers::MocapFrame got;
    while (!(client->latest(got) && got.frame_number >= last) && std::chrono::steady_clock::now() < end)
      std::this_thread::yield();
  }
  drivers::sim::SimRig& rig;
  drivers::sim::SimQtmCameras cams;
  std::unique_ptr<drivers::qtm::QtmClient> client;
  std::atomic<std::int64_t> now_ns{0};
  bool lockstep = true;
};

/// The simulated rig under our controller on a slow circle, with the property observer in the path.
/// The real watchdog's threshold in these scenarios: the mechanism (an independent thread zeroes
/// a frozen loop) is what they test; the thresholds' values have their own tests (TimingBudget.*).
/// It was 20 ms, and the 600 healthy ticks before an injection run as fast as the host allows: in
/// CI's ASan lane, beside the other lane on 2 cores, a 20 ms deschedule of the test's own thread
/// tripped the watchdog before the fault was injected (issue 15's CI run).
constexpr auto kTestWatchdogStale = std::chrono::milliseconds(200);

struct Scenario {
  explicit Scenario(rig::Feedback fb, bool watchdog = false, bool qtm = false)
      : cal(calibration()),  // first: it takes a second, and a streaming QTM client would time out meanwhile
        cfg(experiments::default_protocol_config(1)),
        backend([&] { auto p = cfg.rig; p.run_stream = 900; return p; }()),
        rig(backend.rig()),
        qtm_path(qtm ? std::make_unique<QtmPath>(rig) : nullptr),
        observer(rig.amplifiers(), cfg.supervisor.output),
        // Wired as shoulderd wires it (rig::RigAssembly): HV enable and the interlock included,
        // with the property observer between the supervisor and the amplifiers.
        assembly({rig.daq(), qtm_path ? static_cast<drivers::MotionCapture&>(*qtm_path->client) : rig.mocap(), observer,
                  &backend.interlock(), &backend.hv_enable()},
                 {cfg.supervisor, cfg.loop,
                  watchdog ? std::chrono::nanoseconds(kTestWatchdogStale) : std::chrono::nanoseconds(0)}),
        wd(assembly.watchdog()),
        supervisor(assembly.supervisor()),
        loop(assembly.loop()),
        fe({}, cfg.rig.sensing.sample_rate_Hz, cfg.loop.tick_s, rig.daq().block_size()),
        ctl(cal.inverse, cfg.ff_pi, {5.5, 5.5, 5.5, 5.5}, cfg.loop.tick_s),
        traj(control::make_circle(cfg.loop.l_m_mm, {20.0, 15.0, 0.0, 0.0})) {
    supervisor.set_sensing_expectation(&calibration().expectation);
    loop.set_front_end(&fe);
    loop.set_estimator(&calibration().lockin_model);
    loop.set_feedback(fb);
    if (watchdog) wd->start();
    EXPECT_TRUE(supervisor.arm(fb == rig::Feedback::kSelfSensing, true).ok);
    while (supervisor.state() == SupervisorState::kArming) tick();
    EXPECT_EQ(supervisor.state(), SupervisorState::kArmed);
    EXPECT_TRUE(supervisor.start_running().ok);
    loop.set_controller(&ctl);
    loop.set_trajectory(traj.get());
  }
  void tick() {
    loop.tick(rec);
    if (qtm_path) qtm_path->after_tick();
  }
  /// Runs until a fault latches (or max ticks); returns the ticks run.
  int run_until_fault(int max_ticks) {
    for (int k = 0; k < max_ticks; ++k) {
      tick();
      if (supervisor.state() == SupervisorState::kFault || supervisor.state() == SupervisorState::kEStopped) return k;
    }
    return max_ticks;
  }
  double max_commanded() const {
    double m = 0;
    for (double v : supervisor.commanded_kV()) m = std::max(m, v);
    return m;
  }

  const experiments::CalibrationResult& cal;
  experiments::ProtocolConfig cfg;
  drivers::sim::SimBackend backend;
  drivers::sim::SimRig& rig;
  std::unique_ptr<QtmPath> qtm_path;
  PropertyObserver observer;
  rig::RigAssembly assembly;
  safety::Watchdog* wd;  // null unless the scenario asked for one
  safety::Supervisor& supervisor;
  rig::RigLoop& loop;
  estimation::LockInFrontEnd fe;
  control::FfPiController ctl;
  std::unique_ptr<control::Trajectory> traj;
  rig::TickRecord rec;
};

/// The simulated rig as the shared suite's scenario: the fault is a fault script, its cause goes
/// with clear_faults(), and nothing needs restarting before a reset.
class SimInterlockScenario final : public test_support::InterlockScenario {
 public:
  SimInterlockScenario(Scenario& s, const std::string& script) : s_(s), script_(script) {}
  void tick() override { s_.tick(); }
  safety::Supervisor& supervisor() override { return s_.supervisor; }
  const PropertyObserver& observer() const override { return s_.observer; }
  bool needs_estimator() const override { return s_.loop.feedback() == rig::Feedback::kSelfSensing; }
  void inject_fault() override { s_.rig.set_fault_script(FaultScript::parse(script_)); }
  void clear_cause() override { s_.rig.clear_faults(); }
  std::optional<bool> hv_enable_line() const override { return s_.backend.hv_enable().on(); }

 private:
  Scenario& s_;
  std::string script_;
};

/// The five properties for one injected fault.
void check_interlock(const std::string& script, FaultCode expect, int expect_channel, rig::Feedback fb,
                     bool cause_persists = true, bool watchdog = false, bool qtm = false) {
  SCOPED_TRACE(script);
  Scenario s(fb, watchdog, qtm);
  SimInterlockScenario sim(s, script);
  test_support::check_interlock(sim, {expect, expect_channel, cause_persists});
}

constexpr auto kSS = rig::Feedback::kSelfSensing;
constexpr auto kMocap = rig::Feedback::kMocap;

TEST(Interlock, NanSensingChannel) { check_interlock("t 0 theta1 nan", FaultCode::kSensingNonFinite, 2, kSS); }
TEST(Interlock, StuckSensingChannel) { check_interlock("t 0 phi2 stuck", FaultCode::kSensingStuck, 1, kSS); }
TEST(Interlock, OpenCircuitSensing) { check_interlock("t 0 phi1 open", FaultCode::kSensingOpen, 0, kSS); }
TEST(Interlock, ShortedSensing) { check_interlock("t 0 theta2 short", FaultCode::kSensingShort, 3, kSS); }
TEST(Interlock, DielectricBreakdownRampsAllChannels) {
  // Without HV the disagreement cannot be observed: the reset's reason records the inspection.
  check_interlock("t 0 theta1 breakdown", FaultCode::kSensingModel, 2, kMocap, /*cause_persists=*/false);
}
TEST(Interlock, DaqTimeout) { check_interlock("t 0 - daq_timeout", FaultCode::kDaqTimeout, -1, kSS); }
TEST(Interlock, StaleSampleCounter) { check_interlock("t 0 - stale_counter", FaultCode::kDaqStaleCounter, -1, kSS); }
TEST(Interlock, AmplifierFault) { check_interlock("t 0 phi1 amp_fault", FaultCode::kAmplifierFault, 0, kSS); }
TEST(Interlock, MocapLossWithMocapFeedback) { check_interlock("t 0 - mocap_loss", FaultCode::kMocapLost, -1, kMocap); }
TEST(Interlock, BriefOcclusionIsNotALostLinkButAStayingOneIs) {
  // Untracked frames for 60 ms (an occlusion): feedback pauses, nothing latches. The age counts
  // from the last tracked frame, so a body that stays untracked latches mocap_lost after 100 ms.
  Scenario s(kMocap);
  for (int k = 0; k < 600; ++k) s.tick();
  s.rig.set_fault_script(FaultScript::parse("t 0 - mocap_loss for 0.06"));
  int untracked_ticks = 0;
  for (int k = 0; k < 60; ++k) {
    s.tick();
    untracked_ticks += s.rec.mocap_valid ? 0 : 1;
  }
  EXPECT_GE(untracked_ticks, 8);  // 60 ms of 5 ms ticks, less the frames already in flight
  EXPECT_EQ(s.supervisor.state(), SupervisorState::kRunning) << safety::to_string(s.supervisor.latched().code);
  EXPECT_TRUE(s.rec.mocap_valid);
  s.rig.set_fault_script(FaultScript::parse("t 0 - mocap_loss"));
  const int ticks = s.run_until_fault(100);
  EXPECT_EQ(s.supervisor.latched().code, FaultCode::kMocapLost);
  // Virtual time: 100 ms is 20 ticks, plus the camera latency and a frame period at most.
  EXPECT_GE(ticks, 18);
  EXPECT_LE(ticks, 25);
}

// The same interlocks with mocap over the Qualisys RT protocol, on loopback (issue 6).
TEST(InterlockOverQtm, MocapLossSendsTheBodyUntrackedAndLatchesMocapLost) {
  check_interlock("t 0 - mocap_loss", FaultCode::kMocapLost, -1, kMocap, true, false, /*qtm=*/true);
}

TEST(InterlockOverQtm, ALostLinkLatchesMocapLostAndTheClientReconnects) {
  Scenario s(kMocap, false, /*qtm=*/true);
  for (int k = 0; k < 600; ++k) s.tick();
  ASSERT_EQ(s.supervisor.state(), SupervisorState::kRunning) << safety::to_string(s.supervisor.latched().code);
  EXPECT_TRUE(s.rec.mocap_valid);
  const auto before = s.qtm_path->client->stats();
  EXPECT_GT(before.frames, 400u);
  EXPECT_EQ(before.protocol_errors, 0u);
  // The server closes every connection: no more frames reach the loop.
  s.qtm_path->lockstep = false;
  s.qtm_path->cams.server().faults().close_now = true;
  for (int k = 0; k < 200 && s.qtm_path->client->connected(); ++k) {
    s.tick();
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  EXPECT_FALSE(s.qtm_path->client->connected());
  s.run_until_fault(100);
  EXPECT_EQ(s.supervisor.latched().code, FaultCode::kMocapLost);
  for (int k = 0; k < 400 && s.max_commanded() > 0; ++k) s.tick();
  EXPECT_EQ(s.max_commanded(), 0.0);
  EXPECT_EQ(s.observer.violations, 0);
  // The link comes back: the client reconnects on its own, frames flow, and only then does a
  // reset succeed.
  EXPECT_FALSE(s.supervisor.reset("mocap back?").ok);
  s.qtm_path->cams.server().faults().close_now = false;
  s.qtm_path->wait_connected();
  s.qtm_path->lockstep = true;
  for (int k = 0; k < 20; ++k) s.tick();
  EXPECT_TRUE(s.rec.mocap_valid);
  EXPECT_GE(s.qtm_path->client->stats().connects, 2u);
  const auto r = s.supervisor.reset("QTM link restored");
  EXPECT_TRUE(r.ok) << r.message();
  EXPECT_TRUE(s.supervisor.arm(false, true).ok);
}

TEST(InterlockOverQtm, AFrozenStreamLatchesMocapLost) {
  // QTM keeps sending, but the same frame: the client does not refresh it, so it ages.
  Scenario s(kMocap, false, /*qtm=*/true);
  for (int k = 0; k < 600; ++k) s.tick();
  ASSERT_EQ(s.supervisor.state(), SupervisorState::kRunning);
  s.qtm_path->lockstep = false;
  s.qtm_path->cams.server().faults().freeze = true;
  for (int k = 0; k < 100 && s.supervisor.state() == SupervisorState::kRunning; ++k) {
    s.tick();
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  EXPECT_EQ(s.supervisor.latched().code, FaultCode::kMocapLost);
  EXPECT_GT(s.qtm_path->client->stats().regressions, 0u);
}

TEST(Interlock, LoopStallTripsTheIndependentWatchdog) {
  // A real watchdog thread; the loop thread blocks 1 s inside read_block, 5 times the threshold.
  check_interlock("t 0 - loop_stall ms 1000", FaultCode::kWatchdog, -1, kSS, /*cause_persists=*/false, /*watchdog=*/true);
}

TEST(Interlock, FrozenLoopIsZeroedByTheWatchdogWhileStillFrozen) {
  Scenario s(kSS, true);
  for (int k = 0; k < 200; ++k) s.tick();
  ASSERT_GT(s.max_commanded(), 0.5);
  // Freeze the loop thread (no ticks at all) and watch the driver's enable line from outside.
  const auto t0 = std::chrono::steady_clock::now();
  while (!s.observer.emergency_active() && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(2))
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_TRUE(s.observer.emergency_active());
  EXPECT_TRUE(s.wd->tripped());
  // The loop was never ticked meanwhile: the zeroing came from the other thread. The plant's HV
  // follows within its own bandwidth once it advances.
  drivers::SensingBlock b;
  s.rig.daq().allocate(b);
  for (int k = 0; k < 4; ++k) s.rig.daq().read_block(b);
  for (double v : s.rig.truth().hv_kV) EXPECT_LT(v, 0.06);
  s.tick();
  EXPECT_EQ(s.supervisor.latched().code, FaultCode::kWatchdog);
}

TEST(Interlock, EstopFromAnotherThreadWinsOverEverything) {
  Scenario s(kSS);
  for (int k = 0; k < 200; ++k) s.tick();
  std::thread other([&] { s.supervisor.estop(); });
  other.join();
  EXPECT_TRUE(s.observer.emergency_active());  // the enable line drops before any tick
  s.tick();
  EXPECT_EQ(s.supervisor.state(), SupervisorState::kEStopped);
  EXPECT_EQ(s.max_commanded(), 0.0);
  EXPECT_FALSE(s.supervisor.arm(false, true).ok);
  EXPECT_TRUE(s.supervisor.reset("estop test").ok);
  EXPECT_FALSE(s.observer.emergency_active());
}

TEST(Interlock, DeadmanRampsDown) {
  Scenario s(kSS);
  for (int k = 0; k < 200; ++k) s.tick();
  const PerChannel before = s.supervisor.commanded_kV();
  s.supervisor.deadman_expired();
  s.tick();
  EXPECT_EQ(s.supervisor.latched().code, FaultCode::kDeadman);
  const double step = s.cfg.supervisor.discharge_rate_kV_per_s * s.cfg.loop.tick_s;
  for (std::size_t c = 0; c < kNumChannels; ++c)
    EXPECT_NEAR(s.supervisor.commanded_kV()[c], std::max(0.0, before[c] - step), 1e-9);
}

TEST(Interlock, FaultLogRecordsTheFaultWithTwoSecondsOfBlackBox) {
  Scenario s(kSS);
  for (int k = 0; k < 600; ++k) s.tick();
  s.rig.set_fault_script(FaultScript::parse("t 0 phi2 open"));
  s.run_until_fault(100);
  const std::string path = testing::TempDir() + "/safety-log-" + std::to_string(::getpid()) + ".jsonl";
  std::remove(path.c_str());
  {
    safety::FaultLog log(path);
    EXPECT_GT(log.drain(s.supervisor), 3u);  // state changes + the fault
  }
  std::ifstream f(path);
  std::string line, fault_line;
  while (std::getline(f, line))
    if (line.find("\"kind\":\"fault\"") != std::string::npos) fault_line = line;
  ASSERT_FALSE(fault_line.empty());
  const auto j = nlohmann::json::parse(fault_line);
  EXPECT_EQ(j["code"], "sensing_open");
  EXPECT_EQ(j["channel"], "phi2");
  EXPECT_EQ(j["state"], "running");
  EXPECT_EQ(j["black_box"]["t_s"].size(), safety::kBlackBoxTicks);  // 2 s at 200 Hz
  EXPECT_EQ(j["black_box"]["commanded_kV"][0].size(), 4u);
}

}  // namespace
