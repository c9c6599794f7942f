// The QTM client against the simulated QTM server on loopback: handshake with version fallback,
// streaming over TCP and UDP, NaN bodies, split packets, interleaved events, a refused or lost
// connection and the reconnect. Waits are bounded by a generous deadline; no timing is asserted.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <thread>

#include "hasel/common/error.h"
#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/sim/qtm_server.h"
#include "hasel/drivers/sim/sim_qtm_cameras.h"

namespace hasel::drivers {
namespace {

using qtm::QtmClient;
using qtm::QtmClientConfig;
using sim::QtmServer;
using sim::QtmServerConfig;

qtm::Body pose_at(double t) {
  qtm::Body b;
  b.tracked = true;
  const double a = 0.5 * t;
  b.position_mm = Eigen::Vector3d(10.0 * std::cos(a), 10.0 * std::sin(a), 500.0);
  b.rotation << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return b;
}

bool eventually(const std::function<bool()>& f, double seconds = 10.0) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < end) {
    if (f()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return f();
}

struct Rig {
  explicit Rig(QtmServerConfig scfg = {}, QtmClientConfig ccfg = {}) : server(scfg, pose_at) {
    server.start();
    ccfg.base_port = static_cast<std::uint16_t>(server.little_endian_port() - 1);  // base+1 is little-endian
    ccfg.backoff_min = std::chrono::milliseconds(20);
    ccfg.backoff_max = std::chrono::milliseconds(100);
    ccfg.reply_timeout = std::chrono::milliseconds(1000);
    client = std::make_unique<QtmClient>(ccfg);
  }
  QtmServer server;
  std::unique_ptr<QtmClient> client;
};

TEST(QtmLoopback, HandshakesWithVersionFallbackAndStreams6D) {
  QtmServerConfig s;
  s.max_version_minor = 25;  // rejects 1.28, 1.27, 1.26
  Rig r(s);
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 30; })) << r.client->stats().last_error;
  const auto st = r.client->stats();
  EXPECT_EQ(st.version_minor, 25);
  EXPECT_EQ(st.qtm_version, "QTM Version is 2.3 (build 464)");
  EXPECT_EQ(st.body_index, 0);
  EXPECT_EQ(st.regressions, 0u);
  MocapFrame f;
  ASSERT_TRUE(r.client->latest(f));
  EXPECT_TRUE(f.valid);
  EXPECT_NEAR(f.p_RB_mm.z(), 500.0, 1e-3);
  EXPECT_NEAR(f.p_RB_mm.head<2>().norm(), 10.0, 1e-3);
  EXPECT_NEAR((f.R_RB.transpose() * f.R_RB - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-5);
  EXPECT_GT(f.frame_number, 0u);
}

TEST(QtmLoopback, TheTransformMapsMocapIntoTheRigFrame) {
  QtmClientConfig c;
  // The rig frame: mocap's z up becomes the rig's -z (the arm hangs), shifted by 100 mm.
  c.R_RM << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  c.p_RM_mm = Eigen::Vector3d(0, 0, 100);
  Rig r({}, c);
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 5; }));
  MocapFrame f;
  ASSERT_TRUE(r.client->latest(f));
  EXPECT_NEAR(f.p_RB_mm.z(), -400.0, 1e-3);  // -500 + 100
  Eigen::Matrix3d R_RM;
  Eigen::Vector3d p_RM;
  const auto b = pose_at(1.0);
  QtmClient::transform_from_known_pose(b.rotation, b.position_mm, Eigen::Matrix3d::Identity(), Eigen::Vector3d(0, 0, -100), R_RM, p_RM);
  EXPECT_NEAR((R_RM * b.rotation - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR((R_RM * b.position_mm + p_RM - Eigen::Vector3d(0, 0, -100)).norm(), 0.0, 1e-12);
}

TEST(QtmLoopback, ANanBodyGivesInvalidFrames) {
  Rig r;
  r.server.faults().nan = true;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().untracked >= 10; }));
  MocapFrame f;
  ASSERT_TRUE(r.client->latest(f));
  EXPECT_FALSE(f.valid);
  r.server.faults().nan = false;
  ASSERT_TRUE(eventually([&] { return r.client->latest(f) && f.valid; }));
}

TEST(QtmLoopback, SplitPacketsAndInterleavedEventsStillStream) {
  Rig r;
  r.server.faults().split_bytes = true;
  r.server.faults().interleave_events = true;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 20; })) << r.client->stats().last_error;
  EXPECT_GT(r.client->stats().events, 0u);
  EXPECT_EQ(r.client->stats().protocol_errors, 0u);
}

TEST(QtmLoopback, DroppedFramesAreCountedAsGaps) {
  Rig r;
  r.server.faults().drop_every_n = 5;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().gaps >= 3; }));
}

