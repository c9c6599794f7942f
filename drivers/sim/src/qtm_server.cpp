#include "hasel/drivers/sim/qtm_server.h"

#include <algorithm>
#include <utility>  // before Asio: Boost 1.74 awaitable.hpp uses std::exchange without it (GCC 12)
#include <boost/asio.hpp>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <numbers>
#include <optional>
#include <sstream>
#include <sys/eventfd.h>
#include <unistd.h>

#include "hasel/common/error.h"
#include "hasel/common/thread_name.h"
#include "qtm_body.h"

namespace hasel::drivers::sim {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using udp = asio::ip::udp;
using qtm::ByteOrder;
using qtm::ComponentType;
using qtm::PacketType;

namespace {

/// The oldest protocol spoken: the Data packet layout of qtm-rt-protocol.md holds from 1.8 on.
constexpr int kMinVersionMinor = 8;
/// What the simulated system reports as a tracked body's and marker's residual.
constexpr double kResidual_mm = 0.5;

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::vector<std::string> words(const std::string& s) {
  std::istringstream is(s);
  std::vector<std::string> w;
  for (std::string x; is >> x;) w.push_back(x);
  return w;
}

/// A whole unsigned number, nothing after it.
bool parse_uint(std::string_view s, std::uint32_t& v) {
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

/// QTM's default Euler convention, as the General settings announce it (EulerAngles First="Roll"
/// Second="Pitch" Third="Yaw"): R = Rx(roll) Ry(pitch) Rz(yaw), rotated axes, in degrees. The
/// protocol text does not define the angles beyond their names; this is the convention QTM's
/// manual calls "Qualisys standard", and docs/MOCAP.md says so.
Eigen::Vector3d euler_deg(const Eigen::Matrix3d& R) {
  const double s = std::clamp(R(0, 2), -1.0, 1.0);
  const double pitch = std::asin(s);
  double roll = 0.0, yaw = 0.0;
  if (std::abs(s) < 1.0 - 1e-9) {
    roll = std::atan2(-R(1, 2), R(2, 2));
    yaw = std::atan2(-R(0, 1), R(0, 0));
  } else {  // gimbal lock: all of the remaining rotation in roll
    roll = std::atan2(R(2, 1), R(1, 1));
  }
  return Eigen::Vector3d(roll, pitch, yaw) * (180.0 / std::numbers::pi);
}

}  // namespace

struct QtmServer::Impl {
  struct Session : std::enable_shared_from_this<Session> {
    Session(Impl& owner, tcp::socket s, ByteOrder byte_order)
        : impl(owner), sock(std::move(s)), order(byte_order), framer(byte_order), udp_sock(sock.get_executor()),
          minor(owner.self.cfg_.max_version_minor) {}
    Impl& impl;
    tcp::socket sock;
    ByteOrder order;
    qtm::Framer framer;
    udp::socket udp_sock;
    std::optional<udp::endpoint> udp_to;
    std::array<std::uint8_t, 4096> rbuf{};
    std::deque<std::vector<std::uint8_t>> wq;
    bool writing = false, streaming = false, closed = false, closing = false;
    int minor;  // until a Version command: the newest version spoken
    std::uint64_t frames = 0;
    std::uint32_t divisor = 1;
    std::vector<ComponentType> components;

