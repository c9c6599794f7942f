// The observer's calls: GetInfo, the streams, the fault log, the runs and their downloads.
#include "grpc_common.h"
#include "hasel/service/parse_errors.h"

namespace hasel::service {

// ---- reading ------------------------------------------------------------------------------------

grpc::ServerUnaryReactor* ShoulderService::GetInfo(CallbackServerContext* ctx, const pb::GetInfoRequest*, pb::RigInfo* info) {
  grpc::Status denied;
  const auto id = authorize(ctx, Role::kObserver, denied);
  if (!id) return done(ctx, denied);
  const auto& cfg = rt_.config();
  const auto& p = cfg.protocol;
  const auto s = rt_.settings();
  const auto m = rt_.estimator_metrics();
  const auto limits = rt_.channel_limits();
  info->set_software_version(p.software_version);
  info->set_api_version("hasel.shoulder.v1");
  const auto backend = rt_.backend_info();  // the amplifiers as the backend drives them
  info->set_backend(backend.name);
  for (const auto& d : backend.devices) {
    auto* di = info->add_devices();
    di->set_name(d.name);
    di->set_role(d.role);
    di->set_description(d.description);
  }
  info->set_daq_paced(backend.pacing == drivers::LoopPacing::kDaqClock);
  info->set_fault_injection(rt_.fault_injection());
  info->set_estimator_fitted(rt_.estimator_fitted_on_this_rig());
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    auto* ch = info->add_channels();
    ch->set_name(std::string(kChannelNames[i]));
    ch->set_amplifier(backend.amplifiers[i].model);
    ch->set_amplifier_gain_v_per_v(backend.amplifiers[i].gain_V_per_V);
    ch->set_limit_kv(limits[i].limit_kV);
    ch->set_slew_kv_per_s(limits[i].slew_kV_per_s);
  }
  info->set_l_m_mm(p.loop.l_m_mm);
  info->set_r_t_mm(p.loop.tendon_map.r_t_mm);
  info->set_q_t_mm(p.loop.tendon_map.q_t_mm);
  info->set_loop_rate_hz(1.0 / p.loop.tick_s);
  info->set_sensing_rate_hz(rt_.sensing_rate_Hz());  // the backend's DAQ, not the simulator's parameters
  info->set_waveform_sample_rate_hz(rt_.sensing_rate_Hz());
  if (backend.clock_alignment) {
    auto* a = info->mutable_clock_alignment();
    a->set_slips(backend.clock_alignment->slips);
    a->set_skew_samples(backend.clock_alignment->skew_samples);
    a->set_peak_skew_samples(backend.clock_alignment->peak_skew_samples);
    a->set_start_gap_samples(backend.clock_alignment->start_gap_samples);
  }
  info->set_device_recoveries(rt_.device_recoveries());
  info->set_devices_restarting(rt_.devices_restarting());
  info->set_time_scale(cfg.time_scale);
  info->set_estimator_loaded(true);
  info->set_estimator_test_rmse_phi_deg(m.test_rmse_phi_deg);
  info->set_estimator_test_rmse_theta_deg(m.test_rmse_theta_deg);
  info->set_estimator_covered_cone_deg(m.covered_cone_deg);
  try {
    info->set_estimator_provenance(nlohmann::json::parse(rt_.estimator_json()).value("provenance", nlohmann::json{}).dump());
  } catch (const nlohmann::json::exception&) {
    info->set_estimator_provenance("{}");
  }
  info->set_feedback(experiments::to_string(s.feedback));
  info->set_controller(experiments::to_string(s.controller));
  info->set_feedback_mode(to_proto(s.feedback));
  info->set_controller_kind(to_proto(s.controller));
  to_proto(s.ff_pi, info->mutable_ff_pi_gains());
  to_proto(s.paper, info->mutable_paper_gains());
  info->set_table_ii_gains(s.paper_table_ii);
  info->set_paper_gain_set(paper_gain_set(s));
  const auto& ml = cfg.motion_limits;
  auto* lim = info->mutable_motion_limits();
  lim->set_max_speed_mm_per_s(ml.max_speed_mm_per_s);
  lim->set_max_accel_mm_per_s2(ml.max_accel_mm_per_s2);
  lim->set_max_points(static_cast<std::uint32_t>(ml.max_points));
  lim->set_sphere_tolerance_mm(ml.sphere_tolerance_mm);
  lim->set_cone_half_angle_rad(control::kWorkspaceConeRad);
  lim->set_max_duration_s(ml.max_duration_s);
  info->set_deadman_s(cfg.deadman_s);
  info->mutable_teleop()->set_hold_after_s(cfg.teleop.hold_after_s);
  info->mutable_teleop()->set_max_jerk_mm_per_s3(cfg.teleop.max_jerk_mm_per_s3);
  {  // issue 11, item 12: the loop's host and timing bounds
    const auto& rs = rt_.runner().status();  // written before start() returned
    const auto& th = p.supervisor.thresholds;
    auto* ri = info->mutable_realtime();
    ri->set_preempt_rt(rs.preempt_rt);
    ri->set_sched_fifo(rs.fifo_granted);
    ri->set_mlockall(rs.mlock_granted);
    ri->set_cpu_affinity(rs.affinity);
    ri->set_pinned(rs.pinned);
    ri->set_watchdog_stale_s(th.watchdog_stale_s);
    ri->set_deadline_misses_to_fault(th.deadline_misses_to_fault);
    ri->set_deadline_misses_in_window(th.deadline_misses_in_window);
    ri->set_deadline_window_s(th.deadline_window_s);
    ri->set_timing_profile(std::string(safety::to_string(cfg.timing_profile)));
    const auto& run = rt_.runner();
    const auto tally = rt_.timing_tally();
    const auto secs = [](std::chrono::nanoseconds d) { return std::chrono::duration<double>(d).count(); };
    ri->set_ticks(run.ticks());
    ri->set_late_ticks(run.overruns());
    ri->set_missed_periods(run.missed_periods());
    ri->set_longest_stall_s(secs(run.longest_stall()));
    ri->set_late_ticks_held(tally.late_ticks_held);
    ri->set_watchdog_trips_at_rest(tally.watchdog_trips_at_rest);
    ri->set_wake_jitter_p99_s(secs(run.wake_jitter().quantile(0.99)));
    ri->set_wake_jitter_max_s(secs(run.wake_jitter().max()));
    ri->set_compute_p99_s(secs(run.compute_time().quantile(0.99)));
    ri->set_compute_max_s(secs(run.compute_time().max()));
  }
  {
    const auto mc = rt_.mocap_status();
    auto* mi = info->mutable_mocap();
    mi->set_source(rig::to_string(mc.source));
    mi->set_rate_hz(mc.rate_Hz);
    if (mc.source == rig::MocapSource::kQtm) {
      mi->set_simulated_qtm(mc.simulated_qtm);
      mi->set_host(mc.host);
      mi->set_port(static_cast<std::uint32_t>(mc.port));
      mi->set_body(mc.body);
      mi->set_transport(mc.transport);
      mi->set_connected(mc.connected);
      mi->set_qtm_version(mc.stats.qtm_version);
      mi->set_protocol_version_minor(static_cast<std::uint32_t>(mc.stats.version_minor));
      mi->set_frames(mc.stats.frames);
      mi->set_untracked(mc.stats.untracked);
      mi->set_gaps(mc.stats.gaps);
      mi->set_regressions(mc.stats.regressions);
      mi->set_protocol_errors(mc.stats.protocol_errors);
      mi->set_connects(mc.stats.connects);
      mi->set_last_error(mc.stats.last_error);
      mi->set_body_index(mc.stats.body_index);
      mi->set_lockstep_waits(mc.lockstep_waits);
    }
  }
  info->set_caller_role(static_cast<pb::Role>(static_cast<int>(id->role)));
  {
    std::lock_guard<std::mutex> lock(lease_mu_);
    info->set_lease_holder(lease_client_);
  }
  return done(ctx, grpc::Status::OK);
}

