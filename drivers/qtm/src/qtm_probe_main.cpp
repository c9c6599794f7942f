// qtm-probe: checks a Qualisys Track Manager from the rig's side before shoulderd uses it, and
// calibrates the mocap-to-rig transform from a known pose (docs/MOCAP.md, "Point shoulderd at a real
// QTM"). It uses the same QtmClient as shoulderd.
//   build/bin/qtm-probe --host H --port BASE [--body NAME] [--udp] [--big-endian] [--seconds S]
//                       [--rest-pose [--l-m-mm L]] [--json]
// It reports what QTM says (version, protocol, the body's index), then streams for S seconds and
// reports the rate, untracked frames, gaps and the mean pose. With --rest-pose, the arm must hang at
// rest (0 V, disarmed: the link along the rig's -z, the tip at (0, 0, -L)); it prints the
// `mocap.qtm` transform (R_RM, p_RM_mm) that maps the measured pose onto it.
// Exit: 0 frames received, 1 none (or the body never tracked), 2 bad arguments.
#include <CLI/CLI.hpp>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <thread>

#include "hasel/common/error.h"
#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/version/command_line.h"

namespace {
using hasel::drivers::MocapFrame;
using hasel::drivers::qtm::QtmClient;

Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& M) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d R = svd.matrixU() * svd.matrixV().transpose();
  if (R.determinant() < 0) {
    Eigen::Matrix3d U = svd.matrixU();
    U.col(2) *= -1.0;
    R = U * svd.matrixV().transpose();
  }
  return R;
}

std::string yaml_rows(const Eigen::Matrix3d& R) {
  char b[256];
  std::snprintf(b, sizeof b, "[[%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f], [%.6f, %.6f, %.6f]]", R(0, 0), R(0, 1), R(0, 2),
                R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2));
  return b;
}
}  // namespace