    void start() {
      if (impl.self.faults_.error_on_connect.load()) {
        send(qtm::make_text(PacketType::kError, "Too many clients connected", order));
        return;
      }
      send(qtm::make_text(PacketType::kCommand, "QTM RT Interface connected", order));
      read();
    }
    void close() {
      if (closed) return;
      closed = true;
      if (is_master()) impl.master.reset();
      boost::system::error_code ec;
      sock.shutdown(tcp::socket::shutdown_both, ec);
      sock.close(ec);
      udp_sock.close(ec);
    }
    /// Closes once what is queued has been written (an Error before a protocol reset).
    void close_after_flush() {
      closing = true;
      if (!writing) close();
    }
    void send(std::vector<std::uint8_t> p) {
      if (closed || closing) return;
      if (impl.self.faults_.split_bytes.load()) {
        for (auto b : p) wq.push_back({b});
      } else {
        wq.push_back(std::move(p));
      }
      if (!writing) write_next();
    }
    void write_next() {
      if (wq.empty() || closed) {
        writing = false;
        if (closing) close();
        return;
      }
      writing = true;
      auto keep = shared_from_this();  // not `self`: Impl's member of that name is the server
      asio::async_write(sock, asio::buffer(wq.front()), [keep](boost::system::error_code ec, std::size_t) {
        if (ec) return keep->close();
        keep->wq.pop_front();
        keep->write_next();
      });
    }
    void read() {
      auto keep = shared_from_this();
      sock.async_read_some(asio::buffer(rbuf), [keep](boost::system::error_code ec, std::size_t n) {
        if (ec) return keep->close();
        keep->framer.feed(std::span<const std::uint8_t>(keep->rbuf.data(), n));
        std::vector<std::uint8_t> p;
        std::string err;
        while (!keep->closed && keep->framer.next(p, err)) keep->handle(p);
        if (!err.empty()) {
          keep->send(qtm::make_text(PacketType::kError, "Protocol error: " + err, keep->order));
          return keep->close_after_flush();
        }
        if (!keep->closed) keep->read();
      });
    }
    void reply(std::string_view text) { send(qtm::make_text(PacketType::kCommand, text, order)); }
    void error(std::string_view text) { send(qtm::make_text(PacketType::kError, text, order)); }
    void maybe_event() {
      if (impl.self.faults_.interleave_events.load()) send(qtm::make_event(qtm::Event::kCameraSettingsChanged, order));
    }
    bool is_master() const { return impl.master.lock().get() == this; }
    /// The commands that change QTM need the connection to be master (TakeControl).
    bool need_master() {
      if (is_master()) return true;
      error("You must be master to issue this command");
      return false;
    }

    void handle(const std::vector<std::uint8_t>& p) {
      qtm::Header h;
      qtm::parse_header(std::span<const std::uint8_t, 8>(p.data(), 8), order, h);
      maybe_event();
      if (h.type == PacketType::kXml) {
        // Setting parameters (the SDK's SendXML, Set*Settings). A real QTM answers "Setting
        // parameters succeeded" or an Error; qtm-sim's settings are fixed by its flags, so it
        // says so, and never leaves the client waiting.
        if (!need_master()) return;
        if (!qtm::text_payload(p)) return error("Setting parameters failed: the XML is not NUL-terminated");
        return error("Setting parameters failed: qtm-sim's parameters are fixed (its command line sets them)");
      }
      if (h.type != PacketType::kCommand) return error("Parse Error");
      std::string why;
      const auto text = qtm::text_payload(p, &why);
      if (!text) return error("Parse Error");
      command(words(lower(*text)));
    }

