#include "hasel/drivers/qtm/protocol.h"

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <limits>

namespace hasel::drivers::qtm {

namespace {

/// Bounds-checked reads from one packet in one byte order.
class Reader {
 public:
  Reader(std::span<const std::uint8_t> b, ByteOrder o) : b_(b), o_(o) {}
  bool u16(std::size_t at, std::uint16_t& v) const { return get(at, v); }
  bool u32(std::size_t at, std::uint32_t& v) const { return get(at, v); }
  bool i64(std::size_t at, std::int64_t& v) const { return get(at, v); }
  bool f32(std::size_t at, float& v) const {
    std::uint32_t u = 0;
    if (!get(at, u)) return false;
    v = std::bit_cast<float>(u);
    return true;
  }

 private:
  template <typename T>
  bool get(std::size_t at, T& v) const {
    if (at > b_.size() || b_.size() - at < sizeof(T)) return false;
    T x;
    std::memcpy(&x, b_.data() + at, sizeof(T));
    const bool host_little = std::endian::native == std::endian::little;
    if ((o_ == ByteOrder::kLittle) != host_little) x = byteswap(x);
    v = x;
    return true;
  }
  template <typename T>
  static T byteswap(T x) {
    std::uint8_t t[sizeof(T)];
    std::memcpy(t, &x, sizeof(T));
    for (std::size_t i = 0; i < sizeof(T) / 2; ++i) std::swap(t[i], t[sizeof(T) - 1 - i]);
    std::memcpy(&x, t, sizeof(T));
    return x;
  }
  std::span<const std::uint8_t> b_;
  ByteOrder o_;
};

std::string reason(const char* what, std::size_t a, std::size_t b) {
  return std::string(what) + " (" + std::to_string(a) + " vs " + std::to_string(b) + ")";
}

}  // namespace

std::string_view to_string(PacketType t) {
  switch (t) {
    case PacketType::kError: return "Error";
    case PacketType::kCommand: return "Command";
    case PacketType::kXml: return "XML";
    case PacketType::kData: return "Data";
    case PacketType::kNoMoreData: return "NoMoreData";
    case PacketType::kC3d: return "C3D";
    case PacketType::kEvent: return "Event";
    case PacketType::kDiscover: return "Discover";
    case PacketType::kQtmFile: return "QTMFile";
  }
  return "unknown";
}

std::string_view to_string(ComponentType t) {
  switch (t) {
    case ComponentType::k3D: return "3D";
    case ComponentType::k3DNoLabels: return "3DNoLabels";
    case ComponentType::kAnalog: return "Analog";
    case ComponentType::kForce: return "Force";
    case ComponentType::k6D: return "6D";
    case ComponentType::k6DEuler: return "6DEuler";
    case ComponentType::k2D: return "2D";
    case ComponentType::k2DLin: return "2DLin";
    case ComponentType::k3DRes: return "3DRes";
    case ComponentType::k3DNoLabelsRes: return "3DNoLabelsRes";
    case ComponentType::k6DRes: return "6DRes";
    case ComponentType::k6DEulerRes: return "6DEulerRes";
    case ComponentType::kAnalogSingle: return "AnalogSingle";
    case ComponentType::kImage: return "Image";
    case ComponentType::kForceSingle: return "ForceSingle";
    case ComponentType::kGazeVector: return "GazeVector";
    case ComponentType::kTimecode: return "Timecode";
    case ComponentType::kSkeleton: return "Skeleton";
    case ComponentType::kEyeTracker: return "EyeTracker";
  }
  return "unknown";
}

std::optional<ComponentType> component_from_name(std::string_view name) {
  // Only these take an option: Analog:channels, AnalogSingle:channels, Skeleton:global.
  std::string_view base = name, option;
  if (const auto colon = name.find(':'); colon != std::string_view::npos) {
    base = name.substr(0, colon);
    option = name.substr(colon + 1);
  }
  auto same = [](std::string_view a, std::string_view b) {
    return a.size() == b.size() &&
           std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) { return std::tolower(static_cast<unsigned char>(x)) == std::tolower(static_cast<unsigned char>(y)); });
  };
  for (std::uint32_t v = 1; v <= 19; ++v) {
    const auto t = static_cast<ComponentType>(v);
    if (!same(base, to_string(t))) continue;
    if (base.size() == name.size()) return t;
    const bool analog = t == ComponentType::kAnalog || t == ComponentType::kAnalogSingle;
    if (analog && !option.empty()) return t;
    if (t == ComponentType::kSkeleton && same(option, "global")) return t;
    return std::nullopt;
  }
  return std::nullopt;
}

