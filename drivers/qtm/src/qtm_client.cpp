#include "hasel/drivers/qtm/qtm_client.h"

#include <tinyxml2.h>

#include <utility>  // before Asio: Boost 1.74 awaitable.hpp uses std::exchange without it (GCC 12)
#include <boost/asio.hpp>
#include <cmath>
#include <optional>

#include "hasel/common/error.h"
#include "hasel/common/thread_name.h"

namespace hasel::drivers::qtm {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using udp = asio::ip::udp;

namespace {
struct ProtocolError : std::runtime_error {
  using std::runtime_error::runtime_error;
};
}  // namespace

/// The I/O thread's session: blocking-style steps built from async operations with deadlines
/// (io_context::run_for), so a silent server can never hang the thread.
struct QtmClient::Impl {
  explicit Impl(QtmClient& c) : self(c), sock(io), usock(io) {}
  QtmClient& self;
  asio::io_context io;
  tcp::socket sock;
  udp::socket usock;
  std::vector<std::uint8_t> buf;
  std::uint32_t last_frame = 0, min_step = 0;
  bool have_frame = false;  // on this connection: a restarted QTM numbers its frames afresh

  /// base+1 is QTM's little-endian port, base+2 its big-endian one (qtm-rt-protocol.md).
  ByteOrder order() const { return self.cfg_.big_endian ? ByteOrder::kBig : ByteOrder::kLittle; }
  int port() const { return self.cfg_.port(); }

  /// Runs the io_context until `done` or the timeout; on a timeout cancels and reports it.
  bool run_until(bool& done, std::chrono::milliseconds timeout) {
    io.restart();
    io.run_for(timeout);
    if (!done) {
      boost::system::error_code ec;
      sock.cancel(ec);
      usock.cancel(ec);
      io.restart();
      io.run();
    }
    return done;
  }

  void connect() {
    boost::system::error_code ec;
    sock.close(ec);
    tcp::resolver res(io);
    const auto eps = res.resolve(self.cfg_.host, std::to_string(port()), ec);
    if (ec) throw ProtocolError("resolve " + self.cfg_.host + ": " + ec.message());
    bool done = false;
    boost::system::error_code cec;
    asio::async_connect(sock, eps, [&](boost::system::error_code e, const tcp::endpoint&) {
      cec = e;
      done = true;
    });
    if (!run_until(done, self.cfg_.reply_timeout) || cec)
      throw ProtocolError("connect " + self.cfg_.host + ":" + std::to_string(port()) + ": " +
                          (cec ? cec.message() : "timed out"));
    sock.set_option(tcp::no_delay(true), ec);
  }