// A function-try-block: a bad value the client's config refuses (--body "") exits 2, never an abort.
int main(int argc, char** argv) try {
  CLI::App app{"qtm-probe: check a QTM RT server and calibrate the mocap-to-rig transform"};
  hasel::drivers::qtm::QtmClientConfig cfg;
  double seconds = 3.0, l_m_mm = 100.0;
  bool rest_pose = false, json = false;
  std::string transport = "tcp";
  app.add_option("--host", cfg.host, "QTM's host")->capture_default_str();
  app.add_option("--port", cfg.base_port, "QTM's base port (the client talks to +1, or +2 big-endian)")->capture_default_str();
  app.add_option("--body", cfg.body, "the 6DOF body's name in the QTM project")->capture_default_str();
  app.add_option("--rate-Hz", cfg.rate_Hz, "StreamFrames Frequency:N")->check(hasel::finite_in(1.0, 1000.0))->capture_default_str();
  app.add_option("--transport", transport, "tcp | udp")->check(CLI::IsMember({"tcp", "udp"}))->capture_default_str();
  app.add_flag("--big-endian", cfg.big_endian, "use the big-endian port (base+2)");
  app.add_option("--seconds", seconds, "how long to stream")->check(hasel::finite_in(0.1, 3600.0))->capture_default_str();
  app.add_flag("--rest-pose", rest_pose, "the arm hangs at rest: print the mocap.qtm transform for it");
  app.add_option("--l-m-mm", l_m_mm, "manipulator length (rig.l_m_mm): the tip at rest is (0, 0, -L)")
      ->check(hasel::finite_in(10.0, 1000.0))->capture_default_str();
  app.add_flag("--json", json, "one JSON object");
  hasel::add_version_flag(app, "qtm-probe");
  if (const auto rc = hasel::parse_command_line(app, argc, argv, "qtm-probe")) return *rc;  // bad flags exit 2
  cfg.udp = transport == "udp";
  if (cfg.base_port == 0 || cfg.base_port > 65533) {
    std::cerr << "qtm-probe: --port = " << cfg.base_port << ": must be QTM's base port, 1..65533\n";
    return 2;
  }

  // Averages of the tracked frames, in QTM's own frame (identity transform).
  Eigen::Matrix3d R_sum = Eigen::Matrix3d::Zero();
  Eigen::Vector3d p_sum = Eigen::Vector3d::Zero();
  std::uint64_t tracked = 0;
  QtmClient client(cfg);
  client.start();
  const auto connect_deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (!client.connected() && std::chrono::steady_clock::now() < connect_deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  const auto t0 = std::chrono::steady_clock::now();
  std::uint32_t seen = 0;
  if (client.connected()) {
    while (std::chrono::steady_clock::now() - t0 < std::chrono::duration<double>(seconds)) {
      MocapFrame f;
      if (client.latest(f) && f.frame_number != seen) {
        seen = f.frame_number;
        if (f.valid) {
          R_sum += f.R_RB;
          p_sum += f.p_RB_mm;
          ++tracked;
        }
      }
      std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
  }
  const double elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto st = client.stats();
  client.stop();
  const double rate_Hz = static_cast<double>(st.frames) / elapsed_s;

  nlohmann::ordered_json j;
  j["host"] = cfg.host;
  j["port"] = cfg.port();
  j["connected"] = st.connects > 0;
  j["qtm_version"] = st.qtm_version;
  // The version the handshake negotiated; none (null) when it never got that far. Never "1.0":
  // a client that never set a version is not speaking protocol 1.0.
  const std::string protocol = st.version_minor > 0 ? "1." + std::to_string(st.version_minor) : "";
  j["protocol"] = protocol.empty() ? nlohmann::ordered_json(nullptr) : nlohmann::ordered_json(protocol);
  j["body"] = cfg.body;
  j["body_index"] = st.body_index;
  j["frames"] = st.frames;
  j["rate_Hz"] = rate_Hz;
  j["untracked"] = st.untracked;
  j["gaps"] = st.gaps;
  j["regressions"] = st.regressions;
  j["protocol_errors"] = st.protocol_errors;
  j["last_error"] = st.last_error;
  Eigen::Matrix3d R_mean = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_mean = Eigen::Vector3d::Zero();
  if (tracked > 0) {
    R_mean = nearest_rotation(R_sum / static_cast<double>(tracked));
    p_mean = p_sum / static_cast<double>(tracked);
    j["mean_position_mm"] = {p_mean.x(), p_mean.y(), p_mean.z()};
    j["mean_rotation"] = nlohmann::json::parse(yaml_rows(R_mean));
  }
  Eigen::Matrix3d R_RM;
  Eigen::Vector3d p_RM;
  if (rest_pose && tracked > 0) {
    QtmClient::transform_from_known_pose(R_mean, p_mean, Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, -l_m_mm), R_RM, p_RM);
    j["R_RM"] = nlohmann::json::parse(yaml_rows(R_RM));
    j["p_RM_mm"] = {p_RM.x(), p_RM.y(), p_RM.z()};
  }

  if (json) {
    std::cout << j.dump(2) << '\n';
  } else {
    std::printf("%s:%d: %s, %s%s, body '%s' at index %d\n", cfg.host.c_str(), cfg.port(),
                st.connects > 0 ? st.qtm_version.c_str() : "NOT CONNECTED",
                protocol.empty() ? "no protocol version negotiated" : "protocol ", protocol.c_str(),
                cfg.body.c_str(), st.body_index);
    std::printf("%llu frames in %.1f s (%.1f Hz), %llu untracked, %llu gaps, %llu regressions, %llu protocol errors%s%s\n",
                static_cast<unsigned long long>(st.frames), elapsed_s, rate_Hz,
                static_cast<unsigned long long>(st.untracked), static_cast<unsigned long long>(st.gaps),
                static_cast<unsigned long long>(st.regressions), static_cast<unsigned long long>(st.protocol_errors),
                st.last_error.empty() ? "" : "; last error: ", st.last_error.c_str());
    if (tracked > 0)
      std::printf("mean pose in QTM's frame: p = [%.3f, %.3f, %.3f] mm, R = %s\n", p_mean.x(), p_mean.y(), p_mean.z(),
                  yaml_rows(R_mean).c_str());
    if (rest_pose && tracked > 0)
      std::printf("# mocap.qtm transform for the rest pose (tip at [0, 0, %.1f] mm):\n    R_RM: %s\n    p_RM_mm: [%.3f, %.3f, %.3f]\n",
                  -l_m_mm, yaml_rows(R_RM).c_str(), p_RM.x(), p_RM.y(), p_RM.z());
  }
  if (tracked == 0) {
    std::fprintf(stderr, "qtm-probe: no tracked frame of '%s'%s%s\n", cfg.body.c_str(), st.last_error.empty() ? "" : ": ",
                 st.last_error.c_str());
    return 1;
  }
  return 0;
} catch (const hasel::Error& e) {
  std::fprintf(stderr, "qtm-probe: %s\n", e.what());
  return 2;
}
