#include "hasel/service/runtime.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <thread>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "hasel/common/error.h"
#include "hasel/common/thread_name.h"
#include "hasel/common/tick_schema.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/request_limits.h"

namespace hasel::service {

control::PaperRun table_ii_run(PaperShape shape, rig::Feedback f) {
  const bool mocap = f == rig::Feedback::kMocap;
  if (shape == PaperShape::kStar) return mocap ? control::PaperRun::kStarMocap : control::PaperRun::kStarSelfSensing;
  return mocap ? control::PaperRun::kLemniscateMocap : control::PaperRun::kLemniscateSelfSensing;
}

void follow_table_ii(ControllerSettings& s) {
  if (s.paper_table_ii) s.paper = control::table_ii_gains(table_ii_run(s.paper_shape, s.feedback));
}

std::string paper_gain_set(const ControllerSettings& s) {
  if (!s.paper_table_ii) return "configured";
  return std::string("table II: ") + (s.paper_shape == PaperShape::kStar ? "star" : "lemniscate") + ", " +
         experiments::to_string(s.feedback);
}

Runtime::Runtime(const RuntimeConfig& cfg, std::unique_ptr<drivers::RigBackend> backend)
    : cfg_(cfg), backend_(std::move(backend)) {
  require(cfg.deadman_s >= 0.02 && cfg.deadman_s <= 60.0, "deadman_s", cfg.deadman_s, "must be in [0.02, 60] s");
  const auto& p = cfg.protocol;
  // The backend's extras (backend_extras.h): the simulated rig, built here when no backend is
  // given, has a simulator's; a hardware backend refuses what only a simulator can do.
  BackendExtrasConfig xc;
  xc.params = p.rig;
  xc.params.run_stream = 1000;
  xc.time_scale = cfg.time_scale;
  xc.mocap = cfg.mocap;
  extras_ = make_backend_extras(backend_, xc);
  backend_->configure();
  // The model the loop starts with: on the simulated rig, its calibration in virtual time; on
  // hardware a nominal placeholder until Calibrate fits this rig. Calibrate over the API refits
  // the estimator, the inverse model and the sensing expectation on the live loop.
  auto startup = extras_->startup_model(p);
  model_ = std::move(startup.fit);
  startup_paper_fn_ = std::move(startup.paper_model);
  estimator_fitted_.store(startup.fitted_on_this_rig, std::memory_order_release);
  spdlog::info("start-up model: {}", startup.provenance);
  if (!backend_->activate()) throw IoError("backend " + backend_->info().name + ": cannot start: " + backend_->last_error());
  drivers::MotionCapture* mocap = &backend_->mocap();
  if (cfg.mocap.source == rig::MocapSource::kQtm) {
    qtm_ = std::make_unique<drivers::qtm::QtmClient>(
        extras_->prepare_qtm(cfg.mocap), [this] { return std::chrono::nanoseconds(rig_now_ns_.load(std::memory_order_acquire)); });
    mocap = qtm_.get();
  }
  // The safety chain on the backend's devices (rig::RigAssembly: the one wiring), with mocap from
  // the QTM client when the config says so.
  rig::RigAssemblyConfig ac;
  ac.supervisor = p.supervisor;
  ac.loop = p.loop;
  ac.loop.reference_limits = {cfg.motion_limits.max_speed_mm_per_s, cfg.motion_limits.max_accel_mm_per_s2};
  ac.watchdog_stale = std::chrono::nanoseconds(static_cast<std::int64_t>(
      p.supervisor.thresholds.watchdog_stale_s * 1e9));  // wall time: it guards the process
  const rig::RigDevices devices{backend_->daq(), *mocap, backend_->amplifiers(), &backend_->interlock(),
                                 &backend_->hv_enable()};
  assembly_ = std::make_unique<rig::RigAssembly>(devices, ac);
  watchdog_ = assembly_->watchdog();
  supervisor_ = &assembly_->supervisor();
  loop_ = &assembly_->loop();
  // The sensing-model check compares each channel with what this rig's calibration expects: not
  // with a nominal model's expectation, which would fault a healthy rig that differs from it.
  if (startup.fitted_on_this_rig) supervisor_->set_sensing_expectation(&model_->expectation);
  // The live front end is the one the boot calibration fitted on (p.lockin: rig.sensing's
  // referral; before, LockInConfig{} here ignored it). Its carrier tracker starts from, and holds
  // to, the backend's nominal excitation frequency (the config's), and the referral refers to it.
  estimation::LockInConfig lockin = p.lockin;
  if (const double f = backend_->info().excitation_nominal_Hz; f > 0.0) {
    lockin.tracker.nominal_frequency_Hz = f;
    if (lockin.refer_to_frequency_Hz > 0.0) lockin.refer_to_frequency_Hz = f;
  }
  fe_ = std::make_unique<estimation::LockInFrontEnd>(lockin, backend_->daq().sample_rate_Hz(), p.loop.tick_s,
                                                     backend_->daq().block_size());
  settings_.feedback = cfg.feedback;
  settings_.controller = experiments::ControllerKind::kFfPi;
  settings_.ff_pi = p.ff_pi;
  follow_table_ii(settings_);
  metrics_ = model_->model.metrics();
  estimator_json_ = model_->model.to_json();
  inverse_ = model_->inverse;
  for (std::size_t i = 0; i < kNumChannels; ++i) limits_[i] = p.supervisor.output.channel[i];
  controller_ = build_controller(settings_);
  paper_fe_ = std::make_unique<estimation::PaperFrontEnd>(estimation::PaperFrontEndConfig{},
                                                          backend_->daq().sample_rate_Hz(), p.loop.tick_s);
  loop_->set_front_end(fe_.get());
  loop_->set_aux_front_end(paper_fe_.get());
  loop_->set_estimator(&model_->model);
  loop_->set_feedback(cfg.feedback);
  loop_->set_controller(controller_.get());
  // Armed means "HV allowed, holding": with no trajectory the controller holds the rest pose,
  // co-contracted, which also keeps the self-sensing estimate inside its trained range.
  trajectory_ = control::make_hold(p.loop.l_m_mm, 0.0, 0.0, 3599.0);
  loop_->set_trajectory(trajectory_.get());
  wave_scratch_ = std::make_unique<WaveformSample>();
  state_q_ = std::make_unique<std::remove_reference_t<decltype(*state_q_)>>();
  cal_q_ = std::make_unique<std::remove_reference_t<decltype(*cal_q_)>>();
  rig::RealtimeConfig rc;
  rc.period = std::chrono::nanoseconds(static_cast<std::int64_t>(p.loop.tick_s * 1e9));
  rc.time_scale = cfg.time_scale;
  rc.cpu = cfg.loop_cpu;
  backend_name_ = backend_->info().name;
  daq_paced_ = backend_->info().pacing == drivers::LoopPacing::kDaqClock;
  rc.paced_by_tick = daq_paced_;  // the DAQ's clock, not the host's
  runner_ = std::make_unique<rig::RealtimeRunner>([this](std::uint32_t missed) { tick(missed); }, rc);
  std::error_code ec;
  std::filesystem::create_directories(cfg.runs_dir, ec);
  if (ec) throw IoError("--runs-dir: cannot create '" + cfg.runs_dir + "': " + ec.message());
  log_ = std::make_unique<safety::FaultLog>(cfg.runs_dir + "/safety-log.jsonl");
  recorder_ = std::make_unique<Recorder>(cfg.runs_dir, std::chrono::duration<double>(cfg.recording_flush_s));
}

std::unique_ptr<control::Controller> Runtime::build_controller(const ControllerSettings& s) const {
  experiments::ControllerSpec spec;
  spec.kind = s.controller;
  spec.feedback = s.feedback;
  spec.paper = s.paper;
  spec.ff_pi = s.ff_pi;
  {
    std::lock_guard<std::mutex> lock(settings_mu_);
    spec.inverse = inverse_;
  }
  // The backend's amplifiers: on the paper's rig, its config's gains, which need not be the
  // simulator's (a lab with another amplifier on a channel).
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    spec.limit_kV[i] = cfg_.protocol.supervisor.output.channel[i].limit_kV;
    spec.amplifier_gain_V_per_V[i] = backend_->amplifiers().info(static_cast<Channel>(i)).gain_V_per_V;
  }
  return experiments::make_controller(spec, cfg_.protocol);
}