    void command(const std::vector<std::string>& w) {
      if (w.empty()) return error("Parse Error");
      const std::string& c = w[0];
      const auto& cfg = impl.self.cfg_;
      if (c == "version") {
        if (w.size() == 1) return reply("Version is 1." + std::to_string(minor));
        int maj = 0, min = 0;
        char tail = 0;
        if (w.size() == 2 && std::sscanf(w[1].c_str(), "%d.%d%c", &maj, &min, &tail) == 2 && maj == 1 &&
            min >= kMinVersionMinor && min <= cfg.max_version_minor) {
          minor = min;
          return reply("Version set to 1." + std::to_string(min));
        }
        return error("Version NOT supported");
      }
      if (c == "qtmversion" && w.size() == 1) return reply("QTM Version is 2.3 (build 464)");
      if (c == "byteorder" && w.size() == 1)
        return reply(order == ByteOrder::kBig ? "Byte order is big endian" : "Byte order is little endian");
      if (c == "byteorder")  // protocol 1.0's way to choose; from 1.1 on the port fixes it
        return error("Byte order is fixed by the port: base+1 little-endian, base+2 big-endian");
      if ((c == "getstate" || c == "getlastevent") && w.size() == 1) return send(qtm::make_event(impl.state, order));
      if (c == "getparameters") {
        std::string xml, err;
        if (!parameters_xml(std::vector<std::string>(w.begin() + 1, w.end()), cfg.body_name, minor, cfg.rate_Hz, xml, err))
          return error(err);
        return send(qtm::make_text(PacketType::kXml, xml, order));
      }
      if (c == "getcurrentframe") {
        std::vector<ComponentType> comps;
        if (!parse_components(w, 1, comps)) return error("Parse Error");
        if (!impl.have_frame) return send(qtm::make_packet(PacketType::kNoMoreData, {}, order));
        return send(impl.packet(impl.latest, comps, order));
      }
      if (c == "streamframes") return stream(w);
      if (c == "takecontrol") {
        // The SDK's replies; qtm-sim allows client control and has no password set, so any
        // password (or none) is accepted, as QTM does when its RT output password is empty.
        if (is_master()) return reply("You are already master");
        if (!impl.master.expired()) return error("Another client is already master");
        impl.master = weak_from_this();
        return reply("You are now master");
      }
      if (c == "releasecontrol") {
        if (!is_master()) return reply("You are already a regular client");
        impl.master.reset();
        return reply("You are now a regular client");
      }
      if (c == "checklicense") {
        // qtm-sim has no licences to check a plug-in's code against: every code passes.
        if (w.size() < 2) return error("Parse Error");
        return reply("License pass");
      }
      if (c == "setqtmevent" || c == "event") {
        if (w.size() < 2) return error("Parse Error");
        return reply("Event set");
      }
      if (c == "new") {
        if (!need_master()) return;
        return reply("Already connected");  // the live system is running already
      }
      if (c == "start") {
        if (!need_master()) return;
        if (w.size() == 2 && w[1] == "rtfromfile")
          return error("RT from file is not possible: qtm-sim has no file open, it streams a live system");
        if (w.size() != 1) return error("Parse Error");
        if (impl.state == qtm::Event::kCaptureStarted) return error("Measurement is already running");
        reply("Starting measurement");
        return impl.broadcast_event(qtm::Event::kCaptureStarted);
      }
      if (c == "stop") {
        if (!need_master()) return;
        if (impl.state != qtm::Event::kCaptureStarted) return error("No measurement is running");
        reply("Stopping measurement");
        return impl.broadcast_event(qtm::Event::kCaptureStopped);
      }
      static const char* const kUnmodelled[] = {"close", "load", "save", "loadproject", "getcapture", "getcapturec3d",
                                                "getcaptureqtm", "trig", "calibrate", "reprocess", "led", "quit"};
      for (const char* u : kUnmodelled)
        if (c == u)
          return error("Command not supported by qtm-sim: " + c +
                       " (it has no files, project, trigger input, calibration or LEDs; docs/MOCAP.md)");
      error("Parse Error");
    }

    /// Component names from w[from] on (case-insensitive; "UDP..." skipped). False when none is
    /// given or one is unknown.
    static bool parse_components(const std::vector<std::string>& w, std::size_t from, std::vector<ComponentType>& out) {
      out.clear();
      for (std::size_t i = from; i < w.size(); ++i) {
        const auto t = qtm::component_from_name(w[i]);
        if (!t) return false;
        if (std::find(out.begin(), out.end(), *t) == out.end()) out.push_back(*t);
      }
      return !out.empty();
    }

