// The simulated QTM server as a stand-in for QTM (issue 15, item 8; docs/MOCAP.md): a raw client
// of its own (a blocking socket and the packet layer, not QtmClient) checks the frame numbers of
// the one camera clock across connections, the ports of base_port 0, every component, the Euler
// angles, the replies to each command and to bad input. Waits are bounded; no timing is asserted.
#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <optional>
#include <thread>

#include "hasel/drivers/qtm/protocol.h"
#include "hasel/drivers/sim/qtm_server.h"
#include "hasel/drivers/sim/sim_qtm_cameras.h"

namespace hasel::drivers {
namespace {

using qtm::ByteOrder;
using qtm::ComponentType;
using qtm::PacketType;
using sim::QtmServer;
using sim::QtmServerConfig;

/// A blocking client that speaks only the packet layer; every read waits at most `timeout_ms`.
class Raw {
 public:
  explicit Raw(std::uint16_t port, ByteOrder order = ByteOrder::kLittle) : order_(order), framer_(order) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ok_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    const int one = 1;
    ::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  }
  ~Raw() { ::close(fd_); }
  bool ok() const { return ok_; }
  void send_bytes(const std::vector<std::uint8_t>& b) { ASSERT_EQ(::send(fd_, b.data(), b.size(), MSG_NOSIGNAL), static_cast<ssize_t>(b.size())); }
  void send(const std::string& text, PacketType t = PacketType::kCommand) { send_bytes(qtm::make_text(t, text, order_)); }
  /// The next packet, or nullopt on a timeout or a closed connection.
  std::optional<std::vector<std::uint8_t>> packet(int timeout_ms = 5000) {
    std::vector<std::uint8_t> p;
    std::string err;
    while (!framer_.next(p, err)) {
      if (!err.empty()) return std::nullopt;
      pollfd pf{fd_, POLLIN, 0};
      if (::poll(&pf, 1, timeout_ms) <= 0) return std::nullopt;
      std::uint8_t buf[8192];
      const auto n = ::recv(fd_, buf, sizeof buf, 0);
      if (n <= 0) return std::nullopt;
      framer_.feed(std::span<const std::uint8_t>(buf, static_cast<std::size_t>(n)));
    }
    return p;
  }
  static PacketType type(const std::vector<std::uint8_t>& p, ByteOrder o) {
    qtm::Header h;
    qtm::parse_header(std::span<const std::uint8_t, 8>(p.data(), 8), o, h);
    return h.type;
  }
  /// The next packet that is not an Event.
  std::optional<std::vector<std::uint8_t>> reply() {
    for (;;) {
      auto p = packet();
      if (!p || type(*p, order_) != PacketType::kEvent) return p;
    }
  }
  /// Sends a command; its reply's type and text ("" for a packet without text).
  std::pair<PacketType, std::string> cmd(const std::string& text, PacketType t = PacketType::kCommand) {
    send(text, t);
    auto p = reply();
    if (!p) return {PacketType::kDiscover, "(no reply)"};
    const auto s = qtm::text_payload(*p);
    return {type(*p, order_), s.value_or("")};
  }
  /// The next Data packet, parsed.
  std::optional<qtm::DataFrame> frame() {
    for (;;) {
      auto p = reply();
      if (!p) return std::nullopt;
      if (type(*p, order_) != PacketType::kData) continue;
      qtm::DataFrame f;
      if (!qtm::parse_data(*p, order_, f).empty()) return std::nullopt;
      return f;
    }
  }
  /// GetCurrentFrame until there is a frame (NoMoreData before the cameras' first one); raw packet.
  std::optional<std::vector<std::uint8_t>> current(const std::string& components) {
    for (int i = 0; i < 500; ++i) {
      send("GetCurrentFrame " + components);
      auto p = reply();
      if (!p) return std::nullopt;
      if (type(*p, order_) == PacketType::kData) return p;
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return std::nullopt;
  }
  bool welcome() {
    auto p = packet();
    return p && type(*p, order_) == PacketType::kCommand && qtm::text_payload(*p) == "QTM RT Interface connected";
  }

 private:
  int fd_ = -1;
  bool ok_ = false;
  ByteOrder order_;
  qtm::Framer framer_;
};

/// A pose with an asymmetric rotation, so a transposed or mis-ordered matrix shows.
qtm::Body tilted(double t) {
  qtm::Body b;
  b.tracked = true;
  b.position_mm = Eigen::Vector3d(10.0 * std::cos(t), 20.0, 900.0);
  b.rotation = (Eigen::AngleAxisd(0.3 + 0.1 * t, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(-0.4, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return b;
}

/// The components of a raw Data packet: type -> (offset, size).
std::map<std::uint32_t, std::pair<std::size_t, std::uint32_t>> components(const std::vector<std::uint8_t>& p) {
  std::map<std::uint32_t, std::pair<std::size_t, std::uint32_t>> m;
  std::uint32_t count = 0;
  std::memcpy(&count, p.data() + 20, 4);
  std::size_t at = 24;
  for (std::uint32_t i = 0; i < count && at + 8 <= p.size(); ++i) {
    std::uint32_t size = 0, type = 0;
    std::memcpy(&size, p.data() + at, 4);
    std::memcpy(&type, p.data() + at + 4, 4);
    m[type] = {at, size};
    at += size;
  }
  return m;
}

float f32_at(const std::vector<std::uint8_t>& p, std::size_t at) {
  float f = 0;
  std::memcpy(&f, p.data() + at, 4);
  return f;
}

TEST(QtmServer, BasePortZeroKeepsBasePlusOneAndBasePlusTwo) {
  QtmServer s({}, tilted);
  s.start();
  EXPECT_EQ(s.big_endian_port(), s.little_endian_port() + 1);
  EXPECT_EQ(s.base_port() + 1, s.little_endian_port());
  Raw be(static_cast<std::uint16_t>(s.base_port() + 2), ByteOrder::kBig);
  ASSERT_TRUE(be.ok() && be.welcome());
  EXPECT_EQ(be.cmd("ByteOrder").second, "Byte order is big endian");
}

TEST(QtmServer, EveryConnectionSeesTheOneCameraClocksNumbers) {
  QtmServer s({}, tilted);
  s.start();
  Raw div(s.little_endian_port()), freq(s.little_endian_port()), all(s.little_endian_port()), fast(s.little_endian_port());
  for (Raw* r : {&div, &freq, &all, &fast}) ASSERT_TRUE(r->welcome());
  div.send("StreamFrames FrequencyDivisor:3 6D");
  freq.send("StreamFrames Frequency:50 6D");  // 150 Hz cameras: every third
  all.send("StreamFrames AllFrames 6D");
  fast.send("StreamFrames Frequency:1000 6D");  // above the camera rate: still every camera frame, once
  std::map<std::uint32_t, std::int64_t> stamp;
  auto collect = [&](Raw& r, std::uint32_t step) {
    std::optional<std::uint32_t> last;
    for (int i = 0; i < 6; ++i) {
      const auto f = r.frame();
      ASSERT_TRUE(f);
      EXPECT_EQ(f->frame_number % step, 0u);
      if (last) {
        EXPECT_EQ(f->frame_number - *last, step);
      }
      last = f->frame_number;
      // The camera's own time of that frame, the same on every connection.
      EXPECT_EQ(f->timestamp_us, std::llround(f->frame_number * 1e6 / 150.0));
      auto [it, fresh] = stamp.emplace(f->frame_number, f->timestamp_us);
      if (!fresh) {
        EXPECT_EQ(it->second, f->timestamp_us);
      }
    }
  };
  collect(div, 3);
  collect(freq, 3);
  collect(all, 1);
  collect(fast, 1);
}

TEST(QtmServer, CameraModeNumbersFramesByTheCamerasForEveryConnection) {
  sim::SimQtmCamerasConfig k;
  sim::SimQtmCameras cams(k);
  cams.start();
  Raw a(cams.server().little_endian_port()), b(cams.server().little_endian_port());
  ASSERT_TRUE(a.welcome() && b.welcome());
  a.send("StreamFrames FrequencyDivisor:3 6D");
  b.send("StreamFrames Frequency:50 6D");
  ASSERT_EQ(a.cmd("QTMVersion").first, PacketType::kCommand);  // both streams are set up
  ASSERT_EQ(b.cmd("QTMVersion").first, PacketType::kCommand);
  for (std::uint32_t n = 1; n <= 12; ++n) {
    MocapFrame f;
    f.frame_number = n;
    f.timestamp = std::chrono::microseconds(6667 * n);
    f.valid = true;
    cams.offer(f);
  }
  for (Raw* r : {&a, &b})
    for (std::uint32_t want : {3u, 6u, 9u, 12u}) {
      const auto f = r->frame();
      ASSERT_TRUE(f);
      EXPECT_EQ(f->frame_number, want);
      EXPECT_EQ(f->timestamp_us, 6667 * static_cast<std::int64_t>(want));
    }
}

TEST(QtmServer, ServesEveryComponentAndEulerAnglesThatRebuildTheMatrix) {
  QtmServer s({}, tilted);
  s.start();
  Raw r(s.little_endian_port());
  ASSERT_TRUE(r.welcome());
  std::string all;
  for (std::uint32_t v = 1; v <= 19; ++v) all += std::string(qtm::to_string(static_cast<ComponentType>(v))) + " ";
  const auto p = r.current(all);
  ASSERT_TRUE(p);
  const auto c = components(*p);
  ASSERT_EQ(c.size(), 19u);
  EXPECT_EQ(c.at(5).second, 16u + 48u);       // 6D
  EXPECT_EQ(c.at(11).second, 16u + 52u);      // 6DRes
  EXPECT_EQ(c.at(6).second, 16u + 24u);       // 6DEuler
  EXPECT_EQ(c.at(12).second, 16u + 28u);      // 6DEulerRes
  EXPECT_EQ(c.at(1).second, 16u + 3 * 12u);   // 3D: three markers
  EXPECT_EQ(c.at(9).second, 16u + 3 * 16u);   // 3DRes
  EXPECT_EQ(c.at(2).second, 16u + 3 * 16u);   // 3DNoLabels
  EXPECT_EQ(c.at(10).second, 16u + 3 * 20u);  // 3DNoLabelsRes
  EXPECT_EQ(c.at(7).second, 16u);             // 2D: no cameras
  for (std::uint32_t t : {3u, 4u, 13u, 14u, 15u, 16u, 17u, 18u, 19u}) EXPECT_EQ(c.at(t).second, 12u) << t;
  qtm::DataFrame f;
  ASSERT_EQ(qtm::parse_data(*p, ByteOrder::kLittle, f), "");
  ASSERT_TRUE(f.has_6d && f.bodies[0].tracked);
  const Eigen::Matrix3d R = f.bodies[0].rotation;
  // 6DEuler: roll, pitch, yaw with R = Rx(roll) Ry(pitch) Rz(yaw) (docs/MOCAP.md).
  const std::size_t e = c.at(6).first + 16;
  const double d2r = M_PI / 180.0;
  const Eigen::Matrix3d Re = (Eigen::AngleAxisd(f32_at(*p, e + 12) * d2r, Eigen::Vector3d::UnitX()) *
                              Eigen::AngleAxisd(f32_at(*p, e + 16) * d2r, Eigen::Vector3d::UnitY()) *
                              Eigen::AngleAxisd(f32_at(*p, e + 20) * d2r, Eigen::Vector3d::UnitZ()))
                                 .toRotationMatrix();
  EXPECT_LT((Re - R).norm(), 1e-5);
  EXPECT_FLOAT_EQ(f32_at(*p, e), static_cast<float>(f.bodies[0].position_mm.x()));
  // 3DNoLabelsRes: x y z id residual.
  const std::size_t m = c.at(10).first + 16;
  std::uint32_t id = 0;
  std::memcpy(&id, p->data() + m + 12, 4);
  EXPECT_EQ(id, 1u);
  EXPECT_GE(f32_at(*p, m + 16), 0.0f);
  // The first marker is the body's first point, (0, 0, 10) in the body, moved by the pose.
  const Eigen::Vector3d m1 = f.bodies[0].position_mm + R * Eigen::Vector3d(0, 0, 10);
  const std::size_t m3 = c.at(1).first + 16;
  EXPECT_NEAR(f32_at(*p, m3), m1.x(), 1e-3);
  EXPECT_NEAR(f32_at(*p, m3 + 8), m1.z(), 1e-3);
}

TEST(QtmServer, EveryCommandAndAnXmlPacketGetAnAnswer) {
  QtmServer s({}, tilted);
  s.start();
  Raw r(s.little_endian_port());
  ASSERT_TRUE(r.welcome());
  using P = PacketType;
  const std::vector<std::pair<std::string, std::pair<P, std::string>>> want = {
      {"Version 1.19", {P::kCommand, "Version set to 1.19"}},
      {"Version", {P::kCommand, "Version is 1.19"}},
      {"Version 1.7", {P::kError, "Version NOT supported"}},
      {"ByteOrder", {P::kCommand, "Byte order is little endian"}},
      {"Start", {P::kError, "You must be master to issue this command"}},
      {"TakeControl", {P::kCommand, "You are now master"}},
      {"New", {P::kCommand, "Already connected"}},
      {"Start", {P::kCommand, "Starting measurement"}},
      {"SetQTMEvent mark", {P::kCommand, "Event set"}},
      {"Stop", {P::kCommand, "Stopping measurement"}},
      {"Stop", {P::kError, "No measurement is running"}},
      {"CheckLicense 1234", {P::kCommand, "License pass"}},
      {"ReleaseControl", {P::kCommand, "You are now a regular client"}},
      {"Frobnicate", {P::kError, "Parse Error"}},
      {"GetParameters Calibration", {P::kError, "Parameters not available: qtm-sim has no calibration"}},
  };
  for (const auto& [c, w] : want) EXPECT_EQ(r.cmd(c), w) << c;
  EXPECT_EQ(r.cmd("TakeControl").first, P::kCommand);
  const auto x = r.cmd("<QTM_Settings/>", P::kXml);
  EXPECT_EQ(x.first, P::kError);
  EXPECT_NE(x.second.find("Setting parameters failed"), std::string::npos) << x.second;
  EXPECT_EQ(r.cmd("GetParameters General 6D").first, P::kXml);
}

TEST(QtmServer, TheParametersXmlCarriesTheCameraRate) {
  std::string xml, err;
  ASSERT_TRUE(QtmServer::parameters_xml({"general"}, "shoulder", 28, 150.0, xml, err));
  EXPECT_NE(xml.find("<Frequency>150</Frequency>"), std::string::npos);
  EXPECT_EQ(xml.rfind("<QTM_Parameters_Ver_1.28>", 0), 0u);
  ASSERT_TRUE(QtmServer::parameters_xml({"6d"}, "a<b", 19, 150.0, xml, err));
  EXPECT_EQ(xml.rfind("<QTM_Parameters>", 0), 0u);  // the root before 1.21
  EXPECT_NE(xml.find("<Name>a&lt;b</Name>"), std::string::npos);
  EXPECT_FALSE(QtmServer::parameters_xml({"6e"}, "shoulder", 28, 150.0, xml, err));
  EXPECT_EQ(err, "Parse Error");
  EXPECT_FALSE(QtmServer::parameters_xml({}, "shoulder", 28, 150.0, xml, err));
}

TEST(QtmServer, BadInputGetsAnErrorAndTheServerGoesOn) {
  QtmServer s({}, tilted);
  s.start();
  {
    Raw r(s.little_endian_port());
    ASSERT_TRUE(r.welcome());
    qtm::Writer w(ByteOrder::kLittle);
    w.u32(3).u32(1);  // a size below the header: a protocol error, answered, then closed
    r.send_bytes(w.bytes());
    const auto p = r.packet();
    ASSERT_TRUE(p);
    EXPECT_EQ(Raw::type(*p, ByteOrder::kLittle), PacketType::kError);
    EXPECT_NE(qtm::text_payload(*p)->find("Protocol error"), std::string::npos);
    EXPECT_FALSE(r.packet(2000));  // closed
  }
  Raw r(s.little_endian_port());
  ASSERT_TRUE(r.welcome());
  // Odd text as commands: each gets an answer (most an Error), none takes the server down.
  for (const char* junk : {"", " ", "StreamFrames", "StreamFrames Frequency:-5 6D", "StreamFrames Frequency:nan 6D", "StreamFrames Frequency:1e-300 6D",
                           "StreamFrames AllFrames UDP:1.2.3:99999 6D", "GetCurrentFrame Analog:", "Version 1.",
                           "Version 99999999999999999999.1", "TakeControl \x01\x02", "GetParameters 6D 6D all all"}) {
    const auto [t, text] = r.cmd(junk);
    EXPECT_NE(t, PacketType::kDiscover) << junk << ": " << text;  // kDiscover stands for no reply
    EXPECT_NE(t, PacketType::kData) << junk;
  }
  EXPECT_EQ(r.cmd("QTMVersion").first, PacketType::kCommand);
}

TEST(QtmProtocol, ComponentNamesAreCaseInsensitiveAndTakeOnlyTheirOptions) {
  EXPECT_EQ(qtm::component_from_name("6deulerres"), ComponentType::k6DEulerRes);
  EXPECT_EQ(qtm::component_from_name("3DNOLABELS"), ComponentType::k3DNoLabels);
  EXPECT_EQ(qtm::component_from_name("Analog:1,2"), ComponentType::kAnalog);
  EXPECT_EQ(qtm::component_from_name("skeleton:global"), ComponentType::kSkeleton);
  EXPECT_FALSE(qtm::component_from_name("skeleton:local"));
  EXPECT_FALSE(qtm::component_from_name("6D:x"));
  EXPECT_FALSE(qtm::component_from_name("Analog:"));
  EXPECT_FALSE(qtm::component_from_name("7D"));
  EXPECT_FALSE(qtm::component_from_name(""));
}

}  // namespace
}  // namespace hasel::drivers