std::string parse_header(std::span<const std::uint8_t, kHeaderSize> bytes, ByteOrder order, Header& out) {
  const Reader r(bytes, order);
  std::uint32_t size = 0, type = 0;
  r.u32(0, size);
  r.u32(4, type);
  out.size = size;
  out.raw_type = type;
  out.type = static_cast<PacketType>(type);
  if (size < kHeaderSize) return "packet size " + std::to_string(size) + " is below the 8-byte header";
  if (size > kMaxPacketSize)
    return "packet size " + std::to_string(size) + " is over the " + std::to_string(kMaxPacketSize) + "-byte maximum";
  if (type == static_cast<std::uint32_t>(PacketType::kEvent) && size != kHeaderSize + 1)
    return "an Event packet must be 9 bytes, not " + std::to_string(size);
  if (type == static_cast<std::uint32_t>(PacketType::kNoMoreData) && size != kHeaderSize)
    return "a NoMoreData packet must be 8 bytes, not " + std::to_string(size);
  return "";
}

void Framer::feed(std::span<const std::uint8_t> bytes) {
  if (pos_ > 0 && pos_ == buf_.size()) {
    buf_.clear();
    pos_ = 0;
  }
  buf_.insert(buf_.end(), bytes.begin(), bytes.end());
}

bool Framer::next(std::vector<std::uint8_t>& out, std::string& error) {
  error.clear();
  if (buffered() < kHeaderSize) return false;
  Header h;
  error = parse_header(std::span<const std::uint8_t, kHeaderSize>(buf_.data() + pos_, kHeaderSize), order_, h);
  if (!error.empty()) return false;
  if (buffered() < h.size) return false;
  out.assign(buf_.begin() + static_cast<std::ptrdiff_t>(pos_), buf_.begin() + static_cast<std::ptrdiff_t>(pos_ + h.size));
  pos_ += h.size;
  if (pos_ > 1u << 20) {  // compact now and then
    buf_.erase(buf_.begin(), buf_.begin() + static_cast<std::ptrdiff_t>(pos_));
    pos_ = 0;
  }
  return true;
}

std::optional<std::string> text_payload(std::span<const std::uint8_t> packet, std::string* why) {
  if (packet.size() < kHeaderSize + 1) {
    if (why) *why = "a text packet needs at least its terminating NUL";
    return std::nullopt;
  }
  const auto* begin = reinterpret_cast<const char*>(packet.data() + kHeaderSize);
  const std::size_t n = packet.size() - kHeaderSize;
  const void* nul = std::memchr(begin, '\0', n);
  if (nul == nullptr) {
    if (why) *why = "the text is not NUL-terminated";
    return std::nullopt;
  }
  return std::string(begin, static_cast<const char*>(nul));
}