    void stream(const std::vector<std::string>& w) {
      const double cam_Hz = impl.self.cfg_.rate_Hz;
      if (w.size() == 2 && w[1] == "stop") {
        streaming = false;
        return;  // no reply (qtm-rt-protocol.md, Session step 6)
      }
      if (w.size() < 3) return error("Parse Error");
      // Every rate is a divisor of the camera clock, so the frame numbers step by it, on every
      // connection alike, and no request gets more distinct frames than the cameras make.
      std::uint32_t div = 0, n = 0;
      const std::string& rate = w[1];
      if (rate == "allframes") {
        div = 1;
      } else if (rate.rfind("frequencydivisor:", 0) == 0 && parse_uint(std::string_view(rate).substr(17), n) && n > 0) {
        div = n;
      } else if (rate.rfind("frequency:", 0) == 0) {
        char* end = nullptr;
        const double hz = std::strtod(rate.c_str() + 10, &end);
        if (end == rate.c_str() + 10 || *end != '\0' || !(hz > 0.0) || !std::isfinite(hz)) return error("Parse Error");
        const double ratio = cam_Hz / hz;  // at most 1e6: a frame every ~2 h at 150 Hz
        if (!(ratio <= 1e6)) return error("Parse Error");
        div = static_cast<std::uint32_t>(std::max(1L, std::lround(ratio)));
      } else {
        return error("Parse Error");
      }
      std::size_t first = 2;
      std::optional<udp::endpoint> to;
      if (w[2].rfind("udp", 0) == 0) {
        // UDP:port or UDP:address:port; without an address, the client's own.
        if (w[2].size() < 5 || w[2][3] != ':') return error("Parse Error");
        const std::string spec = w[2].substr(4);
        const auto colon = spec.rfind(':');
        boost::system::error_code ec;
        auto addr = colon == std::string::npos ? sock.remote_endpoint(ec).address() : asio::ip::make_address(spec.substr(0, colon), ec);
        std::uint32_t port = 0;
        if (ec || !parse_uint(colon == std::string::npos ? spec : spec.substr(colon + 1), port) || port == 0 || port > 65535)
          return error("Parse Error");
        to = udp::endpoint(addr, static_cast<std::uint16_t>(port));
        first = 3;
      }
      std::vector<ComponentType> comps;
      if (!parse_components(w, first, comps)) return error("Parse Error");
      if (to && !udp_sock.is_open()) {
        boost::system::error_code ec;
        udp_sock.open(to->protocol(), ec);
        if (ec) return error("Parse Error");
      }
      udp_to = to;
      components = std::move(comps);
      divisor = div;
      streaming = true;  // no reply on success: the Data packets begin
    }

    /// One streamed frame, through the fault switches.
    void emit(std::vector<std::uint8_t> p) {
      auto& f = impl.self.faults_;
      ++frames;
      const int drop = f.drop_every_n.load();
      if (drop > 0 && frames % static_cast<std::uint64_t>(drop) == 0) return;
      if (f.interleave_events.load() && frames % 10 == 0) send(qtm::make_event(qtm::Event::kTrigger, order));
      if (udp_to) {
        boost::system::error_code uec;
        udp_sock.send_to(asio::buffer(p), *udp_to, 0, uec);
      } else {
        send(std::move(p));
      }
      impl.self.frames_sent_.fetch_add(1);
    }
    /// The camera clock ticked: frame number `pace` was taken, and its number decides whether this
    /// stream's divisor sends it. What is sent is impl.latest: that frame, or the frozen one.
    void on_camera_frame(std::uint32_t pace) {
      if (closed || !streaming || pace % divisor != 0) return;
      if (impl.self.faults_.close_now.load()) return close();
      emit(impl.packet(impl.latest, components, order));
    }
  };

  explicit Impl(QtmServer& s) : self(s), le(io), be(io), wake(io), camera_timer(io) {}
  QtmServer& self;
  asio::io_context io;
  tcp::acceptor le, be;
  asio::posix::stream_descriptor wake;  // camera mode: the eventfd frame_ready() writes
  asio::steady_timer camera_timer;      // scripted mode: the camera clock
  std::uint64_t wake_count = 0;
  std::vector<std::weak_ptr<Session>> sessions;  // I/O thread only, as is everything below
  std::weak_ptr<Session> master;  // the connection in control (TakeControl), if any
  qtm::Event state = qtm::Event::kConnected;  // a live system, connected to its cameras
  CameraFrame latest;                          // the newest frame (the frozen one under freeze)
  bool have_frame = false;
  std::uint32_t last_number = 0;               // the newest camera frame's own number
  std::uint32_t camera_count = 0;              // scripted mode: the camera clock's frame number
  std::chrono::steady_clock::time_point t0;

