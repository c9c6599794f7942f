// The QTM RT packet layer against byte-level fixtures written here from the documented layout
// (shared/reference/qtm-rt-protocol.md), independent of the library's own Writer.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <numbers>

#include "hasel/drivers/qtm/protocol.h"

namespace hasel::drivers::qtm {
namespace {

/// Bytes by hand: each value appended in the given byte order.
struct Bytes {
  bool little = true;
  std::vector<std::uint8_t> b;
  Bytes& n(std::uint64_t v, int width) {
    for (int i = 0; i < width; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * (little ? i : width - 1 - i))));
    return *this;
  }
  Bytes& u16(std::uint16_t v) { return n(v, 2); }
  Bytes& u32(std::uint32_t v) { return n(v, 4); }
  Bytes& i64(std::int64_t v) { return n(static_cast<std::uint64_t>(v), 8); }
  Bytes& f(float v) {
    std::uint32_t u;
    std::memcpy(&u, &v, 4);
    return n(u, 4);
  }
};

/// A Data packet with one 6D component holding `bodies` x 12 floats, written field by field.
std::vector<std::uint8_t> data_6d(bool little, const std::vector<std::array<float, 12>>& bodies,
                                  std::uint32_t frame = 7, std::int64_t ts = 123456789) {
  const std::uint32_t comp = 16 + 48 * static_cast<std::uint32_t>(bodies.size());
  Bytes x{little, {}};
  x.u32(24 + comp).u32(3).i64(ts).u32(frame).u32(1);
  x.u32(comp).u32(5).u32(static_cast<std::uint32_t>(bodies.size())).u16(0).u16(0);
  for (const auto& body : bodies)
    for (float v : body) x.f(v);
  return x.b;
}

TEST(QtmProtocol, HeaderInBothByteOrders) {
  const std::uint8_t le[8] = {0x11, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00};
  const std::uint8_t be[8] = {0x00, 0x00, 0x00, 0x11, 0x00, 0x00, 0x00, 0x01};
  Header h;
  EXPECT_EQ(parse_header(std::span<const std::uint8_t, 8>(le, 8), ByteOrder::kLittle, h), "");
  EXPECT_EQ(h.size, 17u);
  EXPECT_EQ(h.type, PacketType::kCommand);
  EXPECT_EQ(parse_header(std::span<const std::uint8_t, 8>(be, 8), ByteOrder::kBig, h), "");
  EXPECT_EQ(h.size, 17u);
  EXPECT_EQ(h.type, PacketType::kCommand);
  // Read in the wrong order the size is absurd: a protocol error, not a 285 MB allocation.
  EXPECT_NE(parse_header(std::span<const std::uint8_t, 8>(le, 8), ByteOrder::kBig, h), "");
}

TEST(QtmProtocol, SizesBelowEightOverTheMaximumAndBadFixedSizesAreErrors) {
  Header h;
  for (std::uint32_t size : {0u, 7u, kMaxPacketSize + 1, 0xFFFFFFFFu}) {
    auto b = Bytes{true, {}}.u32(size).u32(1).b;
    EXPECT_NE(parse_header(std::span<const std::uint8_t, 8>(b.data(), 8), ByteOrder::kLittle, h), "") << size;
  }
  auto ev = Bytes{true, {}}.u32(10).u32(6).b;  // an Event is exactly 9 bytes
  EXPECT_NE(parse_header(std::span<const std::uint8_t, 8>(ev.data(), 8), ByteOrder::kLittle, h).find("Event"), std::string::npos);
  auto nmd = Bytes{true, {}}.u32(9).u32(4).b;
  EXPECT_NE(parse_header(std::span<const std::uint8_t, 8>(nmd.data(), 8), ByteOrder::kLittle, h), "");
}

TEST(QtmProtocol, TextPacketsCarryTheirNul) {
  const auto p = make_text(PacketType::kCommand, "QTM RT Interface connected", ByteOrder::kLittle);
  ASSERT_EQ(p.size(), 8u + 26u + 1u);
  EXPECT_EQ(p[0], 35);
  EXPECT_EQ(p.back(), 0);
  EXPECT_EQ(text_payload(p).value(), "QTM RT Interface connected");
  auto cut = p;
  cut.back() = 'x';  // no terminating NUL
  std::string why;
  EXPECT_FALSE(text_payload(cut, &why).has_value());
  EXPECT_NE(why.find("NUL"), std::string::npos);
  const auto e = make_event(Event::kCaptureStarted, ByteOrder::kBig);
  EXPECT_EQ(e, (std::vector<std::uint8_t>{0, 0, 0, 9, 0, 0, 0, 6, 3}));
}

