#include "hasel/service/runtime.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <thread>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "hasel/common/error.h"
#include "hasel/safety/fault_log.h"
#include "hasel/service/request_limits.h"

namespace hasel::service {

namespace {
double wall_time_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}
}  // namespace

Runtime::Runtime(const RuntimeConfig& cfg, std::unique_ptr<drivers::RigBackend> backend)
    : cfg_(cfg), backend_(std::move(backend)) {
  require(cfg.deadman_s >= 0.02 && cfg.deadman_s <= 60.0, "deadman_s", cfg.deadman_s, "must be in [0.02, 60] s");
  const auto& p = cfg.protocol;
  // The simulated rig is calibrated in virtual time before it goes real-time: the estimator, the
  // inverse actuator model and the sensing expectation (experiments::run_calibration). Calibrate
  // over the API refits all three on the live loop.
  cal_ = std::make_unique<experiments::CalibrationResult>(experiments::run_calibration(p));
  model_ = std::make_unique<experiments::LiveCalibrationFit>(
      experiments::LiveCalibrationFit{cal_->lockin_model, cal_->inverse, cal_->expectation});
  auto params = p.rig;
  params.run_stream = 1000;
  if (!backend_) backend_ = std::make_unique<drivers::sim::SimBackend>(params);
  sim_ = dynamic_cast<drivers::sim::SimBackend*>(backend_.get());
  backend_->configure();
  if (!sim_) {
    require(cfg.time_scale == 1.0, "--time-scale", cfg.time_scale, "a hardware backend runs in real time only (1)");
    require(!(cfg.mocap.source == rig::MocapSource::kQtm && cfg.mocap.simulated_qtm), "mocap.qtm.simulated", "true",
            "the simulated QTM serves the simulated rig's cameras; with backend " + backend_->info().name + " use a real QTM");
    // The calibration above fitted the simulated model, not this rig: a placeholder until Calibrate.
    estimator_fitted_.store(false, std::memory_order_release);
  }
  if (!backend_->activate()) throw IoError("backend " + backend_->info().name + ": cannot start: " + backend_->last_error());
  watchdog_ = std::make_unique<safety::Watchdog>(
      backend_->amplifiers(), std::chrono::nanoseconds(static_cast<std::int64_t>(
                                  p.supervisor.thresholds.watchdog_stale_s * 1e9)));  // wall time: it guards the process
  watchdog_->set_hv_enable(&backend_->hv_enable());
  supervisor_ = std::make_unique<safety::Supervisor>(backend_->amplifiers(), p.supervisor, watchdog_.get());
  supervisor_->set_hv_enable(&backend_->hv_enable());
  // The sensing-model check compares each channel with what this rig's calibration expects.
  if (sim_) supervisor_->set_sensing_expectation(&model_->expectation);
  drivers::MotionCapture* mocap = &backend_->mocap();
  if (cfg.mocap.source == rig::MocapSource::kQtm) {
    auto q = cfg.mocap.qtm;
    if (cfg.mocap.simulated_qtm) {
      // The simulated rig's cameras as a QTM on loopback: they report in the simulated lab's frame,
      // at their own rate and latency, untracked during an injected mocap loss.
      drivers::sim::SimQtmCamerasConfig k;
      k.server.base_port = q.base_port;
      k.server.body_name = q.body;
      k.server.rate_Hz = params.mocap.rate_Hz;
      k.R_MR = cfg.mocap.sim_R_MR;
      k.p_MR_mm = cfg.mocap.sim_p_MR_mm;
      cameras_ = std::make_unique<drivers::sim::SimQtmCameras>(k);
      cameras_->start();  // throws IoError when the ports are taken
      q.base_port = static_cast<std::uint16_t>(q.big_endian ? cameras_->server().big_endian_port() - 2
                                                            : cameras_->server().little_endian_port() - 1);
    }
    // Every camera frame is streamed (AllFrames, or a rate at or above the cameras'): only then is
    // the newest offered frame one the client must receive, which lock-step waits for.
    lockstep_ = cameras_ && cfg.time_scale > 1.0 && (q.all_frames || q.rate_Hz >= params.mocap.rate_Hz);
    qtm_ = std::make_unique<drivers::qtm::QtmClient>(
        q, [this] { return std::chrono::nanoseconds(rig_now_ns_.load(std::memory_order_acquire)); });
    mocap = qtm_.get();
  }
  auto loop_cfg = p.loop;
  loop_cfg.reference_limits = {cfg.motion_limits.max_speed_mm_per_s, cfg.motion_limits.max_accel_mm_per_s2};
  loop_ = std::make_unique<rig::RigLoop>(backend_->daq(), *mocap, backend_->amplifiers(), *supervisor_, loop_cfg);
  loop_->set_interlock(&backend_->interlock());
  fe_ = std::make_unique<estimation::LockInFrontEnd>(estimation::LockInConfig{}, backend_->daq().sample_rate_Hz(),
                                                     p.loop.tick_s, backend_->daq().block_size());
  settings_.feedback = cfg.feedback;
  settings_.controller = experiments::ControllerKind::kFfPi;
  settings_.ff_pi = p.ff_pi;
  settings_.paper = control::table_ii_gains(cfg.feedback == rig::Feedback::kMocap ? control::PaperRun::kLemniscateMocap
                                                                                 : control::PaperRun::kLemniscateSelfSensing);
  metrics_ = model_->model.metrics();
  estimator_json_ = model_->model.to_json();
  inverse_ = model_->inverse;
  for (std::size_t i = 0; i < kNumChannels; ++i) limits_[i] = p.supervisor.output.channel[i];
  controller_ = build_controller(settings_);
  loop_->set_front_end(fe_.get());
  loop_->set_estimator(&model_->model);
  loop_->set_feedback(cfg.feedback);
  loop_->set_controller(controller_.get());
  loop_->set_watchdog(watchdog_.get());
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
  recorder_ = std::make_unique<Recorder>(cfg.runs_dir);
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
  m.lockstep_waits = lockstep_waits_.load(std::memory_order_relaxed);
  m.stats = qtm_->stats();
  return m;
}

