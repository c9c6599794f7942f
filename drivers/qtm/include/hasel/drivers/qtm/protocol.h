#pragma once
// The Qualisys Track Manager real-time protocol's packet layer (shared/reference/qtm-rt-protocol.md),
// with no I/O: framing a byte stream into packets, parsing Data packets' 6D components, and
// building packets. Shared by the client (drivers/qtm) and the simulated QTM server.
//
// Every read is bounds-checked against the packet's own size and the buffer: a short, oversize or
// malformed packet is a protocol error with a reason, never an over-read.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace hasel::drivers::qtm {

/// The byte order of a connection is fixed by its port: base+1 little-endian, base+2 big-endian.
enum class ByteOrder : std::uint8_t { kLittle, kBig };

enum class PacketType : std::uint32_t {
  kError = 0, kCommand = 1, kXml = 2, kData = 3, kNoMoreData = 4, kC3d = 5, kEvent = 6, kDiscover = 7, kQtmFile = 8
};
std::string_view to_string(PacketType t);

/// Every component type of a Data packet (qtm-rt-protocol.md, "Data packet").
enum class ComponentType : std::uint32_t {
  k3D = 1, k3DNoLabels = 2, kAnalog = 3, kForce = 4, k6D = 5, k6DEuler = 6, k2D = 7, k2DLin = 8, k3DRes = 9,
  k3DNoLabelsRes = 10, k6DRes = 11, k6DEulerRes = 12, kAnalogSingle = 13, kImage = 14, kForceSingle = 15,
  kGazeVector = 16, kTimecode = 17, kSkeleton = 18, kEyeTracker = 19
};
/// The component's name in StreamFrames/GetCurrentFrame ("6DRes", "3DNoLabels", ...).
std::string_view to_string(ComponentType t);
/// A component named in a StreamFrames/GetCurrentFrame command, case-insensitively, with an
/// optional ":option" (Analog:1,2, Skeleton:global) ignored. nullopt for an unknown name.
std::optional<ComponentType> component_from_name(std::string_view name);

/// Event ids carried by Event packets.
enum class Event : std::uint8_t {
  kConnected = 1, kConnectionClosed = 2, kCaptureStarted = 3, kCaptureStopped = 4, kCalibrationStarted = 6,
  kCalibrationStopped = 7, kRtFromFileStarted = 8, kRtFromFileStopped = 9, kWaitingForTrigger = 10,
  kCameraSettingsChanged = 11, kQtmShuttingDown = 12, kCaptureSaved = 13, kReprocessingStarted = 14,
  kReprocessingStopped = 15, kTrigger = 16
};

inline constexpr std::size_t kHeaderSize = 8;
/// The largest packet this client accepts. A 6D frame of 1000 bodies is ~48 KB; parameter XML a
/// few hundred KB. Anything larger is treated as a corrupt size.
inline constexpr std::uint32_t kMaxPacketSize = 4u * 1024u * 1024u;
inline constexpr std::size_t kMaxBodies = 32;  ///< bodies kept per frame (the rest are counted, not kept)

struct Header {
  std::uint32_t size = 0;  ///< whole packet, header included
  PacketType type = PacketType::kError;
  std::uint32_t raw_type = 0;
};

/// Reads a header from exactly 8 bytes. Returns the reason when the size is below 8 or over the
/// maximum ("" when fine). An unknown type is not an error here: its packet is skipped by size.
std::string parse_header(std::span<const std::uint8_t, kHeaderSize> bytes, ByteOrder order, Header& out);

/// Splits a byte stream (any chunking, down to single bytes) into whole packets.
class Framer {
 public:
  explicit Framer(ByteOrder order) : order_(order) {}
  /// Appends received bytes.
  void feed(std::span<const std::uint8_t> bytes);
  /// The next whole packet (header included) into `out`. Returns false when more bytes are needed.
  /// On a protocol error sets `error` (the connection must be reset) and returns false.
  bool next(std::vector<std::uint8_t>& out, std::string& error);
  std::size_t buffered() const { return buf_.size() - pos_; }
  void reset() { buf_.clear(); pos_ = 0; }

 private:
  ByteOrder order_;
  std::vector<std::uint8_t> buf_;
  std::size_t pos_ = 0;
};

