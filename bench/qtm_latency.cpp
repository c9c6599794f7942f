// The latency the QTM client adds, over loopback against the simulated QTM server: from the
// server building a frame (its timer firing) to the client's frame being readable through
// latest(), at 150 Hz, over TCP and over UDP. The server writes its steady-clock send time into
// the body's x position (ms within the second, float32: ~0.1 us resolution), so no clock is shared
// but the host's.
//   build/bin/hasel_qtm_latency [seconds=10]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <thread>
#include <vector>

#include "hasel/drivers/qtm/qtm_client.h"
#include "hasel/drivers/sim/qtm_server.h"

namespace {
double now_ms_in_second() {
  const auto ns = std::chrono::steady_clock::now().time_since_epoch().count();
  return static_cast<double>(ns % 1000000000) / 1e6;
}
}  // namespace

int main(int argc, char** argv) {
  using namespace hasel::drivers;
  const double seconds = argc > 1 ? std::atof(argv[1]) : 10.0;
  for (const bool udp : {false, true}) {
    sim::QtmServer server({}, [](double) {
      qtm::Body b;
      b.tracked = true;
      b.position_mm = Eigen::Vector3d(now_ms_in_second(), 0.0, 0.0);
      return b;
    });
    server.start();
    qtm::QtmClientConfig c;
    c.base_port = static_cast<std::uint16_t>(server.little_endian_port() - 1);
    c.udp = udp;
    qtm::QtmClient client(c);
    client.start();
    std::vector<double> lat_us;
    std::uint32_t last = 0;
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds + 1.0);
    while (std::chrono::steady_clock::now() < end) {
      MocapFrame f;
      if (client.latest(f) && f.valid && f.frame_number != last) {
        last = f.frame_number;
        double d = now_ms_in_second() - f.p_RB_mm.x();
        if (d < 0) d += 1000.0;
        lat_us.push_back(d * 1e3);
      }
      std::this_thread::sleep_for(std::chrono::microseconds(20));  // the poll adds <= 20 us
    }
    client.stop();
    server.stop();
    if (lat_us.size() > 150) lat_us.erase(lat_us.begin(), lat_us.begin() + 150);  // the first second: connecting
    std::sort(lat_us.begin(), lat_us.end());
    auto q = [&](double p) { return lat_us.empty() ? 0.0 : lat_us[static_cast<std::size_t>(p * static_cast<double>(lat_us.size() - 1))]; };
    const auto st = client.stats();
    std::printf("%s: %zu frames, latency p50 %.0f us, p99 %.0f us, max %.0f us; gaps %llu, protocol errors %llu\n",
                udp ? "UDP" : "TCP", lat_us.size(), q(0.5), q(0.99), lat_us.empty() ? 0.0 : lat_us.back(),
                static_cast<unsigned long long>(st.gaps), static_cast<unsigned long long>(st.protocol_errors));
  }
  return 0;
}