grpc::ServerWriteReactor<grpc::ByteBuffer>* ShoulderService::StreamState(CallbackServerContext* ctx,
                                                                        const grpc::ByteBuffer* raw) {
  using Refused = FinishedWriter<grpc::ByteBuffer>;
  // A raw method (EncodedTicks): the request arrives as bytes and is parsed here.
  pb::StreamStateRequest parsed;
  const pb::StreamStateRequest* req = &parsed;
  {
    grpc::ByteBuffer copy(*raw);  // Deserialize consumes its buffer
    if (!grpc::SerializationTraits<pb::StreamStateRequest>::Deserialize(&copy, &parsed).ok())
      return new Refused(invalid(kUnparseableRequest));  // as gRPC's own parse failures (parse_errors.h)
  }
  if (auto bad = check_request_strings(*req); !bad.ok()) return new Refused(bad);
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return new Refused(denied);
  const double rate = req->rate_hz();
  if (!std::isfinite(rate) || rate < 0.0)
    return new Refused(invalid(field_message("rate_Hz", rate, "must be finite and >= 0 (0: every tick)")));
  // Below this the tick interval would not fit an integer (1e-300 Hz once gave an unspecified
  // llround): a stream that would never send is refused, not left open.
  if (rate > 0.0 && rate < kMinStreamRate_Hz)
    return new Refused(
        invalid(field_message("rate_Hz", rate, "must be 0 (every tick) or at least 0.001 Hz (one state per 1000 s)")));
  // In rig time: rate_Hz = 50 on the 200 Hz loop is every 4th tick (under --time-scale the wall
  // rate is that times the scale).
  const double loop_hz = 1.0 / rt_.config().protocol.loop.tick_s;
  const auto every = (rate <= 0.0 || rate >= loop_hz) ? std::uint64_t{1}
                                                      : static_cast<std::uint64_t>(std::llround(loop_hz / rate));
  // From the first tick after the newest published now: never one from before a command this
  // client had its answer to (StatePick).
  std::optional<std::uint64_t> after;
  if (StateSample newest; rt_.latest(newest)) after = newest.sequence;
  auto* w = new StateWriter(this, every, after);
  add_subscriber(w);
  return w;
}

