#pragma once
#include <atomic>
#include <memory>
// What the service's translation units share (private to service/src): the proto conversions, the
// completion of a command, small reactor helpers, and the stream writers.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>
#include <sstream>

#include "hasel/common/error.h"
#include "hasel/service/grpc_service.h"
#include "hasel/service/request_limits.h"
#include "hasel/service/state_pick.h"

namespace hasel::service {

namespace pb = hasel::shoulder::v1;
namespace fs = std::filesystem;

inline pb::SupervisorState to_proto(safety::SupervisorState s) {
  return static_cast<pb::SupervisorState>(static_cast<int>(s) + 1);
}
inline pb::Feedback to_proto(rig::Feedback f) {
  return f == rig::Feedback::kMocap ? pb::FEEDBACK_MOCAP : pb::FEEDBACK_SELF_SENSING;
}
inline pb::Controller to_proto(experiments::ControllerKind k) {
  return k == experiments::ControllerKind::kPaper ? pb::CONTROLLER_PAPER : pb::CONTROLLER_FF_PI;
}
inline void to_proto(const control::FfPiGains& g, pb::FfPiGains* m) {
  m->set_kp_kv_per_mm(g.kp_kV_per_mm);
  m->set_ki_kv_per_mm_s(g.ki_kV_per_mm_s);
  m->set_lookahead_s(g.lookahead_s);
  m->set_kd_kv_s_per_mm(g.kd_kV_s_per_mm);
}
inline void to_proto(const control::PaperGainSet& g, pb::PaperGains* m) {
  m->clear_channel();
  for (const auto& c : g.gains) {
    auto* x = m->add_channel();
    x->set_kp_v_per_mm(c.kp_V_per_mm);
    x->set_ki_v_per_mm_tick(c.ki_V_per_mm_tick);
    x->set_kd_v_tick_per_mm(c.kd_V_tick_per_mm);
  }
}

/// The one Configure slot (Configure): held from the moment a Configure reads the settings until
/// its command is freed, after its settings took effect; meanwhile Configure refuses others.
class ConfigureClaim {
 public:
  /// The slot, or nullptr when another Configure holds it.
  static std::unique_ptr<ConfigureClaim> try_take(std::atomic<bool>& held) {
    bool idle = false;
    return held.compare_exchange_strong(idle, true) ? std::unique_ptr<ConfigureClaim>(new ConfigureClaim(held)) : nullptr;
  }
  ~ConfigureClaim() { held_.store(false); }
  ConfigureClaim(const ConfigureClaim&) = delete;
  ConfigureClaim& operator=(const ConfigureClaim&) = delete;

 private:
  explicit ConfigureClaim(std::atomic<bool>& held) : held_(held) {}
  std::atomic<bool>& held_;
};

/// What a command's completion needs: the reactor to finish and the response to fill.
struct Completion final : CommandCompletion {
  Completion(grpc::ServerUnaryReactor* r, pb::CommandResponse* resp, pb::ConfigureResponse* cfg = nullptr)
      : reactor(r), response(resp), configure(cfg) {}
  grpc::ServerUnaryReactor* reactor;
  pb::CommandResponse* response;
  pb::ConfigureResponse* configure;
  std::unique_ptr<ConfigureClaim> claim;  // a Configure's, until its settings took effect
  /// Instead of a unary answer (Teleop): called on the fan-out thread once the loop has run the
  /// command and, for an accepted run, its recording is open (run_id) or failed (record_error).
  std::function<void(const Command&, const std::string& run_id, const std::string& record_error)> on_answer;
};

inline std::string new_lease_id() {
  std::random_device rd;
  std::ostringstream os;
  os << std::hex << rd() << rd() << rd() << rd();
  return os.str();
}

/// StreamState's lowest non-zero rate: one state per 1000 s of rig time.
inline constexpr double kMinStreamRate_Hz = 0.001;

inline grpc::Status invalid(const std::string& what) { return {grpc::StatusCode::INVALID_ARGUMENT, what}; }

/// A unary reactor finished at once.
inline grpc::ServerUnaryReactor* done(grpc::CallbackServerContext* ctx, const grpc::Status& st) {
  auto* r = ctx->DefaultReactor();
  r->Finish(st);
  return r;
}

/// A stream finished at once (bad request, no permission).
template <typename T>
class FinishedWriter final : public grpc::ServerWriteReactor<T> {
 public:
  explicit FinishedWriter(const grpc::Status& st) { this->Finish(st); }
  void OnDone() override { delete this; }
};

inline bool valid_run_id(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_')) return false;
  return true;
}

/// One tick as the API sends it.
void to_proto(const StateSample& s, pb::RigState& m);

// ---- subscribers --------------------------------------------------------------------------------

/// Common to every stream the fan-out thread serves: one write in flight, finish once, unregister
/// when gRPC is done with it.
template <typename Msg>
class PolledWriter : public grpc::ServerWriteReactor<Msg>, public Subscriber {
 public:
  explicit PolledWriter(ShoulderService* svc) : svc_(svc) {}
  void finish(const grpc::Status& st) override {
    std::lock_guard<std::mutex> lock(mu_);
    finish_locked(st);
  }
  void OnWriteDone(bool ok) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      in_flight_ = false;
      if (!ok) finish_locked(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
      else if (finish_after_write_) finish_locked(final_);
    }
  }
  void OnCancel() override { finish(grpc::Status::CANCELLED); }
  void OnDone() override {
    on_done();
    svc_->unregister(this);
    delete this;
  }