  /// Exactly one packet over TCP (header, then size-8 bytes), within the timeout.
  std::vector<std::uint8_t> read_packet(std::chrono::milliseconds timeout) {
    std::vector<std::uint8_t> p(kHeaderSize);
    bool done = false;
    boost::system::error_code ec;
    asio::async_read(sock, asio::buffer(p), [&](boost::system::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    if (!run_until(done, timeout)) throw ProtocolError("no packet within " + std::to_string(timeout.count()) + " ms");
    if (ec) throw ProtocolError("read: " + ec.message());
    Header h;
    const auto why = parse_header(std::span<const std::uint8_t, kHeaderSize>(p.data(), kHeaderSize), order(), h);
    if (!why.empty()) throw ProtocolError(why);
    p.resize(h.size);
    if (h.size > kHeaderSize) {
      done = false;
      asio::async_read(sock, asio::buffer(p.data() + kHeaderSize, h.size - kHeaderSize),
                       [&](boost::system::error_code e, std::size_t) {
                         ec = e;
                         done = true;
                       });
      if (!run_until(done, timeout)) throw ProtocolError("a packet's body did not arrive in time");
      if (ec) throw ProtocolError("read: " + ec.message());
    }
    return p;
  }

  void send_command(const std::string& text) {
    const auto p = make_text(PacketType::kCommand, text, order());
    bool done = false;
    boost::system::error_code ec;
    asio::async_write(sock, asio::buffer(p), [&](boost::system::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    if (!run_until(done, self.cfg_.reply_timeout) || ec) throw ProtocolError("write '" + text + "' failed");
  }

  /// The reply to a command: events before it are counted and skipped.
  std::vector<std::uint8_t> reply(std::initializer_list<PacketType> want) {
    const auto deadline = std::chrono::steady_clock::now() + self.cfg_.reply_timeout;
    for (;;) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) throw ProtocolError("no reply in time");
      auto p = read_packet(left);
      Header h;
      parse_header(std::span<const std::uint8_t, kHeaderSize>(p.data(), kHeaderSize), order(), h);
      for (auto w : want)
        if (h.type == w) return p;
      if (h.type == PacketType::kEvent) {
        std::lock_guard<std::mutex> l(self.stats_mu_);
        ++self.stats_.events;
        continue;
      }
      if (h.type == PacketType::kError) return p;
      // Anything else (a stray Data packet, NoMoreData) is skipped too.
    }
  }

  static std::string text_of(const std::vector<std::uint8_t>& p) {
    std::string why;
    auto t = text_payload(p, &why);
    if (!t) throw ProtocolError(why);
    return *t;
  }
  PacketType type_of(const std::vector<std::uint8_t>& p) {
    Header h;
    parse_header(std::span<const std::uint8_t, kHeaderSize>(p.data(), kHeaderSize), order(), h);
    return h.type;
  }

  int handshake() {
    const auto welcome = read_packet(self.cfg_.reply_timeout);
    if (type_of(welcome) == PacketType::kError) throw ProtocolError("the server refused: " + text_of(welcome));
    if (text_of(welcome).rfind("QTM RT Interface connected", 0) != 0)
      throw ProtocolError("unexpected welcome '" + text_of(welcome) + "'");
    int minor = 0;
    for (int m = 28; m >= 23; --m) {
      send_command("Version 1." + std::to_string(m));
      const auto r = reply({PacketType::kCommand});
      if (type_of(r) == PacketType::kCommand && text_of(r) == "Version set to 1." + std::to_string(m)) {
        minor = m;
        break;
      }
    }
    if (minor == 0) throw ProtocolError("no protocol version from 1.28 to 1.23 was accepted");
    {
      // Known from here on, even when a later step of the handshake fails (qtm-probe reports it).
      std::lock_guard<std::mutex> l(self.stats_mu_);
      self.stats_.version_minor = minor;
    }
    send_command("GetState");
    (void)reply({PacketType::kEvent});  // the state comes back as an Event
    send_command("QTMVersion");
    const auto v = reply({PacketType::kCommand});
    const std::string qtm_version = type_of(v) == PacketType::kCommand ? text_of(v) : "unknown";
    send_command("GetParameters 6D");
    const auto x = reply({PacketType::kXml});
    if (type_of(x) != PacketType::kXml) throw ProtocolError("GetParameters 6D: " + text_of(x));
    const int index = QtmClient::body_index(text_of(x), self.cfg_.body);
    if (index < 0) throw ProtocolError("no 6D body named '" + self.cfg_.body + "' in QTM's parameters");
    std::lock_guard<std::mutex> l(self.stats_mu_);
    self.stats_.qtm_version = qtm_version;
    self.stats_.body_index = index;
    return index;
  }

  void handle_frame(const std::vector<std::uint8_t>& p, int index) {
    DataFrame f;
    const auto why = parse_data(p, order(), f);
    if (!why.empty()) throw ProtocolError(why);
    std::lock_guard<std::mutex> l(self.stats_mu_);
    // QTM numbers camera frames: at a reduced rate (Frequency, FrequencyDivisor) the numbers step
    // by the divisor. The smallest step seen is the stream's own; a larger one is a gap.
    if (have_frame && f.frame_number <= last_frame) {
      ++self.stats_.regressions;
    } else if (have_frame) {
      const std::uint32_t step = f.frame_number - last_frame;
      if (min_step == 0 || step < min_step) min_step = step;
      if (step > min_step) ++self.stats_.gaps;
    }
    // A frozen or regressing stream is not new data: do not refresh the frame's age.
    const bool fresh = !have_frame || f.frame_number > last_frame;
    have_frame = true;
    last_frame = std::max(last_frame, f.frame_number);
    if (!fresh) return;
    ++self.stats_.frames;
    Plain out{};
    out.frame_number = f.frame_number;
    out.timestamp_ns = self.clock_().count();
    const bool present = f.has_6d && static_cast<std::uint32_t>(index) < f.body_count &&
                         static_cast<std::size_t>(index) < kMaxBodies;
    const Body* b = present ? &f.bodies[static_cast<std::size_t>(index)] : nullptr;
    out.valid = b != nullptr && b->tracked && b->has_rotation;
    if (!out.valid) ++self.stats_.untracked;
    if (out.valid) {
      const Eigen::Matrix3d R = self.cfg_.R_RM * b->rotation;
      const Eigen::Vector3d pos = self.cfg_.R_RM * b->position_mm + self.cfg_.p_RM_mm;
      for (int i = 0; i < 9; ++i) out.R[i] = R(i % 3, i / 3);
      for (int i = 0; i < 3; ++i) out.p[i] = pos(i);
    }
    self.publish(out);
  }

  void stream(int index) {
    std::string cmd = self.cfg_.all_frames
                          ? std::string("StreamFrames AllFrames")
                          : "StreamFrames Frequency:" + std::to_string(static_cast<int>(std::lround(self.cfg_.rate_Hz)));
    if (self.cfg_.udp) {
      boost::system::error_code ec;
      usock.close(ec);
      usock.open(udp::v4());
      usock.bind(udp::endpoint(asio::ip::make_address("0.0.0.0"), self.cfg_.udp_port));
      cmd += " UDP:" + std::to_string(usock.local_endpoint().port());
    }
    send_command(cmd + " 6D");
    {
      std::lock_guard<std::mutex> l(self.stats_mu_);
      ++self.stats_.connects;
    }
    have_frame = false;
    min_step = 0;
    self.connected_ = true;
    // A stream that stays silent this long is a lost link: reconnect.
    const auto silence = std::chrono::milliseconds(std::max<long>(500, static_cast<long>(20000.0 / self.cfg_.rate_Hz)));
    while (self.running_.load()) {
      std::vector<std::uint8_t> p;
      if (self.cfg_.udp) {
        p.resize(65536);
        bool done = false;
        std::size_t n = 0;
        boost::system::error_code ec;
        usock.async_receive(asio::buffer(p), [&](boost::system::error_code e, std::size_t k) {
          ec = e;
          n = k;
          done = true;
        });
        if (!run_until(done, silence)) throw ProtocolError("no UDP frame for " + std::to_string(silence.count()) + " ms");
        if (ec) throw ProtocolError("udp: " + ec.message());
        p.resize(n);
        if (n < kHeaderSize) throw ProtocolError("a UDP datagram shorter than a header");
        Header h;
        const auto why = parse_header(std::span<const std::uint8_t, kHeaderSize>(p.data(), kHeaderSize), order(), h);
        if (!why.empty() || h.size != n) throw ProtocolError(why.empty() ? "a datagram's size field disagrees with its length" : why);
      } else {
        p = read_packet(silence);
      }
      switch (type_of(p)) {
        case PacketType::kData: handle_frame(p, index); break;
        case PacketType::kEvent: {
          std::lock_guard<std::mutex> l(self.stats_mu_);
          ++self.stats_.events;
          break;
        }
        case PacketType::kError: throw ProtocolError("the server: " + text_of(p));
        default: break;  // NoMoreData while no measurement runs, replies: skipped
      }
    }
  }
};

QtmClient::QtmClient(const QtmClientConfig& cfg, std::function<std::chrono::nanoseconds()> clock)
    : cfg_(cfg), clock_(std::move(clock)) {
  if (!clock_) clock_ = [] { return std::chrono::steady_clock::now().time_since_epoch(); };
  require(cfg.rate_Hz > 0.0 && cfg.rate_Hz <= 10000.0, "mocap.rate_Hz", cfg.rate_Hz, "must be in (0, 10000]");
  require(!cfg.body.empty(), "mocap.body", "\"\"", "must name the rigid body in QTM");
}

QtmClient::~QtmClient() { stop(); }

void QtmClient::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] {
    name_this_thread("hasel-qtm");
    auto backoff = cfg_.backoff_min;
    while (running_.load()) {
      impl_ = std::make_unique<Impl>(*this);
      try {
        impl_->connect();
        const int index = impl_->handshake();
        backoff = cfg_.backoff_min;
        impl_->stream(index);
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> l(stats_mu_);
        ++stats_.protocol_errors;
        stats_.last_error = e.what();
      }
      connected_ = false;
      impl_.reset();  // closes the connection: a reset, never a half-read packet
      for (auto waited = std::chrono::milliseconds(0); running_.load() && waited < backoff; waited += std::chrono::milliseconds(10))
        std::this_thread::sleep_for(std::chrono::milliseconds(10));
      backoff = std::min(cfg_.backoff_max, backoff * 2);
    }
  });
}