ControllerSettings Runtime::settings() const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  return settings_;
}
ControllerSettings Runtime::settings(std::uint64_t& version) const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  version = settings_version_;
  return settings_;
}
std::array<safety::ChannelLimits, kNumChannels> Runtime::channel_limits() const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  return limits_;
}
estimation::FitMetrics Runtime::estimator_metrics() const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  return metrics_;
}
MocapStatus Runtime::mocap_status() const {
  MocapStatus m;
  m.source = cfg_.mocap.source;
  m.rate_Hz = qtm_ ? cfg_.mocap.qtm.rate_Hz : cfg_.protocol.rig.mocap.rate_Hz;
  if (!qtm_) return m;
  const auto& q = qtm_->config();  // with simulated_qtm, the ports the simulated QTM picked
  m.simulated_qtm = cfg_.mocap.simulated_qtm;
  m.host = q.host;
  m.body = q.body;
  m.transport = q.udp ? "udp" : "tcp";
  m.port = q.port();
  m.connected = qtm_->connected();
  m.lockstep_waits = extras_->lockstep_waits();
  m.stats = qtm_->stats();
  return m;
}

std::string Runtime::estimator_json() const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  return estimator_json_;
}

std::string Runtime::run_meta(const std::string& trajectory, bool calibration) const {
  nlohmann::ordered_json j;
  const auto& p = cfg_.protocol;
  auto s = settings();
  // An outside test found a calibration's meta.json naming the selected feedback (self-sensing)
  // while the calibration ran, as it always does, on mocap ([P]).
  if (calibration) s.feedback = rig::Feedback::kMocap;
  // The columns of its state.csv (docs/DATA.md): readers tell the names of older recordings by it.
  j["schema_version"] = tick_schema::kVersion;
  j["software_version"] = p.software_version;
  j["api_version"] = "hasel.shoulder.v1";
  {
    const auto b = backend_->info();
    j["backend"] = b.name;
    auto devices = nlohmann::ordered_json::array();
    for (const auto& d : b.devices) devices.push_back({{"name", d.name}, {"role", d.role}, {"description", d.description}});
    j["devices"] = devices;
  }
  j["time_scale"] = cfg_.time_scale;
  if (cfg_.sim_plant.any()) {
    // The simulated rig's plant as the config overrode it (sim.plant): a run is only comparable
    // with another on the same plant (an outside test found it missing here).
    nlohmann::ordered_json plant;
    rig::for_each_override_key([&](const char* key, auto member, double, double) {
      const auto& v = cfg_.sim_plant.*member;
      if (!v) return;
      if constexpr (std::is_same_v<std::decay_t<decltype(*v)>, double>) plant[key] = *v;
      else plant[key] = std::vector<double>(v->begin(), v->end());
    });
    j["sim_plant"] = plant;
  }
  j["trajectory"] = trajectory;
  j["feedback"] = experiments::to_string(s.feedback);
  if (s.controller == experiments::ControllerKind::kFfPi) {
    j["controller"] = {{"name", "ff-pi"}, {"kp_kV_per_mm", s.ff_pi.kp_kV_per_mm}, {"ki_kV_per_mm_s", s.ff_pi.ki_kV_per_mm_s},
                       {"lookahead_s", s.ff_pi.lookahead_s}, {"kd_kV_s_per_mm", s.ff_pi.kd_kV_s_per_mm},
                       {"derivative_tau_s", s.ff_pi.derivative_tau_s}, {"engage_s", s.ff_pi.engage_s}};
  } else {
    auto g = nlohmann::ordered_json::array();
    for (const auto& c : s.paper.gains)
      g.push_back({{"kp_V_per_mm", c.kp_V_per_mm}, {"ki_V_per_mm_tick", c.ki_V_per_mm_tick}, {"kd_V_tick_per_mm", c.kd_V_tick_per_mm}});
    // Which gains: Table II's set for a shape and the feedback, or the operator's own.
    j["controller"] = {{"name", "paper"}, {"gains", g}, {"gain_set", paper_gain_set(s)}};
  }
  auto ch = nlohmann::ordered_json::array();
  const auto limits = channel_limits();
  for (std::size_t i = 0; i < kNumChannels; ++i)
    ch.push_back({{"name", kChannelNames[i]}, {"limit_kV", limits[i].limit_kV}, {"slew_kV_per_s", limits[i].slew_kV_per_s},
                  {"amplifier_gain_V_per_V", backend_->amplifiers().info(static_cast<Channel>(i)).gain_V_per_V}});
  j["rig"] = {{"l_m_mm", p.loop.l_m_mm}, {"r_t_mm", p.loop.tendon_map.r_t_mm}, {"q_t_mm", p.loop.tendon_map.q_t_mm},
              {"loop_rate_Hz", 1.0 / p.loop.tick_s}, {"channels", ch}, {"seed", p.rig.seed}};
  const auto m = mocap_status();
  j["mocap"] = {{"source", rig::to_string(m.source)}, {"rate_Hz", m.rate_Hz}};
  if (m.source == rig::MocapSource::kQtm)
    j["mocap"].update({{"simulated_qtm", m.simulated_qtm}, {"host", m.host}, {"port", m.port}, {"body", m.body},
                       {"transport", m.transport}, {"qtm_version", m.stats.qtm_version}, {"frames", m.stats.frames},
                       {"untracked", m.stats.untracked}, {"gaps", m.stats.gaps}});
  j["estimator"] = nlohmann::ordered_json::parse(estimator_json());
  // What the loop closes on: the paper's controller on self-sensing estimates with the paper's
  // front end and model ([P]); every other self-sensing run with ours (lock-in, "estimator").
  const bool paper_ss = s.controller == experiments::ControllerKind::kPaper && s.feedback == rig::Feedback::kSelfSensing;
  j["estimator_in_loop"] = s.feedback == rig::Feedback::kMocap ? "none (mocap feedback)" : paper_ss ? "paper" : "lock-in";
  if (paper_ss) {
    std::string pj;
    {
      std::lock_guard<std::mutex> lock(settings_mu_);
      pj = paper_estimator_json_;
    }
    if (!pj.empty()) j["estimator_paper"] = nlohmann::ordered_json::parse(pj);
  }
  return j.dump(2);
}