std::string parse_data(std::span<const std::uint8_t> packet, ByteOrder order, DataFrame& out) {
  const Reader r(packet, order);
  std::uint32_t size = 0, type = 0, count = 0;
  if (!r.u32(0, size) || !r.u32(4, type)) return "a Data packet shorter than its header";
  if (size != packet.size()) return reason("the packet's size field disagrees with its length", size, packet.size());
  if (type != static_cast<std::uint32_t>(PacketType::kData)) return "not a Data packet (type " + std::to_string(type) + ")";
  if (!r.i64(8, out.timestamp_us) || !r.u32(16, out.frame_number) || !r.u32(20, count))
    return "a Data packet shorter than its 24-byte frame header";
  out.body_count = 0;
  out.has_6d = false;
  out.skipped_components = 0;
  std::size_t at = 24;
  for (std::uint32_t c = 0; c < count; ++c) {
    std::uint32_t csize = 0, ctype = 0;
    if (!r.u32(at, csize) || !r.u32(at + 4, ctype))
      return "component " + std::to_string(c) + ": its header runs past the packet";
    if (csize < 8 || csize > packet.size() - at)
      return "component " + std::to_string(c) + ": size " + std::to_string(csize) + " does not fit the packet";
    const auto t = static_cast<ComponentType>(ctype);
    std::size_t per_body = 0;
    bool matrix = false, residual = false;
    switch (t) {
      case ComponentType::k6D: per_body = 48; matrix = true; break;
      case ComponentType::k6DRes: per_body = 52; matrix = true; residual = true; break;
      case ComponentType::k6DEuler: per_body = 24; break;
      case ComponentType::k6DEulerRes: per_body = 28; residual = true; break;
      default: break;
    }
    if (per_body == 0 || out.has_6d) {  // unknown, unused, or a second 6D-family component
      ++out.skipped_components;
      at += csize;
      continue;
    }
    std::uint32_t n = 0;
    if (!r.u32(at + 8, n) || !r.u16(at + 12, out.drop_rate_2d) || !r.u16(at + 14, out.out_of_sync_rate_2d))
      return "component " + std::to_string(c) + ": the 6D header runs past the component";
    if (csize < 16 || (csize - 16) / per_body < n || 16 + per_body * n != csize)
      return "component " + std::to_string(c) + ": " + std::to_string(n) + " bodies of " + std::to_string(per_body) +
             " bytes do not make its size " + std::to_string(csize);
    out.has_6d = true;
    out.body_count = n;
    for (std::uint32_t b = 0; b < n && b < kMaxBodies; ++b) {
      const std::size_t o = at + 16 + per_body * b;
      Body& body = out.bodies[b];
      float f[13] = {};
      const std::size_t floats = per_body / 4;
      for (std::size_t i = 0; i < floats; ++i) r.f32(o + 4 * i, f[i]);  // in bounds: checked above
      body.position_mm = Eigen::Vector3d(f[0], f[1], f[2]);
      body.has_rotation = matrix;
      if (matrix) {
        // Column by column: r11, r21, r31, r12, r22, r32, r13, r23, r33 (Qualisys's clients).
        for (int col = 0; col < 3; ++col)
          for (int row = 0; row < 3; ++row) body.rotation(row, col) = f[3 + 3 * col + row];
        body.euler_deg.setZero();
      } else {
        body.euler_deg = Eigen::Vector3d(f[3], f[4], f[5]);
        body.rotation.setIdentity();
      }
      body.residual_mm = residual ? f[floats - 1] : -1.0;
      // Not tracked: QTM sends NaN. Any non-finite value makes the body invalid, not a number.
      bool finite = body.position_mm.allFinite();
      finite = finite && (matrix ? body.rotation.allFinite() : body.euler_deg.allFinite());
      body.tracked = finite;
    }
    at += csize;
  }
  if (at != packet.size()) return reason("the components do not fill the packet", at, packet.size());
  return "";
}

// ---- building -----------------------------------------------------------------------------------

Writer& Writer::u16(std::uint16_t v) {
  for (int i = 0; i < 2; ++i) b_.push_back(0);
  auto* p = b_.data() + b_.size() - 2;
  if (order_ == ByteOrder::kLittle) { p[0] = static_cast<std::uint8_t>(v); p[1] = static_cast<std::uint8_t>(v >> 8); }
  else { p[1] = static_cast<std::uint8_t>(v); p[0] = static_cast<std::uint8_t>(v >> 8); }
  return *this;
}
Writer& Writer::u32(std::uint32_t v) {
  b_.resize(b_.size() + 4);
  patch_u32(b_.size() - 4, v);
  return *this;
}
void Writer::patch_u32(std::size_t at, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) {
    const auto byte = static_cast<std::uint8_t>(v >> (8 * i));
    b_[at + static_cast<std::size_t>(order_ == ByteOrder::kLittle ? i : 3 - i)] = byte;
  }
}
Writer& Writer::i64(std::int64_t v) {
  const auto u = static_cast<std::uint64_t>(v);
  for (int i = 0; i < 8; ++i) b_.push_back(0);
  auto* p = b_.data() + b_.size() - 8;
  for (int i = 0; i < 8; ++i) p[order_ == ByteOrder::kLittle ? i : 7 - i] = static_cast<std::uint8_t>(u >> (8 * i));
  return *this;
}
Writer& Writer::f32(float v) { return u32(std::bit_cast<std::uint32_t>(v)); }

