#include "hasel/service/recorder.h"

#include <chrono>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>

#include "hasel/common/error.h"
#include "hasel/service/runtime.h"

namespace hasel::service {

Recorder::Recorder(std::string runs_dir)
    : runs_dir_(std::move(runs_dir)),
      q_(std::make_unique<boost::lockfree::spsc_queue<StateSample, boost::lockfree::capacity<65536>>>()) {}

Recorder::~Recorder() { stop(); }

void Recorder::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { run(); });
}

void Recorder::stop() {
  if (recording()) end_run("interrupted");
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

std::string Recorder::current_dir() const {
  std::lock_guard<std::mutex> lock(mu_);
  return dir_;
}

std::string Recorder::begin_run(const std::string& meta, double lead_in_s, std::string& error) noexcept {
  if (recording()) end_run("superseded");
  std::lock_guard<std::mutex> lock(mu_);
  lead_in_s_ = lead_in_s;
  t_first_ = -1.0;
  se_ref_ = se_est_ = 0.0;
  n_measured_ = 0;
  failed_ = false;
  try {
    const std::time_t now = std::time(nullptr);
    char stamp[32];
    std::strftime(stamp, sizeof stamp, "%Y%m%dT%H%M%SZ", std::gmtime(&now));
    std::string id;
    do {  // never reuse a directory (a restart within the same second)
      id = std::string(stamp) + "-" + std::to_string(++runs_);
      dir_ = runs_dir_ + "/" + id;
    } while (std::filesystem::exists(dir_));
    std::filesystem::create_directories(dir_);
    meta_ = meta;
    {
      std::ofstream m(dir_ + "/meta.json");
      m << meta_.substr(0, meta_.size() - 1) << ",\n  \"status\": \"running\"\n}\n";
      m.flush();
      if (!m) throw IoError("cannot write " + dir_ + "/meta.json");
    }
    csv_ = std::fopen((dir_ + "/state.csv").c_str(), "w");
    if (csv_ == nullptr) throw IoError("cannot create " + dir_ + "/state.csv: " + std::strerror(errno));
    std::fprintf(csv_, "sequence,t_s,state,ref_x_mm,ref_y_mm,ref_z_mm,est_x_mm,est_y_mm,est_z_mm,mocap_x_mm,mocap_y_mm,"
                       "mocap_z_mm,estimate_in_range,mocap_valid,qr_phi1_mm,qr_phi2_mm,qr_theta1_mm,qr_theta2_mm,"
                       "qe_phi1_mm,qe_phi2_mm,qe_theta1_mm,qe_theta2_mm,cmd_phi1_kV,cmd_phi2_kV,cmd_theta1_kV,cmd_theta2_kV,"
                       "sense_phi1_V,sense_phi2_V,sense_theta1_V,sense_theta2_V,fault\n");
    if (std::fflush(csv_) != 0) throw IoError("cannot write " + dir_ + "/state.csv: " + std::strerror(errno));
    recording_.store(true, std::memory_order_release);
    return id;
  } catch (const std::exception& e) {  // filesystem_error, IoError, bad_alloc
    error = e.what();
  }
  if (csv_ != nullptr) std::fclose(csv_);
  csv_ = nullptr;
  failed_ = true;
  discard_locked();
  return "";
}

void Recorder::discard_pending() noexcept {
  std::lock_guard<std::mutex> lock(mu_);
  if (csv_ != nullptr) return;  // a run is being written: its samples are not ours to drop
  discard_locked();
  failed_ = false;
}

void Recorder::discard_locked() noexcept {
  StateSample s;
  while (q_->pop(s)) {
  }
}

void Recorder::end_run(const std::string& status) {
  recording_.store(false, std::memory_order_release);
  std::lock_guard<std::mutex> lock(mu_);
  if (csv_ == nullptr) return;
  // The loop stopped pushing when the run left Running: write out everything still queued.
  write_pending_locked();
  std::fclose(csv_);
  csv_ = nullptr;
  std::ofstream m(dir_ + "/meta.json");
  const double n = static_cast<double>(n_measured_);
  m << meta_.substr(0, meta_.size() - 1) << ",\n  \"status\": \"" << status << "\",\n  \"dropped_samples\": "
    << dropped_.load() << ",\n  \"measured_from_s\": " << lead_in_s_ << ",\n  \"measured_samples\": " << n_measured_
    << ",\n  \"rmse_vs_mocap_mm\": " << (n_measured_ > 0 ? std::sqrt(se_ref_ / n) : -1.0)
    << ",\n  \"estimate_rmse_vs_mocap_mm\": " << (n_measured_ > 0 ? std::sqrt(se_est_ / n) : -1.0) << "\n}\n";
}

void Recorder::push(const StateSample& s) noexcept {
  if (!q_->push(s)) dropped_.fetch_add(1, std::memory_order_relaxed);  // 5.4 min of backlog: never expected
}

void Recorder::drain() {
  std::lock_guard<std::mutex> lock(mu_);
  if (csv_ != nullptr) write_pending_locked();
  else if (failed_) discard_locked();  // a run that could not be recorded: never into the next file
}

void Recorder::write_pending_locked() {
  StateSample s;
  while (q_->pop(s)) {
    if (t_first_ < 0.0) t_first_ = s.t_s;
    if (s.mocap_valid && s.t_s - t_first_ >= lead_in_s_) {
      for (int i = 0; i < 3; ++i) {
        se_ref_ += (s.ref_mm[i] - s.mocap_mm[i]) * (s.ref_mm[i] - s.mocap_mm[i]);
        se_est_ += (s.est_mm[i] - s.mocap_mm[i]) * (s.est_mm[i] - s.mocap_mm[i]);
      }
      ++n_measured_;
    }
    std::fprintf(csv_, "%llu,%.4f,%s,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%d,%d", static_cast<unsigned long long>(s.sequence),
                 s.t_s, safety::to_string(s.state).data(), s.ref_mm[0], s.ref_mm[1], s.ref_mm[2], s.est_mm[0],
                 s.est_mm[1], s.est_mm[2], s.mocap_mm[0], s.mocap_mm[1], s.mocap_mm[2], s.estimate_in_range ? 1 : 0,
                 s.mocap_valid ? 1 : 0);
    for (const auto* a : {&s.q_ref_mm, &s.q_est_mm, &s.commanded_kV, &s.sensing_V})
      for (double x : *a) std::fprintf(csv_, ",%.5f", x);
    std::fprintf(csv_, ",%s\n", safety::to_string(s.latched).data());
  }
  std::fflush(csv_);  // to the kernel: survives a kill -9 of this process
}

void Recorder::run() {
  while (running_.load(std::memory_order_acquire)) {
    drain();
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  drain();
}

}  // namespace hasel::service