grpc::ServerWriteReactor<pb::Event>* ShoulderService::StreamEvents(CallbackServerContext* ctx,
                                                                   const pb::StreamEventsRequest* req) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return new FinishedWriter<pb::Event>(bad);
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return new FinishedWriter<pb::Event>(denied);
  auto* w = new EventWriter(this, req->replay() ? 0 : rt_.last_event_sequence());
  add_subscriber(w);
  return w;
}

grpc::ServerWriteReactor<pb::Waveform>* ShoulderService::StreamWaveform(CallbackServerContext* ctx,
                                                                        const pb::StreamWaveformRequest* req) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return new FinishedWriter<pb::Waveform>(bad);
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return new FinishedWriter<pb::Waveform>(denied);
  const std::uint32_t d = req->decimation() == 0 ? 10 : req->decimation();
  const std::uint32_t n = req->every_nth_tick() == 0 ? 1 : req->every_nth_tick();
  if (d > 1000) return new FinishedWriter<pb::Waveform>(invalid(field_message("decimation", d, "must be 1..1000 (0: 10)")));
  if (n > 10000)
    return new FinishedWriter<pb::Waveform>(invalid(field_message("every_nth_tick", n, "must be 1..10000 (0: 1)")));
  auto* w = new WaveformWriter(this, d, n);
  add_subscriber(w);
  return w;
}

grpc::Status ShoulderService::busy_files() const {
  return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                      std::to_string(files_.capacity()) + " fault-log and run-list reads are already queued; retry shortly");
}

grpc::ServerUnaryReactor* ShoulderService::GetFaultLog(CallbackServerContext* ctx, const pb::GetFaultLogRequest* req,
                                                       pb::GetFaultLogResponse* resp) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return done(ctx, bad);
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return done(ctx, denied);
  const std::uint32_t max = req->max_entries() == 0 ? 100 : req->max_entries();
  if (max > 10000) return done(ctx, invalid(field_message("max_entries", max, "must be 0..10000 (0: 100)")));
  // On the file worker, never a gRPC thread: the safety log can be hundreds of MB after a soak,
  // and a callback thread busy reading it is one a heartbeat or an e-stop waits for.
  auto* r = ctx->DefaultReactor();
  const bool include_black_box = req->include_black_box();
  const bool posted = files_.post([this, r, resp, max, include_black_box](bool cancelled) {
    if (cancelled) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    // Keep the answer under 3.5 MB (the default client receive limit is 4 MB): newest first.
    auto page = fault_log_tail_.read(max, include_black_box, 3'500'000);
    for (auto& l : page.json_lines) resp->add_json_lines(std::move(l));
    resp->set_total_entries(page.total_entries);
    r->Finish(grpc::Status::OK);
  });
  if (!posted) return done(ctx, busy_files());
  return r;
}