std::string Runtime::estimator_json() const {
  std::lock_guard<std::mutex> lock(settings_mu_);
  return estimator_json_;
}

std::string Runtime::run_meta(const std::string& trajectory) const {
  nlohmann::ordered_json j;
  const auto& p = cfg_.protocol;
  const auto s = settings();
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
  j["trajectory"] = trajectory;
  j["feedback"] = experiments::to_string(s.feedback);
  if (s.controller == experiments::ControllerKind::kFfPi) {
    j["controller"] = {{"name", "ff-pi"}, {"kp_kV_per_mm", s.ff_pi.kp_kV_per_mm}, {"ki_kV_per_mm_s", s.ff_pi.ki_kV_per_mm_s},
                       {"lookahead_s", s.ff_pi.lookahead_s}};
  } else {
    auto g = nlohmann::ordered_json::array();
    for (const auto& c : s.paper.gains)
      g.push_back({{"kp_V_per_mm", c.kp_V_per_mm}, {"ki_V_per_mm_tick", c.ki_V_per_mm_tick}, {"kd_V_tick_per_mm", c.kd_V_tick_per_mm}});
    j["controller"] = {{"name", "paper"}, {"gains", g}};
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
  recovery_thread_ = std::thread([this] { recovery_worker(); });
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
    auto sink = [this](const safety::LoggedEntry& le) {
      // Typed from the log, never parsed back from its line.
      EventRecord e;
      e.json = le.json;
      e.kind = event_kind(le.kind);
      e.wall_time_s = le.wall_time_s;
      if (le.kind == safety::LoggedEntry::Kind::kState || le.kind == safety::LoggedEntry::Kind::kReset) {
        e.from = le.from;
        e.to = le.to;
      }
      if (le.channel >= 0 && le.channel < static_cast<int>(kNumChannels)) e.channel = le.channel;
      if (le.kind == safety::LoggedEntry::Kind::kFault) {
        e.fault = le.code;
        e.text = std::string(safety::to_string(le.code)) + (le.immediate ? " (immediate)" : " (ramp)");
      } else {
        e.text = le.text;
      }
      e.text = sanitize(e.text, kMaxEventTextBytes);  // a reset's reason, a channel name: client text
      append_event(std::move(e));
    };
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
  if (pending_reset_ != nullptr) {  // the loop stopped before it could take the answer
    Command& r = *pending_reset_;
    pending_reset_ = nullptr;
    r.result = safety::CommandResult::refused("refused: shoulderd is shutting down");
    r.state_after = supervisor_->state();
    const bool to_fanout = r.owner == CommandOwner::kFanout;
    r.done.store(true, std::memory_order_release);
    if (to_fanout) done_.push(&r);
  }
  recovery_.store(kRecoveryStop, std::memory_order_release);
  recovery_.notify_one();
  if (recovery_thread_.joinable()) recovery_thread_.join();
  // The loop has stopped: commands it never ran are answered as refused (the fan-out thread
  // completes them; a submitter waiting on its own sees done).
  Command* d = nullptr;
  while (commands_.pop(d)) {
    d->result = safety::CommandResult::refused("refused: shoulderd is shutting down");
    d->state_after = supervisor_->state();
    const bool to_fanout = d->owner == CommandOwner::kFanout;  // before done: an owner may free it at once
    d->done.store(true, std::memory_order_release);
    if (to_fanout) done_.push(d);
  }
  watchdog_->stop();
  backend_->deactivate();  // outputs at 0 V, HV enable off, acquisition stopped
  if (qtm_) qtm_->stop();
  if (cameras_) cameras_->stop();
  recorder_->stop();  // writes out what is queued; an open run ends "interrupted"
  log_thread_running_ = false;
  if (log_thread_.joinable()) log_thread_.join();
}

std::chrono::nanoseconds Runtime::rig_time() const {
  // The simulated plant's own clock; on hardware the loop's ticks, one DAQ block each: the DAQ's
  // sample clock, which paces the loop.
  if (sim_) return sim_->rig().now();
  return std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(rec_.tick + 1) * cfg_.protocol.loop.tick_s * 1e9));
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