  std::vector<std::uint8_t> packet(const CameraFrame& c, const std::vector<ComponentType>& comps, ByteOrder order) const {
    qtm::Body b = c.body;
    if (self.faults_.nan.load()) b.tracked = false;
    qtm::DataPacketBuilder d(c.timestamp_us, c.frame_number, order);
    for (const auto t : comps) {
      switch (t) {
        case ComponentType::k6D:
        case ComponentType::k6DRes:
        case ComponentType::k6DEuler:
        case ComponentType::k6DEulerRes: {
          qtm::Body x = b;
          x.residual_mm = kResidual_mm;
          if (t == ComponentType::k6DEuler || t == ComponentType::k6DEulerRes) x.euler_deg = euler_deg(b.rotation);
          d.add_6d(t, std::span<const qtm::Body>(&x, 1));
          break;
        }
        case ComponentType::k3D:
        case ComponentType::k3DRes:
        case ComponentType::k3DNoLabels:
        case ComponentType::k3DNoLabelsRes: {
          std::array<qtm::Marker, 3> m{};
          for (int i = 0; i < 3; ++i) {
            m[static_cast<std::size_t>(i)].tracked = b.tracked;
            m[static_cast<std::size_t>(i)].position_mm =
                b.position_mm + b.rotation * Eigen::Vector3d(qtm_body::kPoints_mm[i][0], qtm_body::kPoints_mm[i][1], qtm_body::kPoints_mm[i][2]);
            m[static_cast<std::size_t>(i)].id = static_cast<std::uint32_t>(i + 1);
            m[static_cast<std::size_t>(i)].residual_mm = kResidual_mm;
          }
          // Unlabelled markers are the ones seen: none while the body is lost. Labelled
          // trajectories are always all there, NaN when not seen.
          const bool unlabelled = t == ComponentType::k3DNoLabels || t == ComponentType::k3DNoLabelsRes;
          d.add_3d(t, std::span<const qtm::Marker>(m.data(), unlabelled && !b.tracked ? 0 : m.size()));
          break;
        }
        default: d.add_empty(t); break;  // no cameras' 2D, analog, force, image, gaze, eye tracker, timecode or skeleton
      }
    }
    return d.finish();
  }

  void broadcast_event(qtm::Event e) {
    state = e;
    std::erase_if(sessions, [](const auto& w) { return w.expired(); });
    for (auto& w : sessions)
      if (auto s = w.lock()) s->send(qtm::make_event(e, s->order));
  }

  /// Every connection sees the same camera frame, numbered by the one camera clock.
  void camera_frame(const CameraFrame& c) {
    if (have_frame && c.frame_number == last_number) return;  // not a new frame
    last_number = c.frame_number;
    if (!have_frame || !self.faults_.freeze.load()) latest = c;  // frozen: the last frame again, same number and pose
    have_frame = true;
    std::erase_if(sessions, [](const auto& w) { return w.expired(); });
    for (auto& w : sessions)
      if (auto s = w.lock()) s->on_camera_frame(c.frame_number);
  }

  void wait_for_frames() {
    wake.async_read_some(asio::buffer(&wake_count, sizeof wake_count), [this](boost::system::error_code ec, std::size_t) {
      if (ec) return;
      for (CameraFrame c; self.camera_(c);) camera_frame(c);
      wait_for_frames();
    });
  }

  /// Scripted mode: the camera clock, on absolute deadlines from start().
  void tick_camera() {
    const auto period = std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 / self.cfg_.rate_Hz));
    camera_timer.expires_at(t0 + period * (static_cast<std::int64_t>(camera_count) + 1));
    camera_timer.async_wait([this](boost::system::error_code ec) {
      if (ec) return;
      ++camera_count;
      CameraFrame c;
      c.frame_number = camera_count;
      const double t_s = static_cast<double>(camera_count) / self.cfg_.rate_Hz;
      c.timestamp_us = static_cast<std::int64_t>(std::llround(t_s * 1e6));
      if (self.pose_) c.body = self.pose_(t_s);  // none: the body is never tracked
      camera_frame(c);
      tick_camera();
    });
  }

  void accept(tcp::acceptor& a, ByteOrder order) {
    a.async_accept([this, &a, order](boost::system::error_code ec, tcp::socket s) {
      if (ec) return;
      s.set_option(tcp::no_delay(true), ec);
      auto session = std::make_shared<Session>(*this, std::move(s), order);
      std::erase_if(sessions, [](const auto& w) { return w.expired(); });
      sessions.push_back(session);
      self.connections_.fetch_add(1);
      session->start();
      accept(a, order);
    });
  }
};

QtmServer::QtmServer(const QtmServerConfig& cfg, PoseSource pose) : cfg_(cfg), pose_(std::move(pose)) {}
QtmServer::QtmServer(const QtmServerConfig& cfg, CameraSource camera) : cfg_(cfg), camera_(std::move(camera)) {}