Runtime::~Runtime() {
  stop();
  if (cal_thread_.joinable()) cal_thread_.join();
}

std::vector<std::string> Runtime::start() {
  recorder_->start();
  if (qtm_) qtm_->start();  // its own I/O thread; it connects (and reconnects) on its own
  // The loop first: its thread locks memory (mlockall faults in every page) and takes SCHED_FIFO
  // before its first tick, which can take longer than the watchdog's 20 ms. The watchdog starts
  // once the loop is beating.
  recovery_thread_ = std::thread([this] {
    name_this_thread("hasel-recovery");
    recovery_worker();
  });
  auto w = runner_->start();
  spdlog::info("real-time loop: {}", runner_->status().summary());  // issue 11, item 12
  while (runner_->ticks() < 2) std::this_thread::sleep_for(std::chrono::microseconds(100));
  // The independent watchdog guards a process whose outputs act in wall time. Under --time-scale
  // the simulated plant advances only inside the tick, so a stalled loop stalls the physics too
  // and HV cannot act unsupervised; a host stall of 20 ms would only latch a fault that models
  // nothing. As with missed deadlines (tick()), it is armed at time scale 1 only.
  if (cfg_.time_scale == 1.0) watchdog_->start();
  log_thread_running_ = true;
  log_thread_ = std::thread([this] {
    name_this_thread("hasel-events");
    auto sink = [this](const safety::LoggedEntry& le) { on_logged(le); };
    while (log_thread_running_.load()) {
      log_->drain(*supervisor_, sink);
      if (qtm_ && qtm_->connected() != qtm_was_connected_) {
        qtm_was_connected_ = !qtm_was_connected_;
        const auto st = qtm_->stats();
        const auto where = cfg_.mocap.qtm.host + " (" + st.qtm_version + ", protocol 1." + std::to_string(st.version_minor) +
                           ", body '" + cfg_.mocap.qtm.body + "' at index " + std::to_string(st.body_index) + ")";
        const auto text = qtm_was_connected_ ? "QTM connected: " + where : "QTM link lost: " + st.last_error;
        if (qtm_was_connected_) spdlog::info("mocap: {}", text);  // QTMVersion is logged here
        else spdlog::warn("mocap: {}", text);
        post_event(EventKind::kMocap, text);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    log_->drain(*supervisor_, sink);
  });
  return w;
}

void Runtime::stop() {
  if (!runner_ || !runner_->running()) return;
  // Ramp down through the loop itself, then stop it.
  Command c;
  c.kind = CommandKind::kDisarm;
  c.shutdown = true;
  c.owner = CommandOwner::kSubmitter;  // on this stack: the fan-out thread must not delete it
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
  runner_->stop();
  // The recovery worker: a restart in progress finishes first (the driver call cannot be cut).
  for (int i = 0; i < 20000 && recovery_.load(std::memory_order_acquire) == kRecoveryRequested; ++i)
    std::this_thread::sleep_for(std::chrono::microseconds(500));
  const auto shutting_down = safety::CommandResult::refused("refused: shoulderd is shutting down");
  if (pending_reset_ != nullptr) {  // the loop stopped before it could take the answer
    Command& r = *pending_reset_;
    pending_reset_ = nullptr;
    hand_back(r, shutting_down);
  }
  recovery_.store(kRecoveryStop, std::memory_order_release);
  recovery_.notify_one();
  if (recovery_thread_.joinable()) recovery_thread_.join();
  // The loop has stopped: commands it never ran are answered as refused (the fan-out thread
  // completes them; a submitter waiting on its own sees done).
  Command* d = nullptr;
  while (commands_.pop(d)) hand_back(*d, shutting_down);
  watchdog_->stop();
  backend_->deactivate();  // outputs at 0 V, HV enable off, acquisition stopped
  if (qtm_) qtm_->stop();
  extras_->stop();  // the simulated QTM's cameras
  recorder_->stop();  // writes out what is queued; an open run ends "interrupted"
  log_thread_running_ = false;
  if (log_thread_.joinable()) log_thread_.join();
}

std::chrono::nanoseconds Runtime::rig_time() const {
  // The simulated plant's own clock; on hardware the loop's ticks (the DAQ's sample clock).
  return extras_->rig_time(rec_.tick, cfg_.protocol.loop.tick_s);
}

EulerAngles Runtime::current_pose() const {
  // Where the arm is: mocap when it has a fresh frame (a measurement), else the self-sensing
  // estimate inside its training range, else the rest pose; clamped to the workspace so a lead-in
  // always validates. Mocap first: just after arming on self-sensing, the estimate can be inside
  // its range and still 35 deg off (the muscles still charging), and a lead-in from there drove
  // the arm out to it (a CI run of paper_experiment.py, with a 40 s live calibration).
  StateSample s;
  if (!slot_.read(s)) return {};
  const double* p = nullptr;
  if (s.mocap_valid) p = s.mocap_mm;
  else if (s.estimate_valid && s.estimate_in_range) p = s.est_mm;
  if (p == nullptr) return {};
  auto e = euler_from_tip(Eigen::Vector3d(p[0], p[1], p[2]));
  if (!std::isfinite(e.phi_rad) || !std::isfinite(e.theta_rad)) return {};
  // Into the workspace cone (44 deg from rest, along the same direction), which every pose a run
  // names must be in: the reference limiter takes the arm there if it is outside.
  const double lim = control::kWorkspaceConeRad - 1.0 * std::numbers::pi / 180.0;
  if (control::workspace_angle_rad(e.phi_rad, e.theta_rad) > lim) {
    double lo = 0.0, hi = 1.0;  // the angle from rest grows with the scale of (phi, theta)
    for (int i = 0; i < 40; ++i) {
      const double m = 0.5 * (lo + hi);
      (control::workspace_angle_rad(m * e.phi_rad, m * e.theta_rad) > lim ? hi : lo) = m;
    }
    e.phi_rad *= lo;
    e.theta_rad *= lo;
  }
  return e;
}

bool Runtime::needs_paper_model(const ControllerSettings& s) const {
  if (s.controller != experiments::ControllerKind::kPaper || s.feedback != rig::Feedback::kSelfSensing ||
      !startup_paper_fn_)
    return false;
  std::lock_guard<std::mutex> lock(settings_mu_);
  return !paper_model_loaded_;
}

estimation::PolynomialModel Runtime::startup_paper_model() {
  std::lock_guard<std::mutex> lock(paper_fit_mu_);
  if (!startup_paper_) {
    const auto t0 = std::chrono::steady_clock::now();
    startup_paper_ = startup_paper_fn_();
    spdlog::info("the paper's model: fitted on its own mocap runs in virtual time in {:.2f} s, test RMSE phi {:.3f} "
                 "deg, theta {:.3f} deg",
                 std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
                 startup_paper_->metrics().test_rmse_phi_deg, startup_paper_->metrics().test_rmse_theta_deg);
  }
  return *startup_paper_;
}

void Runtime::completed(const Command& c) {
  if (!c.ok()) return;
  if (c.kind == CommandKind::kConfigure && c.paper_model_installed) {
    const auto json = startup_paper_->to_json();  // what the installed fit's paper model is
    std::lock_guard<std::mutex> lock(settings_mu_);
    paper_model_loaded_ = true;
    paper_estimator_json_ = json;
  }
  // A run that brought its own controller (the paper's, on the Table II set for its shape) leaves
  // that set in effect, as Configure does.
  if (c.kind == CommandKind::kConfigure || (c.kind == CommandKind::kRun && c.settings_version != 0)) {
    std::lock_guard<std::mutex> lock(settings_mu_);
    settings_ = c.settings;
    if (c.kind == CommandKind::kConfigure) settings_version_ = c.settings_version;
  }
  if (c.kind == CommandKind::kLimits) {
    std::lock_guard<std::mutex> lock(settings_mu_);
    limits_[c.channel] = c.limits;
  }
  // kLoadModel: the model description was updated by the calibration thread after completion.
}

void Runtime::ramp_down(const std::string& why) {
  spdlog::error("{}", why);
  post_event(EventKind::kRecording, why);
  auto* c = new Command;
  c->kind = CommandKind::kDisarm;  // completion stays null: the fan-out thread only frees it
  if (!submit(c)) {
    delete c;
    deadman_expired();
  }
}

}  // namespace hasel::service