void Runtime::completed(const Command& c) {
  if (!c.ok()) return;
  if (c.kind == CommandKind::kConfigure) {
    std::lock_guard<std::mutex> lock(settings_mu_);
    settings_ = c.settings;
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

std::string_view to_string(EventKind k) {
  switch (k) {
    case EventKind::kState: return "state";
    case EventKind::kFault: return "fault";
    case EventKind::kReset: return "reset";
    case EventKind::kLimits: return "limits";
    case EventKind::kRefused: return "refused";
    case EventKind::kLease: return "lease";
    case EventKind::kCalibration: return "calibration";
    case EventKind::kEStop: return "estop";
    case EventKind::kInject: return "inject";
    case EventKind::kMocap: return "mocap";
    case EventKind::kRecording: return "recording";
    case EventKind::kRecovery: return "recovery";
  }
  return "unknown";
}

EventKind event_kind(safety::LoggedEntry::Kind k) {
  using L = safety::LoggedEntry::Kind;
  switch (k) {
    case L::kState: return EventKind::kState;
    case L::kFault: return EventKind::kFault;
    case L::kReset: return EventKind::kReset;
    case L::kLimits: return EventKind::kLimits;
    case L::kRefused: return EventKind::kRefused;
  }
  return EventKind::kState;
}

void Runtime::post_event(EventKind kind, const std::string& raw_text) {
  const std::string text = sanitize(raw_text, kMaxEventTextBytes);
  nlohmann::ordered_json j;
  j["kind"] = to_string(kind);
  j["wall_time_s"] = wall_time_s();
  j["text"] = text;
  EventRecord e;
  e.kind = kind;
  e.wall_time_s = j["wall_time_s"];
  e.text = text;
  e.json = j.dump();
  append_event(std::move(e));
}

std::size_t EventRecord::bytes() const {
  return sizeof(EventRecord) + text.capacity() + json.capacity();
}

void Runtime::append_event(EventRecord e) {
  e.text.shrink_to_fit();
  e.json.shrink_to_fit();
  std::lock_guard<std::mutex> lock(ev_mu_);
  e.sequence = ++ev_seq_;
  ev_bytes_ += e.bytes();
  events_.push_back(std::move(e));
  // Bounded by configuration, whatever the clients send: a count and a byte budget.
  while (events_.size() > 1 && (events_.size() > cfg_.event_history_max_events || ev_bytes_ > cfg_.event_history_max_bytes)) {
    ev_bytes_ -= events_.front().bytes();
    events_.pop_front();
  }
}

std::vector<EventRecord> Runtime::events_after(std::uint64_t after, std::size_t max) const {
  std::vector<EventRecord> out;
  std::lock_guard<std::mutex> lock(ev_mu_);
  for (const auto& e : events_) {
    if (e.sequence <= after) continue;
    out.push_back(e);
    if (out.size() >= max) break;
  }
  return out;
}

std::uint64_t Runtime::last_event_sequence() const {
  std::lock_guard<std::mutex> lock(ev_mu_);
  return ev_seq_;
}

// ---- live calibration ---------------------------------------------------------------------------

std::string_view to_string(CalibrationPhase p) {
  switch (p) {
    case CalibrationPhase::kIdle: return "idle";
    case CalibrationPhase::kMoving: return "moving";
    case CalibrationPhase::kFitting: return "fitting";
    case CalibrationPhase::kLoaded: return "loaded";
    case CalibrationPhase::kCancelled: return "cancelled";
    case CalibrationPhase::kFailed: return "failed";
  }
  return "unknown";
}

CalibrationProgress Runtime::calibration_progress() const {
  std::lock_guard<std::mutex> lock(cal_mu_);
  return progress_;
}

void Runtime::set_progress(const std::function<void(CalibrationProgress&)>& f) {
  std::lock_guard<std::mutex> lock(cal_mu_);
  f(progress_);
  ++progress_.version;
}

CalibrationStart Runtime::start_calibration(double duration_s, std::uint64_t seed) {
  using R = CalibrationStart::Refusal;
  if (cal_busy_.exchange(true)) return {R::kBusy, "a calibration is already in progress"};
  std::unique_ptr<control::Trajectory> traj;
  double c_rest_from_s = 0.0;
  try {
    auto w = experiments::live_calibration_waypoints(l_m_mm(), duration_s, seed);
    // Then the rest pose at 0 V (the loop swaps in a zero controller from duration_s on), as the
    // boot calibration's phase R: else the fitted estimator has never seen the pose every run
    // starts from, and reads it out of range (issue 11, item 5).
    w.push_back({duration_s + experiments::kLiveCalibrationRest_s, 0.0, 0.0});
    traj = control::make_waypoints(l_m_mm(), w);
    // Start where the arm is (a 2 s lead-in), like every run.
    auto seq = std::make_unique<control::Sequenced>(l_m_mm(), current_pose(), std::move(traj), 2.0, 0.0, 1);
    c_rest_from_s = seq->main_start_s() + duration_s;
    traj = std::move(seq);
    control::check_motion_limits(*traj, cfg_.motion_limits, cfg_.protocol.loop.tick_s, "calibration");
  } catch (const InvalidArgument& e) {
    cal_busy_ = false;
    return {R::kInvalid, e.what()};
  }
  if (cal_thread_.joinable()) cal_thread_.join();
  cal_end_ = 0;
  experiments::LiveCalibrationSample drop;
  while (cal_q_->pop(drop)) {
  }
  set_progress([](CalibrationProgress& p) {
    const auto v = p.version;
    p = CalibrationProgress{};
    p.version = v;
    p.phase = CalibrationPhase::kMoving;
  });
  auto* c = new Command;
  c->kind = CommandKind::kCalibrate;
  c->trajectory = std::move(traj);
  c->rest_from_s = c_rest_from_s;
  c->description = "calibration: duration_s " + std::to_string(duration_s) + ", seed " + std::to_string(seed);
  c->owner = CommandOwner::kSubmitter;  // the calibration thread waits for it and frees it
  if (!submit(c)) {
    delete c;
    cal_busy_ = false;
    set_progress([](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = "the command queue is full; retry"; });
    return {R::kQueueFull, "the command queue is full; retry"};
  }
  post_event(EventKind::kCalibration, c->description);
  cal_thread_ = std::thread([this, c, duration_s, seed] {
    std::unique_ptr<Command> own(c);
    // done is set by the loop, or by stop() for a command the loop never ran.
    while (!c->done.load(std::memory_order_acquire)) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    if (!c->ok()) {
      set_progress([&](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = std::string(c->message_view()); });
      post_event(EventKind::kCalibration, "refused: " + std::string(c->message_view()));
      cal_busy_ = false;
      return;
    }
    std::string error;
    if (recorder_->begin_run(c->run_number, run_meta(c->description), 2.0, error).empty()) {  // a calibration is a recorded run too
      ramp_down("recording failed: " + error + "; the calibration is stopped and the rig ramps down");
      set_progress([&](CalibrationProgress& p) { p.phase = CalibrationPhase::kFailed; p.message = "recording failed: " + error; });
      cal_busy_ = false;
      return;
    }
    calibration_worker(duration_s, seed);
    cal_busy_ = false;
  });
  return {};
}

void Runtime::calibration_worker(double duration_s, std::uint64_t seed) {
  std::vector<experiments::LiveCalibrationSample> samples;
  samples.reserve(static_cast<std::size_t>((duration_s + 3.0) / cfg_.protocol.loop.tick_s));
  const double total_s = duration_s + 2.0 + experiments::kLiveCalibrationRest_s;  // lead-in, path, rest
  auto drain = [&] {
    experiments::LiveCalibrationSample s;
    while (cal_q_->pop(s)) samples.push_back(s);
  };
  int end = 0;
  while ((end = cal_end_.load(std::memory_order_acquire)) == 0 && runner_->running()) {
    drain();
    const double f = std::min(1.0, static_cast<double>(samples.size()) * cfg_.protocol.loop.tick_s / total_s);
    set_progress([&](CalibrationProgress& p) {
      p.fraction = f;
      p.samples = samples.size();
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  drain();
  if (end != 1) {
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kCancelled;
      p.samples = samples.size();
      p.message = "the rig left Running before the calibration path ended (cancel, stop or fault); nothing was loaded";
    });
    post_event(EventKind::kCalibration, "cancelled; nothing loaded");
    return;
  }
  set_progress([&](CalibrationProgress& p) {
    p.phase = CalibrationPhase::kFitting;
    p.fraction = 1.0;
    p.samples = samples.size();
  });
  auto* c = new Command;
  c->kind = CommandKind::kLoadModel;
  c->owner = CommandOwner::kSubmitter;
  std::unique_ptr<Command> own(c);
  try {
    c->fit = std::make_unique<experiments::LiveCalibrationFit>(experiments::fit_live_calibration(
        samples, cfg_.protocol, "live: spiral + random hops over " + std::to_string(duration_s) + " s", seed));
  } catch (const Error& e) {
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kFailed;
      p.message = e.what();
    });
    post_event(EventKind::kCalibration, std::string("fit failed: ") + e.what());
    return;
  }
  const auto metrics = c->fit->model.metrics();
  const auto json = c->fit->model.to_json();
  const auto inverse = c->fit->inverse;
  control::ActuatorInverseModel model_inverse_before;
  {
    std::lock_guard<std::mutex> lock(settings_mu_);
    model_inverse_before = inverse_;
    inverse_ = inverse;  // controllers built from now on use the new inverse model
  }
  auto s = settings();
  if (s.controller == experiments::ControllerKind::kFfPi) c->controller = build_controller(s);
  // The loop may be stopping (shutdown): then the command is answered as refused by stop().
  while (!submit(c)) {
    if (!runner_->running()) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  while (!c->done.load(std::memory_order_acquire)) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  if (!c->ok()) {
    {
      std::lock_guard<std::mutex> lock(settings_mu_);
      inverse_ = model_inverse_before;
    }
    set_progress([&](CalibrationProgress& p) {
      p.phase = CalibrationPhase::kFailed;
      p.message = "fitted, but not loaded: " + std::string(c->message_view());
    });
    post_event(EventKind::kCalibration, "fitted, not loaded: " + std::string(c->message_view()));
    return;
  }
  {
    std::lock_guard<std::mutex> lock(settings_mu_);
    metrics_ = metrics;
    estimator_json_ = json;
  }
  set_progress([&](CalibrationProgress& p) {
    p.phase = CalibrationPhase::kLoaded;
    p.test_rmse_phi_deg = metrics.test_rmse_phi_deg;
    p.test_rmse_theta_deg = metrics.test_rmse_theta_deg;
    p.message = "estimator, inverse model and sensing expectation loaded";
  });
  char buf[160];
  std::snprintf(buf, sizeof buf, "loaded: test RMSE phi %.3f deg, theta %.3f deg (%zu samples)", metrics.test_rmse_phi_deg,
                metrics.test_rmse_theta_deg, samples.size());
  post_event(EventKind::kCalibration, buf);
}

// ---- the loop thread ----------------------------------------------------------------------------

// Runs on the loop thread, between ticks. Allocation-free: every object a command brings in was
// built by the submitter, and what it replaces goes back in the command.
namespace {
std::string_view command_name(CommandKind k) {
  switch (k) {
    case CommandKind::kArm: return "arm";
    case CommandKind::kDisarm: return "disarm";
    case CommandKind::kRun: return "run";
    case CommandKind::kCancel: return "cancel";
    case CommandKind::kReset: return "reset";
    case CommandKind::kConfigure: return "configure";
    case CommandKind::kCalibrate: return "calibrate";
    case CommandKind::kLoadModel: return "load_model";
    case CommandKind::kLimits: return "set_limits";
    case CommandKind::kInjectFault: return "inject_fault";
  }
  return "command";
}
}  // namespace

namespace {
constexpr const char* kNoRigEstimator =
    "refused: self-sensing needs an estimator fitted on this rig; run Calibrate (it closes the loop on mocap) first";
}  // namespace

void Runtime::execute(Command& c) {
  auto r = safety::CommandResult::accepted();
  using S = safety::SupervisorState;
  const S st = supervisor_->state();
  switch (c.kind) {
    case CommandKind::kArm:
      if (loop_->feedback() == rig::Feedback::kSelfSensing && !estimator_fitted_.load(std::memory_order_relaxed)) {
        r = safety::CommandResult::refused("%s", kNoRigEstimator);
        break;
      }
      r = supervisor_->arm(loop_->feedback() == rig::Feedback::kSelfSensing, true);
      if (r.ok && c.trajectory) {
        // Arming never moves the arm. Disarmed has held 0 V, so the arm hangs at rest: Armed holds
        // the rest pose (c.trajectory, built by the submitter) from a reference at rest, never the
        // last run's end, and the controller starts afresh. Only a run moves it from here.
        std::swap(trajectory_, c.trajectory);
        loop_->set_trajectory(trajectory_.get());
        loop_->reset_reference(trajectory_->sample(0.0).p_mm);
        controller_->reset();
      }
      break;
    case CommandKind::kDisarm:
      if (c.shutdown && st == S::kRunning) run_interrupted_ = true;
      if (st == S::kArming || st == S::kArmed || st == S::kRunning) supervisor_->stop();  // a ramp: the arm hangs on gravity
      break;
    case CommandKind::kRun:
    case CommandKind::kCalibrate:
      if (st != S::kArmed) {
        r = safety::CommandResult::refused("refused: running needs state armed, not %s", safety::to_string(st).data());
        break;
      }
      std::swap(trajectory_, c.trajectory);
      loop_->set_trajectory(trajectory_.get());
      if (c.kind == CommandKind::kCalibrate) {
        feedback_before_cal_ = loop_->feedback();
        loop_->set_feedback(rig::Feedback::kMocap);  // calibration closes the loop on mocap ([P])
        calibrating_ = true;
        cal_rest_from_s_ = c.rest_from_s;
        cal_resting_ = false;
      }
      controller_->reset();
      r = supervisor_->start_running();
      if (r.ok) {
        c.run_number = active_run_ = ++run_seq_;
        run_cancelled_ = false;
        run_interrupted_ = false;
      }
      break;
    case CommandKind::kCancel:
      if (st != S::kRunning) {
        r = safety::CommandResult::refused("refused: nothing is running (state %s)", safety::to_string(st).data());
        break;
      }
      std::swap(trajectory_, c.trajectory);
      loop_->set_trajectory(trajectory_.get());
      supervisor_->finish_running();  // hold where it is
      run_cancelled_ = true;
      break;
    case CommandKind::kReset:
      if (backend_->needs_recovery() && (st == S::kFault || st == S::kEStopped) && !c.reason.empty()) {
        // Latched, so the outputs are at 0 V and HV enable is off: the devices can be restarted.
        // The worker does it; tick() finishes this command once it has answered.
        if (pending_reset_ != nullptr) {
          r = safety::CommandResult::refused("refused: a reset is already restarting the DAQ");
          break;
        }
        pending_reset_ = &c;
        recovery_.store(kRecoveryRequested, std::memory_order_release);
        recovery_.notify_one();
        return;
      }
      r = supervisor_->reset(c.reason);
      break;
    case CommandKind::kConfigure:
      if (st == S::kArming || st == S::kRunning || st == S::kStopping) {
        r = safety::CommandResult::refused("refused: configure only while not running (state %s)",
                                           safety::to_string(st).data());
        break;
      }
      if (c.settings.feedback == rig::Feedback::kSelfSensing && !estimator_fitted_.load(std::memory_order_relaxed) &&
          st != S::kDisarmed && st != S::kFault && st != S::kEStopped) {
        r = safety::CommandResult::refused("%s", kNoRigEstimator);
        break;
      }
      loop_->set_feedback(c.settings.feedback);
      if (c.controller) {
        std::swap(controller_, c.controller);
        controller_->reset();
        loop_->set_controller(controller_.get());
      }
      break;
    case CommandKind::kLoadModel:
      if (st == S::kRunning || st == S::kArming) {
        // Between runs only; the calibration thread submits it once the path has ended.
        r = safety::CommandResult::refused("refused: a model loads only while not running (state %s)",
                                           safety::to_string(st).data());
        break;
      }
      std::swap(model_, c.fit);
      loop_->set_estimator(&model_->model);
      supervisor_->set_sensing_expectation(&model_->expectation);
      estimator_fitted_.store(true, std::memory_order_release);  // fitted on this rig, live
      if (c.controller) {
        std::swap(controller_, c.controller);
        controller_->reset();
        loop_->set_controller(controller_.get());
      }
      break;
    case CommandKind::kLimits:
      r = supervisor_->set_limits(c.channel, c.limits);
      break;
    case CommandKind::kInjectFault:
      if (!sim_) {  // the service refuses it first; a last line
        r = safety::CommandResult::refused("refused: fault injection exists only on the simulated rig");
        break;
      }
      if (c.clear_faults) sim_->rig().clear_faults();
      sim_->rig().swap_fault_script(c.script, c.fired);  // built off the loop; the old one leaves with c
      break;
  }
  finish(c, r);
}

void Runtime::finish(Command& c, const safety::CommandResult& r) {
  if (!r.ok) supervisor_->log_refused(command_name(c.kind), r);  // every refusal is in the safety log
  c.result = r;
  c.state_after = supervisor_->state();
  // Read the ownership before done: once done is set, a submitter that owns `c` may free it.
  const bool to_fanout = c.owner == CommandOwner::kFanout;
  c.done.store(true, std::memory_order_release);
  if (to_fanout) done_.push(&c);
}

bool Runtime::reset_recovering() {
  switch (recovery_.load(std::memory_order_acquire)) {
    case kRecoveryRequested:
      // The worker owns the devices. The loop is alive and keeps the watchdog fed; on a DAQ-paced
      // loop there is no read to wait in, so the slot is slept instead of spun.
      watchdog_->heartbeat();
      if (daq_paced_)
        std::this_thread::sleep_for(std::chrono::nanoseconds(static_cast<std::int64_t>(cfg_.protocol.loop.tick_s * 1e9)));
      return true;
    case kRecovered:
      recovery_.store(kRecoveryIdle, std::memory_order_relaxed);
      reset_settle_ticks_ = kResetSettleTicks;
      return false;
    case kRecoveryFailed: {
      recovery_.store(kRecoveryIdle, std::memory_order_relaxed);
      Command& c = *pending_reset_;
      pending_reset_ = nullptr;
      finish(c, safety::CommandResult::refused("refused: the %s backend did not restart: %s; the fault stays latched",
                                               backend_name_.c_str(), recovery_error_.data()));
      return false;
    }
    default: return false;
  }
}

void Runtime::recovery_worker() {
  for (;;) {
    recovery_.wait(kRecoveryIdle, std::memory_order_acquire);
    const int rs = recovery_.load(std::memory_order_acquire);
    if (rs == kRecoveryStop) return;
    if (rs != kRecoveryRequested) {  // an answer the loop has not taken yet
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
      continue;
    }
    spdlog::warn("reset: restarting the {} backend's devices (outputs at 0 V, HV enable off)", backend_name_);
    const bool ok = backend_->recover();
    std::string err = ok ? std::string() : backend_->last_error();
    if (err.empty() && !ok) err = "no error text";
    std::snprintf(recovery_error_.data(), recovery_error_.size(), "%s", err.c_str());
    if (ok) recoveries_.fetch_add(1, std::memory_order_relaxed);
    if (ok) spdlog::info("reset: the {} backend restarted", backend_name_);
    else spdlog::error("reset: the {} backend did not restart: {}", backend_name_, err);
    post_event(EventKind::kRecovery, ok ? "devices restarted for a reset" : "the devices did not restart: " + err);
    recovery_.store(ok ? kRecovered : kRecoveryFailed, std::memory_order_release);
  }
}

void Runtime::tick(std::uint32_t missed_periods) {
  if (lockstep_ && cameras_->last_offered() != 0 && qtm_->connected()) {
    // Co-simulation under --time-scale: the simulated QTM's frames cross real sockets and threads
    // in wall time, and at x20 a 5 ms host stall of those threads would be 100 ms of rig time, a
    // mocap loss that models nothing. So the simulated rig waits for the frames it has handed out:
    // this tick's slot passes without a tick (plant, loop and supervisor all pause together, as in
    // a loop stall under --time-scale) until the client has the newest one. Never a wait: at most
    // kMaxLockstepSkips slots in a row, then the loop goes on and a real loss ages as it should.
    // A client that stays behind that long (a frozen stream) is left behind: no more waiting
    // until it has caught up, so the rig never crawls at one tick per kMaxLockstepSkips.
    drivers::MocapFrame f;
    const bool caught_up = qtm_->latest(f) && f.frame_number >= cameras_->last_offered();
    if (caught_up) lockstep_given_up_ = false;
    if (!caught_up && !lockstep_given_up_) {
      if (++lockstep_skips_ < kMaxLockstepSkips) {
        lockstep_waits_.fetch_add(1, std::memory_order_relaxed);
        return;
      }
      lockstep_given_up_ = true;
    }
  }
  lockstep_skips_ = 0;
  if (pending_reset_ != nullptr && reset_recovering()) return;
  // A deadline is physical only in real time. The simulated rig's plant advances inside the tick,
  // so under --time-scale a late tick cannot let HV act unsupervised: misses are then counted by
  // the runner but not reported to the supervisor.
  if (missed_periods > 0 && cfg_.time_scale == 1.0) loop_->note_missed_periods(missed_periods);
  // Commands between sense-to-output passes: a few per tick, never blocking.
  for (int i = 0; i < 4; ++i) {
    Command* c = nullptr;
    if (!commands_.pop(c)) break;
    execute(*c);
  }
  loop_->tick(rec_);
  if (pending_reset_ != nullptr && reset_settle_ticks_ > 0 && --reset_settle_ticks_ == 0) {
    Command& c = *pending_reset_;
    pending_reset_ = nullptr;
    finish(c, supervisor_->reset(c.reason));  // on blocks the restarted devices delivered
  }
  late_held_.store(supervisor_->timing_counters().late_ticks, std::memory_order_relaxed);
  wd_trips_at_rest_.store(supervisor_->timing_counters().watchdog_trips_at_rest, std::memory_order_relaxed);
  rig_now_ns_.store(rig_time().count(), std::memory_order_release);  // the QTM client's clock
  // The cameras' frames of this block go out over the RT protocol as captured (wait-free: a queue
  // and an eventfd write), and the loop reads them back through qtm_ on a later tick. The
  // hand-over (to the end of this tick, then the network, then the next tick's read) is the
  // camera-to-client latency here: 5-10 ms at 200 Hz, where the in-process path models 4 ms plus
  // the wait for the next tick (docs/MOCAP.md).
  if (cameras_) cameras_->offer_captures(sim_->rig());  // simulated QTM: the simulated rig only
  if (supervisor_->state() == safety::SupervisorState::kRunning && trajectory_ && rec_.t_s >= trajectory_->duration_s())
    supervisor_->finish_running();

  if (calibrating_) {
    if (rec_.state == safety::SupervisorState::kRunning && !cal_resting_ && rec_.t_s >= cal_rest_from_s_) {
      loop_->set_controller(&rest_controller_);  // the rest phase: 0 V from the next tick
      cal_resting_ = true;
    }
    if (rec_.state == safety::SupervisorState::kRunning) {
      experiments::LiveCalibrationSample cs;
      cs.at_rest = rec_.t_s >= cal_rest_from_s_ + experiments::kLiveCalibrationRestSettle_s;
      cs.sensing_V = rec_.sensing_V;
      cs.commanded_kV = rec_.commanded_kV;
      cs.q_mocap_mm = rec_.q_mocap_mm;
      cs.phi_mocap_rad = rec_.phi_mocap_rad;
      cs.theta_mocap_rad = rec_.theta_mocap_rad;
      cs.mocap_valid = rec_.mocap_valid;
      cal_q_->push(cs);  // wait-free; the calibration thread drains it every 20 ms
    }
    if (supervisor_->state() != safety::SupervisorState::kRunning) {
      calibrating_ = false;
      loop_->set_feedback(feedback_before_cal_);
      if (cal_resting_) {  // Armed holds with the run's controller again, from 0 V and at rest
        controller_->reset();
        loop_->set_controller(controller_.get());
        cal_resting_ = false;
      }
      const bool completed = trajectory_ && rec_.t_s >= trajectory_->duration_s() &&
                             supervisor_->state() == safety::SupervisorState::kArmed;
      cal_end_.store(completed ? 1 : 2, std::memory_order_release);
    }
  }

  StateSample s;
  s.sequence = rec_.tick;
  s.t_s = std::chrono::duration<double>(rig_time()).count();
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
  s.compute_s = runner_->last_compute_s();
  s.published_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                       std::chrono::steady_clock::now().time_since_epoch()).count();
  // Recording: every Running tick, tagged with its run; the tick the run ends, an end marker that
  // says how. The recorder routes rows by these, never by a later look at the state. Tagged before
  // publishing, so the fan-out thread sees the end too.
  const bool recorded = active_run_ != 0;
  if (recorded) {
    s.run = active_run_;
    if (s.state != safety::SupervisorState::kRunning) {
      using S = safety::SupervisorState;
      const RunEnd end = run_cancelled_      ? RunEnd::kCancelled
                         : run_interrupted_ ? RunEnd::kInterrupted
                         : s.state == S::kArmed    ? RunEnd::kCompleted
                         : s.state == S::kFault    ? RunEnd::kFault
                         : s.state == S::kEStopped ? RunEnd::kEStopped
                                                   : RunEnd::kStopped;
      s.run_end = static_cast<std::uint8_t>(end);
      active_run_ = 0;
    }
  }
  slot_.publish(s);
  state_q_->push(s);  // wait-free; full means the fan-out thread is behind: subscribers see a gap
  // Wake the fan-out thread: a futex wake at most, never a wait (released only when taken).
  published_.notify();
  if (recorded) recorder_->push(s);  // wait-free

  if (wave_subs_.load(std::memory_order_relaxed) > 0) {
    const auto& b = loop_->last_block();
    auto& w = *wave_scratch_;
    w.sequence = rec_.tick;
    w.t_s = s.t_s;
    w.sample_rate_Hz = b.sample_rate_Hz;
    w.volts_per_code = b.volts_per_code;
    const std::size_t n = std::min(b.num_samples, WaveformSample::kMaxCodes / kNumChannels);
    w.num_samples = static_cast<std::uint32_t>(n);
    std::copy_n(b.codes.begin(), static_cast<std::ptrdiff_t>(n * kNumChannels), w.codes.begin());
    wave_slot_.publish(w);
  }
}

}  // namespace hasel::service