 protected:
  virtual void on_done() {}
  void finish_locked(const grpc::Status& st) {
    if (finished_) return;
    if (in_flight_) {  // finish once the write in flight is done
      finish_after_write_ = true;
      final_ = st;
      return;
    }
    finished_ = true;
    this->Finish(st);
  }
  /// mu_ held. Starts a write of msg_.
  void write_locked() {
    in_flight_ = true;
    this->StartWrite(&msg_);
  }
  bool busy_locked() const { return finished_ || in_flight_ || finish_after_write_; }
  ShoulderService* svc_;
  std::mutex mu_;
  bool finished_ = false, in_flight_ = false, finish_after_write_ = false;
  grpc::Status final_;
  Msg msg_;
};

/// A state subscriber. The fan-out thread hands it every tick's sample (at its rate); it keeps the
/// newest kPending of them and writes them in order, one write in flight, the next started as soon
/// as the previous one is done. A slow client therefore drops its oldest pending samples (the
/// sequence numbers show the gap) and never holds more than kPending: it cannot delay the loop,
/// the fan-out thread or another client.
class StateWriter final : public PolledWriter<grpc::ByteBuffer> {
 public:
  static constexpr std::size_t kPending = 32;
  /// `after_sequence`: the newest tick published when the request arrived (StatePick says why).
  StateWriter(ShoulderService* svc, std::uint64_t every_n_ticks, std::optional<std::uint64_t> after_sequence)
      : PolledWriter(svc), pick_(every_n_ticks, after_sequence) {}
  void poll(const FanoutFrame& f) override {
    if (f.encoded == nullptr || f.encoded->size() == 0) return;
    std::lock_guard<std::mutex> lock(mu_);
    if (finished_ || finish_after_write_) return;
    // Only the ticks this client is sent are encoded, and each once for all clients.
    for (std::size_t i = 0; i < f.encoded->size(); ++i) {
      const auto seq = f.encoded->tick(i).sequence;
      if (pick_.wants(seq)) pick_.offer(EncodedTick{seq, f.encoded->bytes(i)});
    }
    if (!in_flight_) next_locked();
  }
  void OnWriteDone(bool ok) override {
    std::lock_guard<std::mutex> lock(mu_);
    in_flight_ = false;
    if (!ok) return finish_locked(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
    if (finish_after_write_) return finish_locked(final_);
    next_locked();
  }

 private:
  /// A tick on the wire: a reference to the bytes the fan-out encoded once.
  struct EncodedTick {
    std::uint64_t sequence = 0;
    grpc::ByteBuffer bytes;
  };
  void next_locked() {
    if (finished_ || !pick_.take(next_)) return;
    msg_ = std::move(next_.bytes);
    write_locked();
  }
  StatePick<EncodedTick, kPending> pick_;
  EncodedTick next_{};
};

/// Events in order; a client that falls more than the history behind sees a sequence gap.
class EventWriter final : public PolledWriter<pb::Event> {
 public:
  EventWriter(ShoulderService* svc, std::uint64_t after) : PolledWriter(svc), after_(after) {}
  void poll(const FanoutFrame& f) override {
    if (f.last_event <= after_) return;
    std::lock_guard<std::mutex> lock(mu_);
    if (busy_locked()) return;
    const auto ev = svc_->runtime().events_after(after_, 1);
    if (ev.empty()) return;
    const auto& e = ev.front();
    msg_.Clear();
    msg_.set_sequence(e.sequence);
    msg_.set_wall_time_s(e.wall_time_s);
    msg_.set_kind(std::string(to_string(e.kind)));
    if (e.from) msg_.set_from(to_proto(*e.from));
    if (e.to) msg_.set_to(to_proto(*e.to));
    if (e.fault) msg_.set_fault(std::string(safety::to_string(*e.fault)));
    if (e.channel >= 0) msg_.set_channel(std::string(kChannelNames[static_cast<std::size_t>(e.channel)]));
    msg_.set_text(e.text);
    msg_.set_json(e.json);
    after_ = e.sequence;
    write_locked();
  }