TEST(QtmLoopback, AFrozenStreamDoesNotRefreshTheFrame) {
  Rig r;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 5; }));
  r.server.faults().freeze = true;
  ASSERT_TRUE(eventually([&] { return r.client->stats().regressions >= 5; }));
  MocapFrame a, b;
  r.client->latest(a);
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  r.client->latest(b);
  EXPECT_EQ(a.timestamp, b.timestamp);  // it ages: the supervisor's mocap-lost check sees it
}

TEST(QtmLoopback, ALostLinkReconnects) {
  Rig r;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 5; }));
  r.server.faults().close_now = true;
  ASSERT_TRUE(eventually([&] { return r.client->stats().protocol_errors >= 1; }));
  r.server.faults().close_now = false;
  ASSERT_TRUE(eventually([&] { return r.client->stats().connects >= 2 && r.client->connected(); }));
  const auto before = r.client->stats().frames;
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames > before + 5; }));
}

TEST(QtmLoopback, AnErrorOnConnectIsRetried) {
  Rig r;
  r.server.faults().error_on_connect = true;
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().protocol_errors >= 2; }));
  EXPECT_NE(r.client->stats().last_error.find("Too many clients"), std::string::npos) << r.client->stats().last_error;
  EXPECT_EQ(r.client->stats().frames, 0u);
  r.server.faults().error_on_connect = false;
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 5; }));
}

TEST(QtmLoopback, StreamsOverUdp) {
  QtmClientConfig c;
  c.udp = true;
  Rig r({}, c);
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().frames >= 20; })) << r.client->stats().last_error;
  MocapFrame f;
  ASSERT_TRUE(r.client->latest(f));
  EXPECT_TRUE(f.valid);
}

TEST(QtmLoopback, AMissingBodyIsReportedByName) {
  QtmClientConfig c;
  c.body = "elbow";
  Rig r({}, c);
  r.client->start();
  ASSERT_TRUE(eventually([&] { return r.client->stats().protocol_errors >= 1; }));
  EXPECT_NE(r.client->stats().last_error.find("'elbow'"), std::string::npos) << r.client->stats().last_error;
}