void QtmClient::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

bool QtmClient::latest(MocapFrame& out) {
  Plain p;
  if (!slot_.read(p)) return false;
  for (int i = 0; i < 9; ++i) out.R_RB(i % 3, i / 3) = p.R[i];
  out.p_RB_mm = Eigen::Vector3d(p.p[0], p.p[1], p.p[2]);
  out.frame_number = p.frame_number;
  out.timestamp = std::chrono::nanoseconds(p.timestamp_ns);
  out.valid = p.valid;
  return true;
}

QtmClientStats QtmClient::stats() const {
  std::lock_guard<std::mutex> l(stats_mu_);
  return stats_;
}

int QtmClient::body_index(const std::string& xml, const std::string& body) {
  tinyxml2::XMLDocument doc;
  if (doc.Parse(xml.c_str(), xml.size()) != tinyxml2::XML_SUCCESS)
    throw InvalidArgument(std::string("GetParameters 6D: the XML does not parse: ") + doc.ErrorStr());
  const auto* root = doc.RootElement();
  const auto* six = root ? root->FirstChildElement("The_6D") : nullptr;
  if (six == nullptr) throw InvalidArgument("GetParameters 6D: no The_6D element");
  int i = 0;
  for (const auto* b = six->FirstChildElement("Body"); b != nullptr; b = b->NextSiblingElement("Body"), ++i) {
    const auto* name = b->FirstChildElement("Name");
    if (name != nullptr && name->GetText() != nullptr && body == name->GetText()) return i;
  }
  return -1;
}

void QtmClient::transform_from_known_pose(const Eigen::Matrix3d& R_mocap, const Eigen::Vector3d& p_mocap,
                                          const Eigen::Matrix3d& R_rig, const Eigen::Vector3d& p_rig,
                                          Eigen::Matrix3d& R_RM, Eigen::Vector3d& p_RM) {
  // R_rig = R_RM R_mocap and p_rig = R_RM p_mocap + p_RM.
  R_RM = R_rig * R_mocap.transpose();
  p_RM = p_rig - R_RM * p_mocap;
}

}  // namespace hasel::drivers::qtm