TEST(QtmProtocol, SixDInBothOrdersWithAnAsymmetricRotationReadColumnByColumn) {
  // R = rotation of 30 deg about z then 20 deg about x: no symmetry hides a transpose.
  const double a = 30.0 * std::numbers::pi / 180.0, b = 20.0 * std::numbers::pi / 180.0;
  Eigen::Matrix3d Rz, Rx;
  Rz << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  Rx << 1, 0, 0, 0, std::cos(b), -std::sin(b), 0, std::sin(b), std::cos(b);
  const Eigen::Matrix3d R = Rz * Rx;
  ASSERT_GT((R - R.transpose()).norm(), 0.3);
  std::array<float, 12> body{12.5f, -3.25f, 400.0f};
  for (int col = 0; col < 3; ++col)
    for (int row = 0; row < 3; ++row) body[static_cast<std::size_t>(3 + 3 * col + row)] = static_cast<float>(R(row, col));
  for (bool little : {true, false}) {
    const auto p = data_6d(little, {body});
    DataFrame f;
    ASSERT_EQ(parse_data(p, little ? ByteOrder::kLittle : ByteOrder::kBig, f), "");
    EXPECT_EQ(f.frame_number, 7u);
    EXPECT_EQ(f.timestamp_us, 123456789);
    ASSERT_EQ(f.body_count, 1u);
    EXPECT_TRUE(f.bodies[0].tracked && f.bodies[0].has_rotation);
    EXPECT_NEAR((f.bodies[0].position_mm - Eigen::Vector3d(12.5, -3.25, 400.0)).norm(), 0.0, 1e-6);
    EXPECT_NEAR((f.bodies[0].rotation - R).norm(), 0.0, 1e-6);
  }
}

TEST(QtmProtocol, EverySixDVariant) {
  Body in;
  in.tracked = true;
  in.position_mm = Eigen::Vector3d(1, 2, 3);
  in.rotation << 0, -1, 0, 1, 0, 0, 0, 0, 1;
  in.euler_deg = Eigen::Vector3d(10, -20, 30);
  in.residual_mm = 0.75;
  const Body bodies[2] = {in, in};
  for (auto t : {ComponentType::k6D, ComponentType::k6DRes, ComponentType::k6DEuler, ComponentType::k6DEulerRes}) {
    const auto p = make_6d_data(5, 9, bodies, t, ByteOrder::kLittle);
    const std::size_t per = t == ComponentType::k6D ? 48 : t == ComponentType::k6DRes ? 52 : t == ComponentType::k6DEuler ? 24 : 28;
    EXPECT_EQ(p.size(), 24 + 16 + 2 * per);
    DataFrame f;
    ASSERT_EQ(parse_data(p, ByteOrder::kLittle, f), "") << static_cast<int>(t);
    ASSERT_EQ(f.body_count, 2u);
    const auto& b = f.bodies[1];
    EXPECT_TRUE(b.tracked);
    EXPECT_EQ(b.position_mm, Eigen::Vector3d(1, 2, 3));
    const bool matrix = t == ComponentType::k6D || t == ComponentType::k6DRes;
    EXPECT_EQ(b.has_rotation, matrix);
    if (matrix) EXPECT_NEAR((b.rotation - in.rotation).norm(), 0.0, 1e-7);
    else EXPECT_NEAR((b.euler_deg - in.euler_deg).norm(), 0.0, 1e-5);
    const bool res = t == ComponentType::k6DRes || t == ComponentType::k6DEulerRes;
    EXPECT_DOUBLE_EQ(b.residual_mm, res ? 0.75 : -1.0);
  }
}

TEST(QtmProtocol, ANanBodyIsUntrackedNotANumber) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::array<float, 12> lost;
  lost.fill(nan);
  std::array<float, 12> ok{1, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1};
  DataFrame f;
  ASSERT_EQ(parse_data(data_6d(true, {lost, ok}), ByteOrder::kLittle, f), "");
  EXPECT_FALSE(f.bodies[0].tracked);
  EXPECT_TRUE(f.bodies[1].tracked);
  ok[5] = nan;  // one rotation element
  ASSERT_EQ(parse_data(data_6d(true, {ok}), ByteOrder::kLittle, f), "");
  EXPECT_FALSE(f.bodies[0].tracked);
}

