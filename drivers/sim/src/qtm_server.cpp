#include "hasel/drivers/sim/qtm_server.h"

#include <algorithm>
#include <utility>  // before Asio: Boost 1.74 awaitable.hpp uses std::exchange without it (GCC 12)
#include <boost/asio.hpp>
#include <cctype>
#include <chrono>
#include <deque>
#include <cerrno>
#include <cstring>
#include <sstream>
#include <sys/eventfd.h>
#include <unistd.h>

#include "hasel/common/error.h"
#include "hasel/common/thread_name.h"

namespace hasel::drivers::sim {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using udp = asio::ip::udp;
using qtm::ByteOrder;
using qtm::PacketType;

namespace {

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

}  // namespace

std::string QtmServer::parameters_xml(const std::string& body_name, int minor) {
  // Every element the official C++ SDK requires of a Body (qtm-rt-protocol.md, Session step 5).
  std::ostringstream x;
  x << "<QTM_Parameters_Ver_1." << minor << ">\n"
    << "  <The_6D>\n"
    << "    <Bodies>1</Bodies>\n"
    << "    <Body>\n"
    << "      <Name>" << body_name << "</Name>\n"
    << "      <Enabled>true</Enabled>\n"
    << "      <Color R=\"255\" G=\"0\" B=\"0\"/>\n"
    << "      <MaximumResidual>10</MaximumResidual>\n"
    << "      <MinimumMarkersInBody>3</MinimumMarkersInBody>\n"
    << "      <BoneLengthTolerance>5</BoneLengthTolerance>\n"
    << "      <Filter Preset=\"No filter\"/>\n"
    << "      <Points>\n"
    << "        <Point X=\"0\" Y=\"0\" Z=\"10\" Virtual=\"0\" PhysicalId=\"0\" Name=\"m1\"/>\n"
    << "        <Point X=\"10\" Y=\"0\" Z=\"0\" Virtual=\"0\" PhysicalId=\"0\" Name=\"m2\"/>\n"
    << "        <Point X=\"0\" Y=\"10\" Z=\"0\" Virtual=\"0\" PhysicalId=\"0\" Name=\"m3\"/>\n"
    << "      </Points>\n"
    << "      <Data_origin X=\"0\" Y=\"0\" Z=\"0\" Relative_body=\"0\">0</Data_origin>\n"
    << "      <Data_orientation R11=\"1\" R12=\"0\" R13=\"0\" R21=\"0\" R22=\"1\" R23=\"0\" R31=\"0\" R32=\"0\" R33=\"1\" "
       "Relative_body=\"0\">0</Data_orientation>\n"
    << "    </Body>\n"
    << "  </The_6D>\n"
    << "</QTM_Parameters_Ver_1." << minor << ">\n";
  return x.str();
}

struct QtmServer::Impl {
  struct Session : std::enable_shared_from_this<Session> {
    Session(Impl& owner, tcp::socket s, ByteOrder byte_order)
        : impl(owner), sock(std::move(s)), order(byte_order), framer(byte_order), timer(sock.get_executor()),
          udp_sock(sock.get_executor()) {}
    Impl& impl;
    tcp::socket sock;
    ByteOrder order;
    qtm::Framer framer;
    asio::steady_timer timer;
    udp::socket udp_sock;
    std::optional<udp::endpoint> udp_to;
    std::array<std::uint8_t, 4096> rbuf{};
    std::deque<std::vector<std::uint8_t>> wq;
    bool writing = false, streaming = false, closed = false;
    int minor = 0;
    std::uint32_t frame_number = 0;
    std::uint64_t frames = 0;
    std::chrono::nanoseconds period{};
    std::uint32_t divisor = 1;  // camera mode
    qtm::Body last{};
    std::int64_t last_ts_us = 0;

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
      boost::system::error_code ec;
      timer.cancel();
      sock.shutdown(tcp::socket::shutdown_both, ec);
      sock.close(ec);
      udp_sock.close(ec);
    }
    void send(std::vector<std::uint8_t> p) {
      if (closed) return;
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
        return;
      }
      writing = true;
      auto self = shared_from_this();
      asio::async_write(sock, asio::buffer(wq.front()), [self](boost::system::error_code ec, std::size_t) {
        if (ec) return self->close();
        self->wq.pop_front();
        self->write_next();
      });
    }
    void read() {
      auto self = shared_from_this();
      sock.async_read_some(asio::buffer(rbuf), [self](boost::system::error_code ec, std::size_t n) {
        if (ec) return self->close();
        self->framer.feed(std::span<const std::uint8_t>(self->rbuf.data(), n));
        std::vector<std::uint8_t> p;
        std::string err;
        while (self->framer.next(p, err)) self->handle(p);
        if (!err.empty()) {
          self->send(qtm::make_text(PacketType::kError, "Protocol error: " + err, self->order));
          return self->close();
        }
        self->read();
      });
    }
    void maybe_event() {
      if (impl.self.faults_.interleave_events.load()) send(qtm::make_event(qtm::Event::kCameraSettingsChanged, order));
    }
    void handle(const std::vector<std::uint8_t>& p) {
      qtm::Header h;
      qtm::parse_header(std::span<const std::uint8_t, 8>(p.data(), 8), order, h);
      if (h.type != PacketType::kCommand) return;
      const auto text = qtm::text_payload(p);
      if (!text) return send(qtm::make_text(PacketType::kError, "Parse Error", order));
      const auto w = words(lower(*text));
      maybe_event();
      if (w.size() == 2 && w[0] == "version") {
        int maj = 0, min = 0;
        if (std::sscanf(w[1].c_str(), "%d.%d", &maj, &min) == 2 && maj == 1 && min >= 23 &&
            min <= impl.self.cfg_.max_version_minor) {
          minor = min;
          return send(qtm::make_text(PacketType::kCommand, "Version set to 1." + std::to_string(min), order));
        }
        return send(qtm::make_text(PacketType::kError, "Version NOT supported", order));
      }
      if (w.size() == 1 && w[0] == "getstate") return send(qtm::make_event(qtm::Event::kCaptureStarted, order));
      if (w.size() == 1 && w[0] == "qtmversion")
        return send(qtm::make_text(PacketType::kCommand, "QTM Version is 2.3 (build 464)", order));
      if (w.size() == 2 && w[0] == "getparameters" && w[1] == "6d")
        return send(qtm::make_text(PacketType::kXml, parameters_xml(impl.self.cfg_.body_name, minor ? minor : 23), order));
      if (w.size() == 2 && w[0] == "getcurrentframe" && w[1] == "6d") return send(frame());
      if (w.size() == 2 && w[0] == "streamframes" && w[1] == "stop") {
        streaming = false;
        timer.cancel();
        return;
      }
      if (w.size() >= 3 && w[0] == "streamframes" && w.back() == "6d") return stream(w);
      send(qtm::make_text(PacketType::kError, "Parse Error", order));
    }
    void stream(const std::vector<std::string>& w) {
      double hz = impl.self.cfg_.rate_Hz;
      const std::string& rate = w[1];
      if (rate.rfind("frequency:", 0) == 0) hz = std::atof(rate.c_str() + 10);
      else if (rate.rfind("frequencydivisor:", 0) == 0) hz = impl.self.cfg_.rate_Hz / std::max(1, std::atoi(rate.c_str() + 17));
      else if (rate != "allframes") return send(qtm::make_text(PacketType::kError, "Parse Error", order));
      if (!(hz > 0.0 && hz <= 10000.0)) return send(qtm::make_text(PacketType::kError, "Parse Error", order));
      udp_to.reset();
      if (w.size() == 4 && w[2].rfind("udp:", 0) == 0) {
        // UDP:port or UDP:address:port; without an address, the client's own.
        const std::string spec = w[2].substr(4);
        const auto colon = spec.rfind(':');
        boost::system::error_code ec;
        auto addr = colon == std::string::npos ? sock.remote_endpoint(ec).address() : asio::ip::make_address(spec.substr(0, colon), ec);
        const int port = std::atoi((colon == std::string::npos ? spec : spec.substr(colon + 1)).c_str());
        if (ec || port <= 0 || port > 65535) return send(qtm::make_text(PacketType::kError, "Parse Error", order));
        udp_to = udp::endpoint(addr, static_cast<std::uint16_t>(port));
        if (!udp_sock.is_open()) udp_sock.open(udp_to->protocol(), ec);
      } else if (w.size() != 3) {
        return send(qtm::make_text(PacketType::kError, "Parse Error", order));
      }
      streaming = true;
      if (impl.self.camera_) {
        // The cameras set the pace: every divisor-th of their frames (QTM's FrequencyDivisor).
        divisor = rate == "allframes" ? 1 : std::max<std::uint32_t>(1, static_cast<std::uint32_t>(std::lround(impl.self.cfg_.rate_Hz / hz)));
        return;
      }
      period = std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 / hz));
      timer.expires_after(period);
      tick();
    }
    /// The scripted motion's next frame (GetCurrentFrame, and the timer while streaming).
    std::vector<std::uint8_t> frame() {
      if (impl.self.camera_) return packet(last, last_ts_us);
      if (!impl.self.faults_.freeze.load()) {
        const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - impl.t0).count();
        last = impl.self.pose_(t);
        ++frame_number;
        last_ts_us = std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now() - impl.t0).count();
      }
      return packet(last, last_ts_us);
    }
    std::vector<std::uint8_t> packet(qtm::Body b, std::int64_t ts_us) const {
      if (impl.self.faults_.nan.load()) b.tracked = false;
      return qtm::make_6d_data(ts_us, frame_number, std::span<const qtm::Body>(&b, 1), qtm::ComponentType::k6D, order);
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
    void tick() {
      auto self = shared_from_this();
      timer.async_wait([self](boost::system::error_code ec) {
        if (ec || !self->streaming || self->closed) return;
        if (self->impl.self.faults_.close_now.load()) return self->close();
        self->emit(self->frame());
        self->timer.expires_at(self->timer.expiry() + self->period);
        self->tick();
      });
    }
    /// Camera mode: a new frame from the cameras (the I/O thread, after frame_ready()).
    void camera_frame(const CameraFrame& c) {
      if (closed) return;
      if (!impl.self.faults_.freeze.load()) {  // frozen: the last frame again, same number and pose
        last = c.body;
        frame_number = c.frame_number;
        last_ts_us = c.timestamp_us;
      }
      if (!streaming || c.frame_number % divisor != 0) return;
      if (impl.self.faults_.close_now.load()) return close();
      emit(packet(last, last_ts_us));
    }
  };

  explicit Impl(QtmServer& s) : self(s), le(io), be(io), wake(io) {}
  QtmServer& self;
  asio::io_context io;
  tcp::acceptor le, be;
  asio::posix::stream_descriptor wake;  // camera mode: the eventfd frame_ready() writes
  std::uint64_t wake_count = 0;
  std::uint32_t last_camera_frame = 0;
  bool have_camera_frame = false;
  std::vector<std::weak_ptr<Session>> sessions;  // I/O thread only
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();

  void wait_for_frames() {
    wake.async_read_some(asio::buffer(&wake_count, sizeof wake_count), [this](boost::system::error_code ec, std::size_t) {
      if (ec) return;
      std::erase_if(sessions, [](const auto& w) { return w.expired(); });
      for (CameraFrame c; self.camera_(c);) {
        if (have_camera_frame && c.frame_number == last_camera_frame) continue;
        have_camera_frame = true;
        last_camera_frame = c.frame_number;
        for (auto& w : sessions)
          if (auto s = w.lock()) s->camera_frame(c);
      }
      wait_for_frames();
    });
  }

  void accept(tcp::acceptor& a, ByteOrder order) {
    a.async_accept([this, &a, order](boost::system::error_code ec, tcp::socket s) {
      if (ec) return;
      s.set_option(tcp::no_delay(true), ec);
      auto session = std::make_shared<Session>(*this, std::move(s), order);
      if (self.camera_) sessions.push_back(session);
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
  impl_ = std::make_unique<Impl>(*this);
  auto open = [](tcp::acceptor& a, std::uint16_t port) {
    boost::system::error_code ec;
    const tcp::endpoint ep(asio::ip::make_address("127.0.0.1"), port);
    a.open(ep.protocol(), ec);
    if (!ec) a.set_option(tcp::acceptor::reuse_address(true), ec);
    if (!ec) a.bind(ep, ec);
    if (!ec) a.listen(asio::socket_base::max_listen_connections, ec);
    if (ec) throw IoError("qtm-sim: cannot listen on 127.0.0.1:" + std::to_string(port) + ": " + ec.message());
    return a.local_endpoint().port();
  };
  if (cfg_.base_port != 0) {
    le_port_ = open(impl_->le, static_cast<std::uint16_t>(cfg_.base_port + 1));
    be_port_ = open(impl_->be, static_cast<std::uint16_t>(cfg_.base_port + 2));
  } else {
    le_port_ = open(impl_->le, 0);
    be_port_ = open(impl_->be, 0);
  }
  impl_->accept(impl_->le, ByteOrder::kLittle);
  impl_->accept(impl_->be, ByteOrder::kBig);
  if (camera_) {
    const int fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    if (fd < 0) throw IoError(std::string("qtm-sim: eventfd: ") + std::strerror(errno));
    impl_->wake.assign(fd);  // the descriptor closes with it
    impl_->wait_for_frames();
    wake_fd_.store(fd, std::memory_order_release);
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
