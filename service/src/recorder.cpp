#include "hasel/service/recorder.h"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

#include "hasel/common/channels.h"
#include "hasel/common/error.h"
#include "hasel/common/tick_schema.h"
#include "hasel/common/thread_name.h"
#include "hasel/service/runtime.h"

namespace hasel::service {

Recorder::Recorder(std::string runs_dir, std::chrono::duration<double> flush_period)
    : runs_dir_(std::move(runs_dir)),
      q_(std::make_unique<boost::lockfree::spsc_queue<StateSample, boost::lockfree::capacity<65536>>>()),
      flush_period_(flush_period) {}

Recorder::~Recorder() { stop(); }

void Recorder::start() {
  if (running_.exchange(true)) return;
  close_orphans();
  thread_ = std::thread([this] {
    name_this_thread("hasel-recorder");
    run();
  });
}

std::size_t Recorder::close_orphans() {
  // A run still "running" at start-up was left open by a shoulderd that was killed (the rig lock
  // keeps two off one runs directory, so no other process is writing it). Its rows are all there,
  // up to the last flush; only its status was never written. Regression (an outside test): such
  // runs were listed "running" forever, after a restart too.
  std::size_t closed = 0;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(runs_dir_, ec)) {
    std::error_code entry_ec;
    const auto meta = e.path() / "meta.json";
    if (!e.is_directory(entry_ec) || !std::filesystem::exists(meta, entry_ec)) continue;
    nlohmann::json j;
    try {
      std::ifstream m(meta);
      j = nlohmann::json::parse(m);
    } catch (const nlohmann::json::exception&) {
      continue;  // ListRuns says "unreadable meta.json"; nothing here to mend
    }
    if (!j.is_object() || j.value("status", "") != "running") continue;
    j["status"] = "interrupted";
    j["interrupted_note"] = "shoulderd stopped without closing this run (killed or crashed); closed at the next start-up";
    const auto tmp = e.path() / "meta.json.tmp";
    {
      std::ofstream m(tmp);
      m << j.dump(2) << "\n";
    }
    std::filesystem::rename(tmp, meta, entry_ec);
    if (!entry_ec) ++closed;
  }
  return closed;
}

void Recorder::stop() {
  if (running_.exchange(false) && thread_.joinable()) {
    {
      std::lock_guard<std::mutex> lock(wake_mu_);
    }
    wake_.notify_all();
    thread_.join();
  }
  std::lock_guard<std::mutex> lock(mu_);
  write_pending_locked();
  for (auto& [n, f] : files_) close_locked(f, "interrupted");
  files_.clear();
  current_ = 0;
}

std::string Recorder::status_of(RunEnd end, std::string_view fault) {
  switch (end) {
    case RunEnd::kCompleted: return "completed";
    case RunEnd::kCancelled: return "cancelled";
    case RunEnd::kFault: return "fault: " + std::string(fault);
    case RunEnd::kEStopped: return "estopped";
    case RunEnd::kStopped: return "stopped";
    case RunEnd::kInterrupted:
    case RunEnd::kNone: break;
  }
  return "interrupted";
}

std::string Recorder::current_dir() const {
  std::lock_guard<std::mutex> lock(mu_);
  const auto it = files_.find(current_);
  return it == files_.end() ? std::string{} : it->second.dir;
}