TEST(QtmLoopback, StreamsOverTheBigEndianPort) {
  QtmServer server({}, pose_at);
  server.start();
  QtmClientConfig c;
  c.big_endian = true;
  c.base_port = static_cast<std::uint16_t>(server.big_endian_port() - 2);  // base+2 is big-endian
  QtmClient client(c);
  client.start();
  ASSERT_TRUE(eventually([&] { return client.stats().frames >= 10; })) << client.stats().last_error;
  EXPECT_EQ(client.stats().protocol_errors, 0u);
  MocapFrame f;
  ASSERT_TRUE(client.latest(f));
  EXPECT_TRUE(f.valid);
  EXPECT_NEAR(f.p_RB_mm.z(), 500.0, 1e-3);  // the same pose as on the little-endian port
  EXPECT_NEAR((f.R_RB.transpose() * f.R_RB - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-5);
}

/// The simulated rig's cameras: frames offered by the loop come out of the client with the same
/// numbers, mapped back from the cameras' lab frame by the client's transform.
struct Cameras {
  explicit Cameras(QtmClientConfig c = {}) : cams([] {
      sim::SimQtmCamerasConfig k;
      k.R_MR = Eigen::AngleAxisd(0.5 * M_PI, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
               Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();
      k.p_MR_mm = Eigen::Vector3d(400.0, -250.0, 1200.0);
      return k;
    }()) {
    cams.start();
    c.base_port = static_cast<std::uint16_t>(cams.server().little_endian_port() - 1);
    c.R_RM = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix().transpose() *
             Eigen::AngleAxisd(0.5 * M_PI, Eigen::Vector3d::UnitZ()).toRotationMatrix().transpose();
    c.p_RM_mm = -(c.R_RM * Eigen::Vector3d(400.0, -250.0, 1200.0));
    client = std::make_unique<QtmClient>(c);
    client->start();
  }
  MocapFrame rig_frame(std::uint32_t n, bool valid = true) const {
    MocapFrame f;
    f.R_RB = Eigen::AngleAxisd(0.2, Eigen::Vector3d(1, 2, 0).normalized()).toRotationMatrix();
    f.p_RB_mm = f.R_RB * Eigen::Vector3d(0, 0, -100);
    f.frame_number = n;
    f.timestamp = std::chrono::microseconds(6667 * n);
    f.valid = valid;
    return f;
  }
  /// Offers frame n and waits until the client has a frame numbered n (or the deadline passes).
  bool offer_and_wait(std::uint32_t n, bool valid = true) {
    cams.offer(rig_frame(n, valid));
    MocapFrame got;
    return eventually([&] { return client->latest(got) && got.frame_number == n; });
  }
  sim::SimQtmCameras cams;
  std::unique_ptr<QtmClient> client;
};

TEST(QtmCameras, EachCameraFrameReachesTheClientOnceInTheRigFrame) {
  Cameras c;
  ASSERT_TRUE(eventually([&] { return c.client->connected(); })) << c.client->stats().last_error;
  // The client streams only once it is connected; frames offered before that are not replayed.
  std::uint32_t n = 1;
  ASSERT_TRUE(eventually([&] { c.cams.offer(c.rig_frame(n++)); return c.client->stats().frames > 0; }));
  ASSERT_TRUE(c.offer_and_wait(n++));  // nothing in flight any more
  const auto base = c.client->stats();
  for (std::uint32_t k = 0; k < 20; ++k) ASSERT_TRUE(c.offer_and_wait(n++)) << k;
  c.cams.offer(c.rig_frame(n - 1));  // the same number again: not a new frame, not sent
  EXPECT_TRUE(c.offer_and_wait(n += 2));  // two numbers skipped: the cameras lost frames
  const auto st = c.client->stats();
  EXPECT_EQ(st.frames - base.frames, 21u);
  EXPECT_EQ(st.gaps - base.gaps, 1u);
  EXPECT_EQ(st.regressions, 0u);
  MocapFrame f;
  ASSERT_TRUE(c.client->latest(f));
  const auto want = c.rig_frame(n);
  EXPECT_TRUE(f.valid);
  EXPECT_NEAR((f.p_RB_mm - want.p_RB_mm).norm(), 0.0, 1e-3);  // float32 on the wire, at ~1.2 m
  EXPECT_NEAR((f.R_RB - want.R_RB).norm(), 0.0, 1e-5);
  // An untracked camera frame (an injected mocap loss) arrives as an invalid frame.
  EXPECT_TRUE(c.offer_and_wait(++n, /*valid=*/false));
  ASSERT_TRUE(c.client->latest(f));
  EXPECT_FALSE(f.valid);
  EXPECT_GE(c.client->stats().untracked, 1u);
}

TEST(QtmCameras, ALowerFrequencyGetsEveryNthCameraFrame) {
  QtmClientConfig k;
  k.rate_Hz = 50.0;  // a third of the 150 Hz cameras
  Cameras c(k);
  ASSERT_TRUE(eventually([&] { return c.client->connected(); }));
  std::uint32_t n = 0;
  ASSERT_TRUE(eventually([&] { c.cams.offer(c.rig_frame(++n)); return c.client->stats().frames > 0; }));
  while (n % 3 != 0) c.cams.offer(c.rig_frame(++n));
  ASSERT_TRUE(c.offer_and_wait(n += 3));  // nothing in flight any more
  const auto before = c.client->stats().frames;
  for (int k2 = 0; k2 < 10; ++k2) {
    c.cams.offer(c.rig_frame(++n));
    c.cams.offer(c.rig_frame(++n));
    ASSERT_TRUE(c.offer_and_wait(++n));  // a multiple of 3
  }
  EXPECT_EQ(c.client->stats().frames - before, 10u);
  EXPECT_EQ(c.client->stats().gaps, 0u);  // numbers step by 3 at a third of the rate: no gap
}

TEST(QtmCameras, AllFramesGetsEveryCameraFrame) {
  QtmClientConfig k;
  k.all_frames = true;  // StreamFrames AllFrames 6D
  k.rate_Hz = 10.0;     // ignored for the rate: AllFrames means every camera frame
  Cameras c(k);
  ASSERT_TRUE(eventually([&] { return c.client->connected(); }));
  std::uint32_t n = 0;
  ASSERT_TRUE(eventually([&] { c.cams.offer(c.rig_frame(++n)); return c.client->stats().frames > 0; }));
  ASSERT_TRUE(c.offer_and_wait(++n));
  const auto before = c.client->stats().frames;
  for (int k2 = 0; k2 < 10; ++k2) ASSERT_TRUE(c.offer_and_wait(++n));
  EXPECT_EQ(c.client->stats().frames - before, 10u);
  EXPECT_EQ(c.client->stats().gaps, 0u);
}

TEST(QtmXml, TheBodyIsFoundByNameInTheServersParameters) {
  const auto xml = QtmServer::parameters_xml("shoulder", 26);
  EXPECT_EQ(QtmClient::body_index(xml, "shoulder"), 0);
  EXPECT_EQ(QtmClient::body_index(xml, "elbow"), -1);
  EXPECT_THROW(QtmClient::body_index("<QTM_Parameters_Ver_1.26><The_6D>", "x"), InvalidArgument);
  EXPECT_THROW(QtmClient::body_index("<QTM_Parameters_Ver_1.26/>", "x"), InvalidArgument);
  const std::string two = "<QTM_Parameters_Ver_1.26><The_6D><Body><Name>a</Name></Body><Body><Name>b</Name></Body></The_6D></QTM_Parameters_Ver_1.26>";
  EXPECT_EQ(QtmClient::body_index(two, "b"), 1);
}

}  // namespace
}  // namespace hasel::drivers
