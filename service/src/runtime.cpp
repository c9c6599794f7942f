#include "hasel/service/runtime.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <thread>

#include <nlohmann/json.hpp>

#include "hasel/common/error.h"
#include "hasel/safety/fault_log.h"

namespace hasel::service {

Runtime::Runtime(const RuntimeConfig& cfg) : cfg_(cfg) {
  require(cfg.deadman_s >= 0.02 && cfg.deadman_s <= 60.0, "deadman_s", cfg.deadman_s, "must be in [0.02, 60] s");
  const auto& p = cfg.protocol;
  // The simulated rig is calibrated in virtual time before it goes real-time: the estimator, the
  // inverse actuator model and the sensing expectation (experiments::run_calibration).
  cal_ = std::make_unique<experiments::CalibrationResult>(experiments::run_calibration(p));
  auto params = p.rig;
  params.run_stream = 1000;
  rig_ = std::make_unique<drivers::sim::SimRig>(params);
  watchdog_ = std::make_unique<safety::Watchdog>(
      rig_->amplifiers(), std::chrono::nanoseconds(static_cast<std::int64_t>(
                              p.supervisor.thresholds.watchdog_stale_s * 1e9)));  // wall time: it guards the process
  supervisor_ = std::make_unique<safety::Supervisor>(rig_->amplifiers(), p.supervisor, watchdog_.get());
  supervisor_->set_sensing_expectation(&cal_->expectation);
  loop_ = std::make_unique<rig::RigLoop>(rig_->daq(), rig_->mocap(), rig_->amplifiers(), *supervisor_, p.loop);
  fe_ = std::make_unique<estimation::LockInFrontEnd>(estimation::LockInConfig{}, params.sensing.sample_rate_Hz,
                                                     p.loop.tick_s, rig_->daq().block_size());
  PerChannel lim{};
  for (std::size_t i = 0; i < kNumChannels; ++i) lim[i] = p.supervisor.output.channel[i].limit_kV;
  controller_ = std::make_unique<control::FfPiController>(cal_->inverse, p.ff_pi, lim, p.loop.tick_s);
  loop_->set_front_end(fe_.get());
  loop_->set_estimator(&cal_->lockin_model);
  loop_->set_feedback(cfg.feedback);
  loop_->set_controller(controller_.get());
  loop_->set_watchdog(watchdog_.get());
  // Armed means "HV allowed, holding": with no trajectory the controller holds the rest pose,
  // co-contracted, which also keeps the self-sensing estimate inside its trained range.
  trajectory_ = control::make_hold(p.loop.l_m_mm, 0.0, 0.0, 3599.0);
  loop_->set_trajectory(trajectory_.get());
  rig::RealtimeConfig rc;
  rc.period = std::chrono::nanoseconds(static_cast<std::int64_t>(p.loop.tick_s * 1e9));
  rc.time_scale = cfg.time_scale;
  runner_ = std::make_unique<rig::RealtimeRunner>([this](bool missed) { tick(missed); }, rc);
  std::filesystem::create_directories(cfg.runs_dir);
  log_ = std::make_unique<safety::FaultLog>(cfg.runs_dir + "/safety-log.jsonl");
  recorder_ = std::make_unique<Recorder>(cfg.runs_dir);
}

std::string Runtime::run_meta(const std::string& trajectory) const {
  nlohmann::ordered_json j;
  const auto& p = cfg_.protocol;
  j["software_version"] = p.software_version;
  j["api_version"] = "hasel.shoulder.v1";
  j["backend"] = "sim";
  j["time_scale"] = cfg_.time_scale;
  j["trajectory"] = trajectory;
  j["feedback"] = experiments::to_string(cfg_.feedback);
  j["controller"] = {{"name", "ff-pi"}, {"kp_kV_per_mm", p.ff_pi.kp_kV_per_mm}, {"ki_kV_per_mm_s", p.ff_pi.ki_kV_per_mm_s},
                     {"lookahead_s", p.ff_pi.lookahead_s}};
  auto ch = nlohmann::ordered_json::array();
  for (std::size_t i = 0; i < kNumChannels; ++i)
    ch.push_back({{"name", kChannelNames[i]}, {"limit_kV", p.supervisor.output.channel[i].limit_kV},
                  {"slew_kV_per_s", p.supervisor.output.channel[i].slew_kV_per_s},
                  {"amplifier_gain_V_per_V", p.rig.amplifier[i].gain_V_per_V}});
  j["rig"] = {{"l_m_mm", p.loop.l_m_mm}, {"r_t_mm", p.loop.tendon_map.r_t_mm}, {"q_t_mm", p.loop.tendon_map.q_t_mm},
              {"loop_rate_Hz", 1.0 / p.loop.tick_s}, {"channels", ch}, {"seed", p.rig.seed}};
  j["estimator"] = nlohmann::ordered_json::parse(cal_->lockin_model.to_json());
  return j.dump(2);
}

Runtime::~Runtime() { stop(); }

std::vector<std::string> Runtime::start() {
  recorder_->start();
  // The loop first: its thread locks memory (mlockall faults in every page) and takes SCHED_FIFO
  // before its first tick, which can take longer than the watchdog's 20 ms. The watchdog starts
  // once the loop is beating.
  auto w = runner_->start();
  while (runner_->ticks() < 2) std::this_thread::sleep_for(std::chrono::microseconds(100));
  watchdog_->start();
  log_thread_running_ = true;
  log_thread_ = std::thread([this] {
    while (log_thread_running_.load()) {
      log_->drain(*supervisor_);
      control::Trajectory* t = nullptr;
      while (retired_.pop(t)) delete t;  // trajectories leave the loop here, not in the tick
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    log_->drain(*supervisor_);
  });
  return w;
}

void Runtime::stop() {
  if (!runner_ || !runner_->running()) return;
  // Ramp down through the loop itself, then stop it.
  Command c;
  c.kind = CommandKind::kDisarm;
  c.owned_by_submitter = true;  // on this stack: the fan-out thread must not delete it
  if (commands_.push(&c)) {
    for (int i = 0; i < 4000 && !c.done.load(); ++i) std::this_thread::sleep_for(std::chrono::microseconds(500));
    StateSample s;
    for (int i = 0; i < 4000; ++i) {
      if (slot_.read(s) && (s.state == safety::SupervisorState::kDisarmed || s.state == safety::SupervisorState::kFault ||
                            s.state == safety::SupervisorState::kEStopped))
        break;
      std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
  }
  Command* d = nullptr;
  while (done_.pop(d)) {
  }
  runner_->stop();
  watchdog_->stop();
  recorder_->stop();  // writes out what is queued; an open run ends "interrupted"
  log_thread_running_ = false;
  if (log_thread_.joinable()) log_thread_.join();
}

EulerAngles Runtime::current_pose() const {
  // The estimate only inside its training range (at rest and 0 V it is not), else mocap, else
  // the rest pose; clamped to the workspace so a lead-in always validates.
  StateSample s;
  if (!slot_.read(s)) return {};
  const double* p = nullptr;
  if (s.estimate_valid && s.estimate_in_range) p = s.est_mm;
  else if (s.mocap_valid) p = s.mocap_mm;
  if (p == nullptr) return {};
  auto e = euler_from_tip(Eigen::Vector3d(p[0], p[1], p[2]));
  const double lim = 0.7;  // rad, inside the 45 deg cone
  if (!std::isfinite(e.phi_rad) || !std::isfinite(e.theta_rad)) return {};
  e.phi_rad = std::clamp(e.phi_rad, -lim, lim);
  e.theta_rad = std::clamp(e.theta_rad, -lim, lim);
  return e;
}

// Runs on the loop thread, between ticks. Known deviation, to fix next: a refused command's
// CommandResult message is a heap std::string, so a (rare, operator-initiated) refusal allocates on
// this thread. The tick itself never does; the fix is a fixed-capacity message in CommandResult.
void Runtime::execute(Command& c) {
  safety::CommandResult r{true, ""};
  switch (c.kind) {
    case CommandKind::kArm:
      r = supervisor_->arm(cfg_.feedback == rig::Feedback::kSelfSensing, true);
      break;
    case CommandKind::kDisarm:
      if (supervisor_->state() == safety::SupervisorState::kArming || supervisor_->state() == safety::SupervisorState::kArmed ||
          supervisor_->state() == safety::SupervisorState::kRunning)
        supervisor_->stop();  // a ramp: the arm hangs on gravity instead of dropping
      break;
    case CommandKind::kRun:
    case CommandKind::kCancel:
      if (c.kind == CommandKind::kRun && supervisor_->state() != safety::SupervisorState::kArmed) {
        r = {false, std::string("running needs state armed, not ") + std::string(safety::to_string(supervisor_->state()))};
        break;
      }
      if (c.kind == CommandKind::kCancel && supervisor_->state() != safety::SupervisorState::kRunning) {
        r = {false, "nothing is running"};
        break;
      }
      if (trajectory_) retired_.push(trajectory_.release());
      trajectory_ = std::move(c.trajectory);
      loop_->set_trajectory(trajectory_.get());
      if (c.kind == CommandKind::kRun) {
        controller_->reset();
        r = supervisor_->start_running();
      } else {
        supervisor_->finish_running();  // hold where it is
      }
      break;
    case CommandKind::kReset:
      r = supervisor_->reset(c.reason);
      break;
  }
  c.ok = r.ok;
  c.message = r.message;
  c.state_after = supervisor_->state();
  c.done.store(true, std::memory_order_release);
  done_.push(&c);
}

void Runtime::tick(bool missed) {
  // A deadline is physical only in real time. The simulated rig's plant advances inside the tick,
  // so under --time-scale a late tick cannot let HV act unsupervised: misses are then counted by
  // the runner but not reported to the supervisor.
  if (missed && cfg_.time_scale == 1.0) loop_->note_deadline_missed();
  // Commands between sense-to-output passes: a few per tick, never blocking.
  for (int i = 0; i < 4; ++i) {
    Command* c = nullptr;
    if (!commands_.pop(c)) break;
    execute(*c);
  }
  loop_->tick(rec_);
  if (supervisor_->state() == safety::SupervisorState::kRunning && trajectory_ && rec_.t_s >= trajectory_->duration_s())
    supervisor_->finish_running();

  StateSample s;
  s.sequence = rec_.tick;
  s.t_s = std::chrono::duration<double>(rig_->now()).count();
  s.state = rec_.state;
  for (int i = 0; i < 3; ++i) {
    s.ref_mm[i] = rec_.p_ref_mm(i);
    s.est_mm[i] = rec_.p_est_mm(i);
    s.mocap_mm[i] = rec_.p_mocap_mm(i);
  }
  s.estimate_valid = rec_.estimate_valid;
  s.estimate_in_range = rec_.estimate_in_range;
  s.mocap_valid = rec_.mocap_valid;
  s.q_ref_mm = rec_.q_ref_mm;
  s.q_est_mm = rec_.q_est_mm;
  s.commanded_kV = rec_.commanded_kV;
  s.sensing_V = rec_.sensing_V;
  s.latched = supervisor_->latched().code;
  s.latched_channel = supervisor_->latched().channel;
  s.overruns = runner_->overruns();
  slot_.publish(s);
  if (s.state == safety::SupervisorState::kRunning) recorder_->push(s);  // wait-free
}

}  // namespace hasel::service