std::string Recorder::begin_run(std::uint32_t run, const std::string& meta, const control::TrackingWindows& windows,
                                std::string& error) noexcept {
  std::lock_guard<std::mutex> lock(mu_);
  File f;
  f.metrics = control::TrackingMetrics(windows);
  f.bands = control::ConeBandErrors(windows.run_from_s);
  try {
    const std::time_t now = std::time(nullptr);
    char stamp[32];
    std::strftime(stamp, sizeof stamp, "%Y%m%dT%H%M%SZ", std::gmtime(&now));
    std::string id;
    do {  // never reuse a directory (a restart within the same second)
      id = std::string(stamp) + "-" + std::to_string(++runs_);
      f.dir = runs_dir_ + "/" + id;
    } while (std::filesystem::exists(f.dir));
    std::filesystem::create_directories(f.dir);
    f.meta = meta;
    {
      std::ofstream m(f.dir + "/meta.json");
      m << f.meta.substr(0, f.meta.size() - 1) << ",\n  \"status\": \"running\"\n}\n";
      m.flush();
      if (!m) throw IoError("cannot write " + f.dir + "/meta.json");
    }
    f.csv = std::fopen((f.dir + "/state.csv").c_str(), "w");
    if (f.csv == nullptr) throw IoError("cannot create " + f.dir + "/state.csv: " + std::strerror(errno));
    // The columns of docs/DATA.md (common/tick_schema.h), in write_row_locked's order.
    std::fputs(tick_schema::csv_header(tick_schema::core_columns()).c_str(), f.csv);
    if (std::fflush(f.csv) != 0) throw IoError("cannot write " + f.dir + "/state.csv: " + std::strerror(errno));
    files_[run] = std::move(f);
    // Rows of this run may be waiting in the queue already: write them now.
    write_pending_locked();
    return id;
  } catch (const std::exception& e) {  // filesystem_error, IoError, bad_alloc
    error = e.what();
  }
  if (f.csv != nullptr) std::fclose(f.csv);
  failed_up_to_ = std::max(failed_up_to_, run);
  write_pending_locked();  // drops what of it is queued
  return "";
}

void Recorder::close_locked(File& f, const std::string& status) {
  if (f.csv == nullptr) return;
  std::fclose(f.csv);
  f.csv = nullptr;
  // Written beside and renamed over: a reader (ListRuns, a script polling for the final status)
  // sees the old meta.json or the new one, never a half-written file.
  const std::string tmp = f.dir + "/meta.json.tmp";
  {
    std::ofstream m(tmp);
    const auto r = f.metrics.report();
    const auto& run = r.reference_run_vs_mocap;
    m << f.meta.substr(0, f.meta.size() - 1) << ",\n  \"status\": \"" << status << "\",\n  \"dropped_samples\": "
      << dropped_.load() << ",\n  \"measured_from_s\": " << f.metrics.windows().run_from_s << ",\n  \"last_period_from_s\": ";
    // A calibration has no period (inf): null, so the file stays JSON. Regression (an outside
    // test): `inf` was written and every JSON reader refused the calibration's meta.json.
    if (std::isfinite(f.metrics.windows().last_period_from_s)) m << f.metrics.windows().last_period_from_s;
    else m << "null";
    m << ",\n  \"measured_samples\": " << run.samples
      // The same two as before: the whole run after the lead-in against mocap (-1: not known).
      << ",\n  \"rmse_vs_mocap_mm\": " << (run.known() ? run.mm : -1.0) << ",\n  \"estimate_rmse_vs_mocap_mm\": "
      << (r.estimate_run_vs_mocap.known() ? r.estimate_run_vs_mocap.mm : -1.0) << ",\n  \"metrics\": {";
    const char* sep = "\n    ";
    control::for_each_metric(r, [&](std::string_view name, const control::Rmse& x) {
      m << sep << '"' << name << "\": ";
      if (x.known()) m << x.mm;
      else m << "null";  // not known on this run (no true tip on a real rig; a run shorter than its lead-in)
      sep = ",\n    ";
    });
    m << "\n  },\n  \"cone_bands\": [";
    std::size_t nb = 0;
    const auto bands = f.bands.report(nb);
    auto fig = [&](const control::Rmse& x) -> std::ostream& { return x.known() ? m << x.mm : m << "null"; };
    for (std::size_t i = 0; i < nb; ++i) {
      const auto& b = bands[i];
      m << (i == 0 ? "\n    " : ",\n    ") << "{\"from_deg\": " << b.from_deg << ", \"to_deg\": " << b.to_deg
        << ", \"reference_vs_truth_mm\": ";
      fig(b.reference_vs_truth) << ", \"estimate_vs_truth_mm\": ";
      fig(b.estimate_vs_truth) << ", \"reference_vs_mocap_mm\": ";
      fig(b.reference_vs_mocap) << ", \"samples\": " << std::max(b.reference_vs_truth.samples, b.reference_vs_mocap.samples)
                                << "}";
    }
    m << (nb == 0 ? "]\n}\n" : "\n  ]\n}\n");
  }
  std::error_code ec;
  std::filesystem::rename(tmp, f.dir + "/meta.json", ec);  // on failure the "running" meta.json stays
}

void Recorder::push(const StateSample& s) noexcept {
  if (!q_->push(s)) dropped_.fetch_add(1, std::memory_order_relaxed);  // 5.4 min of backlog: never expected
}