TEST(QtmProtocol, UnknownComponentsAreSkippedBySize) {
  // A 3D component (type 1, 20 bytes of payload) and an unknown type 99 around the 6D one.
  std::array<float, 12> body{1, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1};
  Bytes x{true, {}};
  const std::uint32_t total = 24 + 28 + 12 + (16 + 48);
  x.u32(total).u32(3).i64(1).u32(2).u32(3);
  x.u32(28).u32(1);
  for (int i = 0; i < 5; ++i) x.u32(0xDEADBEEF);
  x.u32(12).u32(99).u32(0xFFFFFFFF);
  x.u32(64).u32(5).u32(1).u16(0).u16(0);
  for (float v : body) x.f(v);
  DataFrame f;
  ASSERT_EQ(parse_data(x.b, ByteOrder::kLittle, f), "");
  EXPECT_EQ(f.skipped_components, 2u);
  EXPECT_TRUE(f.has_6d && f.bodies[0].tracked);
}

TEST(QtmProtocol, MalformedDataPacketsAreErrorsNeverOverReads) {
  std::array<float, 12> body{1, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1};
  const auto good = data_6d(true, {body});
  DataFrame f;
  // Truncated anywhere: the size field no longer matches (and nothing past the end is read).
  for (std::size_t n = 0; n < good.size(); ++n) {
    std::vector<std::uint8_t> cut(good.begin(), good.begin() + static_cast<long>(n));
    EXPECT_NE(parse_data(cut, ByteOrder::kLittle, f), "") << n;
  }
  // A component size larger than the packet.
  auto big = good;
  big[24] = 0xFF;
  big[25] = 0xFF;
  EXPECT_NE(parse_data(big, ByteOrder::kLittle, f).find("does not fit"), std::string::npos);
  // A body count that does not match the component size.
  auto count = good;
  count[32] = 2;
  EXPECT_NE(parse_data(count, ByteOrder::kLittle, f).find("bodies"), std::string::npos);
  // A component size below its 8-byte header.
  auto tiny = good;
  tiny[24] = 4;
  tiny[25] = 0;
  EXPECT_NE(parse_data(tiny, ByteOrder::kLittle, f), "");
  // More components announced than present.
  auto more = good;
  more[20] = 2;
  EXPECT_NE(parse_data(more, ByteOrder::kLittle, f), "");
}

TEST(QtmProtocol, TheFramerSplitsAStreamAtAnyChunking) {
  std::vector<std::uint8_t> stream;
  const auto a = make_text(PacketType::kCommand, "Version set to 1.28", ByteOrder::kLittle);
  const auto e = make_event(Event::kCaptureStarted, ByteOrder::kLittle);
  std::array<float, 12> body{1, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1};
  const auto d = data_6d(true, {body});
  for (const auto* p : {&a, &e, &d, &e, &a}) stream.insert(stream.end(), p->begin(), p->end());
  for (std::size_t chunk : {std::size_t{1}, std::size_t{3}, std::size_t{8}, std::size_t{17}, stream.size()}) {
    Framer fr(ByteOrder::kLittle);
    std::vector<std::vector<std::uint8_t>> got;
    std::vector<std::uint8_t> pkt;
    std::string err;
    for (std::size_t i = 0; i < stream.size(); i += chunk) {
      fr.feed(std::span<const std::uint8_t>(stream.data() + i, std::min(chunk, stream.size() - i)));
      while (fr.next(pkt, err)) got.push_back(pkt);
      ASSERT_EQ(err, "");
    }
    ASSERT_EQ(got.size(), 5u) << chunk;
    EXPECT_EQ(got[0], a);
    EXPECT_EQ(got[1], e);
    EXPECT_EQ(got[2], d);
    EXPECT_EQ(fr.buffered(), 0u);
  }
}

TEST(QtmProtocol, TheFramerReportsAnOversizeOrTinySizeAsAProtocolError) {
  for (std::uint32_t size : {3u, kMaxPacketSize + 8}) {
    Framer fr(ByteOrder::kLittle);
    const auto b = Bytes{true, {}}.u32(size).u32(3).b;
    fr.feed(b);
    std::vector<std::uint8_t> pkt;
    std::string err;
    EXPECT_FALSE(fr.next(pkt, err));
    EXPECT_NE(err, "") << size;
  }
}

}  // namespace
}  // namespace hasel::drivers::qtm