grpc::ServerUnaryReactor* ShoulderService::ListRuns(CallbackServerContext* ctx, const pb::ListRunsRequest*,
                                                    pb::ListRunsResponse* resp) {
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return done(ctx, denied);
  // On the file worker (a directory scan and a meta.json parse per run), as GetFaultLog.
  auto* r = ctx->DefaultReactor();
  const bool posted = files_.post([this, r, resp](bool cancelled) {
    if (cancelled) return r->Finish(grpc::Status(grpc::StatusCode::UNAVAILABLE, "shoulderd is shutting down"));
    // A run that has ended (a client saw the rig leave Running) has its end marker queued: write
    // it out first, so its status is final here whatever the recorder's cadence. The fan-out
    // thread does so when it sees the end, but it does not see it when its own queue was full
    // (a slow fan-out drops ticks), while the recorder's queue still holds the marker.
    rt_.recorder().drain();
    std::vector<fs::path> dirs;
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(rt_.config().runs_dir, ec)) {
      std::error_code entry_ec;  // never a throw on the worker: a run we cannot stat is skipped
      if (e.is_directory(entry_ec) && fs::exists(e.path() / "meta.json", entry_ec)) dirs.push_back(e.path());
    }
    std::sort(dirs.begin(), dirs.end());
    for (const auto& d : dirs) {
      auto* run = resp->add_runs();
      run->set_run_id(d.filename().string());
      run->set_started_utc(d.filename().string().substr(0, 16));
      std::error_code size_ec;
      const auto sz = fs::file_size(d / "state.csv", size_ec);
      run->set_state_csv_bytes(size_ec ? 0 : sz);
      try {
        std::ifstream m(d / "meta.json");
        const auto j = nlohmann::json::parse(m);
        run->set_status(j.value("status", "unknown"));
        run->set_trajectory(j.value("trajectory", ""));
        run->set_rmse_mm(j.value("rmse_vs_mocap_mm", -1.0));
        run->set_estimate_rmse_mm(j.value("estimate_rmse_vs_mocap_mm", -1.0));
        if (const auto mj = j.find("metrics"); mj != j.end() && mj->is_object()) {
          auto* pm = run->mutable_metrics();
          const auto* desc = pm->GetDescriptor();
          for (int i = 0; i < desc->field_count(); ++i) {  // by name: the proto's names are the JSON's
            const auto it = mj->find(desc->field(i)->name());
            if (it != mj->end() && it->is_number()) pm->GetReflection()->SetDouble(pm, desc->field(i), it->get<double>());
          }
        }
      } catch (const nlohmann::json::exception&) {
        run->set_status("unreadable meta.json");  // e.g. killed while rewriting it
        run->set_rmse_mm(-1.0);                   // not known (0 read as a perfect run: an outside test)
        run->set_estimate_rmse_mm(-1.0);
      }
    }
    r->Finish(grpc::Status::OK);
  });
  if (!posted) return done(ctx, busy_files());
  return r;
}

grpc::ServerWriteReactor<pb::FileChunk>* ShoulderService::DownloadRun(CallbackServerContext* ctx,
                                                                      const pb::DownloadRunRequest* req) {
  if (auto bad = check_request_strings(*req); !bad.ok()) return new FinishedWriter<pb::FileChunk>(bad);
  grpc::Status denied;
  if (!authorize(ctx, Role::kObserver, denied)) return new FinishedWriter<pb::FileChunk>(denied);
  if (!valid_run_id(req->run_id()))
    return new FinishedWriter<pb::FileChunk>(
        invalid(field_message("run_id", req->run_id(), "must be a run id from ListRuns (letters, digits, '-', '_')")));
  if (req->file() != "state.csv" && req->file() != "meta.json")
    return new FinishedWriter<pb::FileChunk>(invalid(field_message("file", req->file(), "must be state.csv or meta.json")));
  const fs::path path = fs::path(rt_.config().runs_dir) / req->run_id() / req->file();
  rt_.recorder().drain();  // as ListRuns: an ended run's last rows and final meta.json, not the queue's
  if (!fs::exists(path))
    return new FinishedWriter<pb::FileChunk>(
        grpc::Status(grpc::StatusCode::NOT_FOUND, "run_id: no run '" + req->run_id() + "' with " + req->file()));
  return new DownloadWriter(path.string());
}

}  // namespace hasel::service