std::vector<std::uint8_t> make_packet(PacketType type, std::span<const std::uint8_t> payload, ByteOrder order) {
  Writer w(order);
  w.u32(static_cast<std::uint32_t>(kHeaderSize + payload.size())).u32(static_cast<std::uint32_t>(type));
  w.bytes().insert(w.bytes().end(), payload.begin(), payload.end());
  return std::move(w.bytes());
}

std::vector<std::uint8_t> make_text(PacketType type, std::string_view text, ByteOrder order) {
  std::vector<std::uint8_t> p(text.begin(), text.end());
  p.push_back(0);
  return make_packet(type, p, order);
}

std::vector<std::uint8_t> make_event(Event e, ByteOrder order) {
  const std::uint8_t id = static_cast<std::uint8_t>(e);
  return make_packet(PacketType::kEvent, std::span<const std::uint8_t>(&id, 1), order);
}

DataPacketBuilder::DataPacketBuilder(std::int64_t timestamp_us, std::uint32_t frame_number, ByteOrder order) : w_(order) {
  // The component count at offset 20 is patched in finish().
  w_.u32(0).u32(static_cast<std::uint32_t>(PacketType::kData)).i64(timestamp_us).u32(frame_number).u32(0);
}

std::size_t DataPacketBuilder::begin(ComponentType type) {
  const std::size_t at = w_.size();
  w_.u32(0).u32(static_cast<std::uint32_t>(type));
  ++components_;
  return at;
}

void DataPacketBuilder::end(std::size_t at) { w_.patch_u32(at, static_cast<std::uint32_t>(w_.size() - at)); }

DataPacketBuilder& DataPacketBuilder::add_6d(ComponentType type, std::span<const Body> bodies) {
  const auto at = begin(type);
  w_.u32(static_cast<std::uint32_t>(bodies.size())).u16(0).u16(0);  // body count, 2D drop rate, out-of-sync rate
  const bool matrix = type == ComponentType::k6D || type == ComponentType::k6DRes;
  const bool residual = type == ComponentType::k6DRes || type == ComponentType::k6DEulerRes;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (const auto& b : bodies) {
    auto f = [&](double v) { w_.f32(b.tracked ? static_cast<float>(v) : nan); };
    for (int i = 0; i < 3; ++i) f(b.position_mm(i));
    if (matrix) {
      for (int col = 0; col < 3; ++col)
        for (int row = 0; row < 3; ++row) f(b.rotation(row, col));
    } else {
      for (int i = 0; i < 3; ++i) f(b.euler_deg(i));
    }
    if (residual) f(b.residual_mm);
  }
  end(at);
  return *this;
}

DataPacketBuilder& DataPacketBuilder::add_3d(ComponentType type, std::span<const Marker> markers) {
  const auto at = begin(type);
  w_.u32(static_cast<std::uint32_t>(markers.size())).u16(0).u16(0);  // marker count, 2D drop rate, out-of-sync rate
  const bool ids = type == ComponentType::k3DNoLabels || type == ComponentType::k3DNoLabelsRes;
  const bool residual = type == ComponentType::k3DRes || type == ComponentType::k3DNoLabelsRes;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (const auto& m : markers) {
    for (int i = 0; i < 3; ++i) w_.f32(m.tracked ? static_cast<float>(m.position_mm(i)) : nan);
    // 3DRes: x y z residual; 3DNoLabels: x y z id; 3DNoLabelsRes: x y z id residual.
    if (ids) w_.u32(m.id);
    if (residual) w_.f32(m.tracked ? static_cast<float>(m.residual_mm) : nan);
  }
  end(at);
  return *this;
}

DataPacketBuilder& DataPacketBuilder::add_empty(ComponentType type) {
  const auto at = begin(type);
  w_.u32(0);
  if (type == ComponentType::k2D || type == ComponentType::k2DLin) w_.u16(0).u16(0);
  end(at);
  return *this;
}

std::vector<std::uint8_t> DataPacketBuilder::finish() {
  w_.patch_u32(20, components_);
  w_.patch_u32(0, static_cast<std::uint32_t>(w_.size()));
  return std::move(w_.bytes());
}

std::vector<std::uint8_t> make_6d_data(std::int64_t timestamp_us, std::uint32_t frame_number, std::span<const Body> bodies,
                                       ComponentType type, ByteOrder order) {
  return DataPacketBuilder(timestamp_us, frame_number, order).add_6d(type, bodies).finish();
}

}  // namespace hasel::drivers::qtm