/// One rigid body of a 6D component, in the mocap system's frame.
struct Body {
  bool tracked = false;                    ///< false when QTM sent NaN (not tracked)
  Eigen::Vector3d position_mm = Eigen::Vector3d::Zero();
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();  ///< body -> mocap frame (6D, 6DRes)
  Eigen::Vector3d euler_deg = Eigen::Vector3d::Zero();     ///< 6DEuler, 6DEulerRes: as sent
  bool has_rotation = false;               ///< true for 6D/6DRes (a matrix), false for Euler
  double residual_mm = -1.0;               ///< 6DRes/6DEulerRes; -1 when not sent
};

struct DataFrame {
  std::int64_t timestamp_us = 0;
  std::uint32_t frame_number = 0;
  std::uint32_t body_count = 0;            ///< as announced (may exceed kMaxBodies)
  std::array<Body, kMaxBodies> bodies{};   ///< the first min(body_count, kMaxBodies)
  bool has_6d = false;                     ///< a 6D-family component was present
  std::uint32_t skipped_components = 0;    ///< unknown or unused components, skipped by size
  std::uint16_t drop_rate_2d = 0, out_of_sync_rate_2d = 0;
};

/// Parses a whole Data packet (header included). Returns "" or the reason it is malformed.
std::string parse_data(std::span<const std::uint8_t> packet, ByteOrder order, DataFrame& out);

/// The NUL-terminated text of an Error, Command or XML packet (whole packet). Returns nullopt
/// (and the reason) when the payload is not terminated.
std::optional<std::string> text_payload(std::span<const std::uint8_t> packet, std::string* why = nullptr);

// ---- building packets (the client's commands, the simulated server's replies) --------------------

std::vector<std::uint8_t> make_packet(PacketType type, std::span<const std::uint8_t> payload, ByteOrder order);
/// A text packet: the text and its terminating NUL.
std::vector<std::uint8_t> make_text(PacketType type, std::string_view text, ByteOrder order);
std::vector<std::uint8_t> make_event(Event e, ByteOrder order);

/// Writes integers and floats in a byte order (for Data packets and test fixtures).
class Writer {
 public:
  explicit Writer(ByteOrder order) : order_(order) {}
  Writer& u16(std::uint16_t v);
  Writer& u32(std::uint32_t v);
  Writer& i64(std::int64_t v);
  Writer& f32(float v);
  std::vector<std::uint8_t>& bytes() { return b_; }
  std::size_t size() const { return b_.size(); }
  /// Overwrites a u32 already written at `offset` (sizes known only at the end).
  void patch_u32(std::size_t offset, std::uint32_t v);

 private:
  ByteOrder order_;
  std::vector<std::uint8_t> b_;
};

/// One marker of a 3D-family component.
struct Marker {
  bool tracked = false;                    ///< false: sent as NaN (a labelled marker not seen)
  Eigen::Vector3d position_mm = Eigen::Vector3d::Zero();
  std::uint32_t id = 0;                    ///< 3DNoLabels, 3DNoLabelsRes
  double residual_mm = 0.0;                ///< 3DRes, 3DNoLabelsRes
};

/// Builds a Data packet component by component (the simulated server's frames, test fixtures).
class DataPacketBuilder {
 public:
  DataPacketBuilder(std::int64_t timestamp_us, std::uint32_t frame_number, ByteOrder order);
  /// 6D, 6DRes, 6DEuler, 6DEulerRes: the bodies as Body holds them (euler_deg for the Euler ones).
  DataPacketBuilder& add_6d(ComponentType type, std::span<const Body> bodies);
  /// 3D, 3DRes, 3DNoLabels, 3DNoLabelsRes.
  DataPacketBuilder& add_3d(ComponentType type, std::span<const Marker> markers);
  /// Any other component with no device in it: 2D and 2DLin with 0 cameras (count and the two
  /// 2D rates, 16 bytes), the rest with a count of 0 (12 bytes).
  DataPacketBuilder& add_empty(ComponentType type);
  std::vector<std::uint8_t> finish();

 private:
  std::size_t begin(ComponentType type);
  void end(std::size_t at);
  Writer w_;
  std::uint32_t components_ = 0;
};

/// A Data packet with one 6D-family component. The rotation goes out column by column (r11, r21,
/// r31, r12, ...), the convention Qualisys's own clients read; an untracked body is all NaN.
std::vector<std::uint8_t> make_6d_data(std::int64_t timestamp_us, std::uint32_t frame_number,
                                       std::span<const Body> bodies, ComponentType type, ByteOrder order);

}  // namespace hasel::drivers::qtm