void Recorder::drain() {
  std::lock_guard<std::mutex> lock(mu_);
  write_pending_locked();
}

void Recorder::measure_row_locked(File& f, const StateSample& s) {
  const Eigen::Vector3d ref(s.ref_mm[0], s.ref_mm[1], s.ref_mm[2]), est(s.est_mm[0], s.est_mm[1], s.est_mm[2]),
      mocap(s.mocap_mm[0], s.mocap_mm[1], s.mocap_mm[2]), truth(s.truth_mm[0], s.truth_mm[1], s.truth_mm[2]);
  f.metrics.add(s.t_s - f.t_first, ref, s.estimate_valid ? &est : nullptr, s.mocap_valid ? &mocap : nullptr,
                s.truth_valid ? &truth : nullptr);
  if (s.state == safety::SupervisorState::kRunning)  // as shoulder-sim's run_track: not the end tick's rest
    f.bands.add(s.t_s - f.t_first, ref, s.estimate_valid ? &est : nullptr, s.mocap_valid ? &mocap : nullptr,
                s.truth_valid ? &truth : nullptr);
}

void Recorder::write_row_locked(File& f, const StateSample& s, bool measured) {
  if (f.t_first < 0.0) f.t_first = s.t_s;
  if (measured) measure_row_locked(f, s);
  std::fprintf(f.csv, "%llu,%.4f,%s,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%d,%d,%d",
               static_cast<unsigned long long>(s.sequence), s.t_s, safety::to_string(s.state).data(), s.ref_mm[0],
               s.ref_mm[1], s.ref_mm[2], s.est_mm[0], s.est_mm[1], s.est_mm[2], s.mocap_mm[0], s.mocap_mm[1],
               s.mocap_mm[2], s.estimate_valid ? 1 : 0, s.estimate_in_range ? 1 : 0, s.mocap_valid ? 1 : 0);
  for (const auto* a : {&s.q_ref_mm, &s.q_est_mm, &s.commanded_kV, &s.sensing_V})
    for (double x : *a) std::fprintf(f.csv, ",%.5f", x);
  std::fprintf(f.csv, ",%s,%s,%.3e,%llu\n", safety::to_string(s.latched).data(),
               s.latched_channel >= 0 ? kChannelNames[static_cast<std::size_t>(s.latched_channel)].data() : "",
               s.compute_s, static_cast<unsigned long long>(s.overruns));
}

void Recorder::write_pending_locked() {
  // Rows arrive in run order. A row of a run not begun yet waits at the front of the queue until
  // begin_run() names it; rows of an older run than any begun (its begin never came) are dropped.
  while (q_->read_available() > 0) {
    const StateSample& s = q_->front();
    const auto it = files_.find(s.run);
    if (it == files_.end() && s.run <= failed_up_to_) {  // a run that could not be recorded
      q_->pop();
      dropped_.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    if (it == files_.end()) {
      if (!files_.empty() && s.run < files_.begin()->first) {
        q_->pop();
        dropped_.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      break;  // its begin_run() is still to come
    }
    File& f = it->second;
    // An older run still open here lost its end marker (a full queue): it ends now.
    for (auto o = files_.begin(); o != it;) {
      close_locked(o->second, "interrupted");
      o = files_.erase(o);
    }
    current_ = s.run;
    if (s.run_end != 0) {
      // The tick the run ends is its last row: the state it ended in and the latched fault (an
      // outside test found every row "running", "none", for a run that faulted). Not in the
      // figures: they measure the run's Running ticks, as shoulder-sim's do.
      write_row_locked(f, s, false);
      close_locked(f, status_of(static_cast<RunEnd>(s.run_end), safety::to_string(s.latched)));
      files_.erase(s.run);
      current_ = 0;
    } else {
      write_row_locked(f, s, true);
    }
    q_->pop();
  }
  for (auto& [n, f] : files_)
    if (f.csv != nullptr) std::fflush(f.csv);  // to the kernel: survives a kill -9 of this process
}

void Recorder::run() {
  while (running_.load(std::memory_order_acquire)) {
    drain();
    std::unique_lock<std::mutex> lock(wake_mu_);
    wake_.wait_for(lock, flush_period_, [this] { return !running_.load(std::memory_order_acquire); });
  }
  drain();
}

}  // namespace hasel::service