 private:
  std::uint64_t after_;
};

/// The raw sensing block, decimated.
class WaveformWriter final : public PolledWriter<pb::Waveform> {
 public:
  WaveformWriter(ShoulderService* svc, std::uint32_t decimation, std::uint32_t every)
      : PolledWriter(svc), decimation_(decimation), every_(every) {
    svc->runtime().add_waveform_subscriber(1);
  }
  void poll(const FanoutFrame& f) override {
    if (f.waveform == nullptr) return;
    const auto& w = *f.waveform;
    std::lock_guard<std::mutex> lock(mu_);
    if (busy_locked() || f.waveform_version == last_version_) return;
    if (last_version_ != 0 && w.sequence < last_sequence_ + every_) return;
    msg_.Clear();
    msg_.set_sequence(w.sequence);
    msg_.set_t_s(w.t_s);
    msg_.set_sample_rate_hz(w.sample_rate_Hz / decimation_);
    msg_.set_channels(static_cast<std::uint32_t>(kNumChannels));
    msg_.set_volts_per_code(w.volts_per_code);
    for (std::size_t k = 0; k < w.num_samples; k += decimation_)
      for (std::size_t c = 0; c < kNumChannels; ++c) msg_.add_codes(w.codes[k * kNumChannels + c]);
    last_version_ = f.waveform_version;
    last_sequence_ = w.sequence;
    write_locked();
  }

 private:
  void on_done() override { svc_->runtime().add_waveform_subscriber(-1); }
  std::uint32_t decimation_, every_;
  std::uint64_t last_version_ = 0, last_sequence_ = 0;
};

/// The live calibration's progress; finishes after the terminal phase.
class CalibrationWriter final : public PolledWriter<pb::CalibrationProgress> {
 public:
  CalibrationWriter(ShoulderService* svc, std::uint64_t after_version) : PolledWriter(svc), after_(after_version) {}
  void poll(const FanoutFrame&) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (busy_locked()) return;
    const auto p = svc_->runtime().calibration_progress();
    if (p.version <= after_) return;
    // Progress at most every 100 ms of wall time; phase changes at once.
    const auto now = std::chrono::steady_clock::now();
    if (p.phase == last_phase_ && now - last_sent_ < std::chrono::milliseconds(100)) return;
    after_ = p.version;
    last_phase_ = p.phase;
    last_sent_ = now;
    msg_.Clear();
    msg_.set_phase(std::string(to_string(p.phase)));
    msg_.set_fraction(p.fraction);
    msg_.set_samples(p.samples);
    msg_.set_test_rmse_phi_deg(p.test_rmse_phi_deg);
    msg_.set_test_rmse_theta_deg(p.test_rmse_theta_deg);
    msg_.set_message(p.message);
    write_locked();
    if (p.terminal()) {
      finish_after_write_ = true;
      final_ = p.phase == CalibrationPhase::kLoaded      ? grpc::Status::OK
               : p.phase == CalibrationPhase::kCancelled ? grpc::Status(grpc::StatusCode::ABORTED, "calibration: " + p.message)
                                        : grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, "calibration: " + p.message);
    }
  }

 private:
  std::uint64_t after_;
  CalibrationPhase last_phase_ = CalibrationPhase::kIdle;
  std::chrono::steady_clock::time_point last_sent_{};
};

/// A recorded file in 64 KB chunks, read on gRPC's threads (never the loop's or the fan-out's).
class DownloadWriter final : public grpc::ServerWriteReactor<pb::FileChunk> {
 public:
  explicit DownloadWriter(const std::string& path) : f_(path, std::ios::binary) {
    std::error_code ec;
    total_ = fs::file_size(path, ec);
    if (ec || !f_) total_ = 0;
    next();
  }
  void OnWriteDone(bool ok) override {
    if (!ok) return Finish(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
    if (last_) return Finish(grpc::Status::OK);
    next();
  }
  void OnDone() override { delete this; }

 private:
  void next() {
    constexpr std::size_t kChunk = 64 * 1024;
    std::string buf(std::min<std::uint64_t>(kChunk, total_ - offset_), '\0');
    f_.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    buf.resize(static_cast<std::size_t>(f_.gcount()));
    msg_.Clear();
    msg_.set_offset(offset_);
    msg_.set_total_bytes(total_);
    offset_ += buf.size();
    last_ = buf.empty() || offset_ >= total_;
    msg_.set_last(last_);
    msg_.set_data(std::move(buf));
    StartWrite(&msg_);
  }
  std::ifstream f_;
  std::uint64_t total_ = 0, offset_ = 0;
  bool last_ = false;
  pb::FileChunk msg_;
};

}  // namespace hasel::service