void QtmServer::frame_ready() noexcept {
  const int fd = wake_fd_.load(std::memory_order_acquire);
  if (fd < 0) return;
  const std::uint64_t one = 1;
  // Non-blocking (EFD_NONBLOCK): the counter only saturates after 2^64-2 unread wakes.
  [[maybe_unused]] const auto n = ::write(fd, &one, sizeof one);
}

QtmServer::~QtmServer() { stop(); }

void QtmServer::start() {
  require(cfg_.rate_Hz >= 1.0 && cfg_.rate_Hz <= 10000.0, "qtm-sim rate_Hz", cfg_.rate_Hz, "must be in [1, 10000]");
  require(cfg_.max_version_minor >= kMinVersionMinor && cfg_.max_version_minor <= 28, "qtm-sim max_version_minor",
          cfg_.max_version_minor, "must be in [8, 28]");
  impl_ = std::make_unique<Impl>(*this);
  auto open = [](tcp::acceptor& a, std::uint16_t port, boost::system::error_code& ec) {
    const tcp::endpoint ep(asio::ip::make_address("127.0.0.1"), port);
    a.open(ep.protocol(), ec);
    if (!ec) a.set_option(tcp::acceptor::reuse_address(true), ec);
    if (!ec) a.bind(ep, ec);
    if (!ec) a.listen(asio::socket_base::max_listen_connections, ec);
    if (ec) {
      boost::system::error_code ignored;
      a.close(ignored);
    }
  };
  boost::system::error_code ec;
  if (cfg_.base_port != 0) {
    if (cfg_.base_port > 65533) throw IoError("qtm-sim: base port " + std::to_string(cfg_.base_port) + " leaves no room for base+2");
    for (auto [a, port] : {std::pair{&impl_->le, cfg_.base_port + 1}, std::pair{&impl_->be, cfg_.base_port + 2}}) {
      open(*a, static_cast<std::uint16_t>(port), ec);
      if (ec) throw IoError("qtm-sim: cannot listen on 127.0.0.1:" + std::to_string(port) + ": " + ec.message());
    }
  } else {
    // Free ports that keep QTM's layout: the little-endian one from the kernel, the big-endian one
    // right above it. Another process may hold that one; then try again, a bounded number of times.
    constexpr int kTries = 64;
    for (int i = 0; i < kTries; ++i) {
      open(impl_->le, 0, ec);
      if (ec) throw IoError("qtm-sim: cannot listen on 127.0.0.1: " + ec.message());
      const auto p = impl_->le.local_endpoint().port();
      if (p >= 2 && p < 65535) {
        open(impl_->be, static_cast<std::uint16_t>(p + 1), ec);
        if (!ec) break;
      }
      boost::system::error_code ignored;
      impl_->le.close(ignored);
      if (i == kTries - 1) throw IoError("qtm-sim: found no free pair of ports base+1, base+2 in " + std::to_string(kTries) + " tries");
    }
  }
  le_port_ = impl_->le.local_endpoint().port();
  be_port_ = impl_->be.local_endpoint().port();
  impl_->accept(impl_->le, ByteOrder::kLittle);
  impl_->accept(impl_->be, ByteOrder::kBig);
  if (camera_) {
    const int fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    if (fd < 0) throw IoError(std::string("qtm-sim: eventfd: ") + std::strerror(errno));
    impl_->wake.assign(fd);  // the descriptor closes with it
    impl_->wait_for_frames();
    wake_fd_.store(fd, std::memory_order_release);
  } else {
    impl_->t0 = std::chrono::steady_clock::now();
    impl_->tick_camera();
  }
  thread_ = std::thread([this] {
    name_this_thread("hasel-qtm-serve");
    impl_->io.run();
  });
}

void QtmServer::stop() {
  if (!impl_) return;
  wake_fd_.store(-1, std::memory_order_release);
  impl_->io.stop();
  if (thread_.joinable()) thread_.join();
  // Destroying the io_context frees the handlers and with them every session: the acceptors and
  // sockets close in their destructors.
  impl_.reset();
}

}  // namespace hasel::drivers::sim
