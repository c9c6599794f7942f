// shoulder-web's pieces that need no browser: the feed's encoding, the metrics text, and the
// console protocol's refusals before anything reaches shoulderd. The browser tests are
// tests/web (ctest -L web).
#include <gtest/gtest.h>

#include <algorithm>
#include <boost/asio/thread_pool.hpp>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <thread>

#include "console_session.h"
#include "metrics.h"
#include "server.h"
#include "tick_batch.h"
#include "hasel/common/tick_schema.h"

namespace pb = hasel::shoulder::v1;
using nlohmann::json;

namespace {

pb::RigState tick(std::uint64_t seq, double kv2) {
  pb::RigState s;
  s.set_sequence(seq);
  s.set_t_s(0.005 * static_cast<double>(seq));
  s.set_state(pb::SUPERVISOR_STATE_RUNNING);
  s.mutable_reference()->set_x_mm(1.5);
  s.mutable_mocap()->set_y_mm(-2.25);
  s.set_mocap_valid(true);
  for (int c = 0; c < 4; ++c) s.add_commanded_kv(c == 2 ? kv2 : 0.0);
  for (int c = 0; c < 4; ++c) s.add_sensing_v(0.1 * c);
  s.set_latched_fault("none");
  s.set_overruns(3);
  return s;
}

}  // namespace

TEST(TickBatch, EveryTickInOrderAsColumnsTheSameBytesForEveryReader) {
  hasel::web::TickBatch b;
  b.add(tick(5, 1.25));
  b.add(tick(6, std::nan("")));
  b.add(tick(7, 5.5));
  ASSERT_EQ(b.size(), 3u);
  const json j = json::parse(b.take(42, 77));
  EXPECT_EQ(b.size(), 0u) << "take() empties the batch";
  EXPECT_EQ(j["type"], "ticks");
  EXPECT_EQ(j["sequence"], json({5, 6, 7}));
  EXPECT_EQ(j["state"], json({"running", "running", "running"}));
  EXPECT_DOUBLE_EQ(j["reference_x_mm"][1].get<double>(), 1.5);
  EXPECT_DOUBLE_EQ(j["mocap_y_mm"][2].get<double>(), -2.25);
  EXPECT_EQ(j["mocap_valid"], json({1, 1, 1}));
  EXPECT_DOUBLE_EQ(j["commanded_theta1_kV"][0].get<double>(), 1.25);
  EXPECT_TRUE(j["commanded_theta1_kV"][1].is_null()) << "a non-finite value is null, never invalid JSON";
  EXPECT_DOUBLE_EQ(j["commanded_theta1_kV"][2].get<double>(), 5.5);
  EXPECT_NEAR(j["sensing_theta2_V"][0].get<double>(), 0.3, 1e-9);
  EXPECT_EQ(j["overruns"], json({3, 3, 3}));
  EXPECT_EQ(j["encoded_steady_ns"], 42);
  EXPECT_EQ(j["encoded_unix_ns"], 77);
  // The next batch starts empty.
  b.add(tick(8, 0));
  EXPECT_EQ(json::parse(b.take(0))["sequence"], json({8}));
}

TEST(TickBatch, AFaultCodeIsEscaped) {
  hasel::web::TickBatch b;
  auto s = tick(1, 0);
  s.set_latched_fault("we\"ird\\code\n");
  b.add(s);
  const json j = json::parse(b.take(0));  // throws on invalid JSON
  EXPECT_EQ(j["latched_fault"], json({"we\"ird\\code "}));
}

TEST(TickBatch, TheColumnsAreDataMdsSchema) {
  // Regression (issue 15): the feed named commanded kV "commanded_kV" (four nested arrays) and the
  // state by number, where state.csv and `shoulderctl --json` had other names. Now every column of
  // common/tick_schema.h, in its order, plus the live published_steady_ns and the batch's stamps.
  hasel::web::TickBatch b;
  b.add(tick(1, 0));
  const json j = json::parse(b.take(1, 2));
  std::vector<std::string> keys;
  for (auto it = j.begin(); it != j.end(); ++it) keys.push_back(it.key());
  auto want = hasel::tick_schema::core_columns();
  want.insert(want.begin(), "type");
  for (const char* k : {"published_steady_ns", "encoded_steady_ns", "encoded_unix_ns"}) want.emplace_back(k);
  std::sort(keys.begin(), keys.end());  // nlohmann::json keeps keys sorted
  std::sort(want.begin(), want.end());
  EXPECT_EQ(keys, want);
  for (const auto& c : hasel::tick_schema::core_columns())
    EXPECT_TRUE(j[c].is_array() && j[c].size() == 1u) << c << ": one value per tick";
}

TEST(Metrics, EveryLineIsPrometheusTextAndLabelsAreEscaped) {
  pb::RigInfo info;
  info.set_loop_rate_hz(200);
  info.set_lease_holder("ali\"ce (operator)");
  info.mutable_realtime()->set_late_ticks(7);
  info.mutable_realtime()->set_wake_jitter_p99_s(0.00012);
  info.mutable_mocap()->set_source("qtm");
  info.mutable_mocap()->set_connected(false);
  info.mutable_mocap()->set_gaps(9);
  hasel::web::Feed::Stats f;
  f.faults = {{"deadman", 2}, {"estop", 1}};
  f.state = 6;
  f.latched_fault = "deadman";
  const std::string text = hasel::web::metrics_text(info, f, 3);
  const std::regex sample(R"(^[a-z_][a-z0-9_]*(\{[a-z_]+="([^"\\]|\\.)*"\})? -?[0-9.e+-]+$)");
  std::istringstream in(text);
  std::string line;
  int samples = 0;
  while (std::getline(in, line)) {
    if (line.rfind("# HELP ", 0) == 0 || line.rfind("# TYPE ", 0) == 0) continue;
    EXPECT_TRUE(std::regex_match(line, sample)) << "not a Prometheus sample: " << line;
    ++samples;
  }
  EXPECT_GT(samples, 20);
  EXPECT_NE(text.find("hasel_up 1\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_web_viewers 3\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_loop_rate_hz 200\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_loop_overruns_total 7\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_faults_total{code=\"deadman\"} 2\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_supervisor_state{state=\"fault\"} 1\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_mocap_connected{source=\"qtm\"} 0\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_mocap_gaps_total{source=\"qtm\"} 9\n"), std::string::npos);
  EXPECT_NE(text.find("hasel_lease_held{holder=\"ali\\\"ce (operator)\"} 1\n"), std::string::npos);
}

TEST(Metrics, ARefusedScrapeGetsNothingButUp0AndWhy) {
  const std::string text = hasel::web::metrics_refused(grpc::Status(grpc::UNAUTHENTICATED, "authorization: missing"));
  EXPECT_EQ(text.rfind("# GetInfo: UNAUTHENTICATED: authorization: missing\n", 0), 0u) << text;
  EXPECT_NE(text.find("hasel_up 0\n"), std::string::npos);
  std::istringstream in(text);
  std::string line;
  int samples = 0;
  while (std::getline(in, line))
    if (line.rfind("#", 0) != 0) ++samples;
  EXPECT_EQ(samples, 1) << text;
}

namespace {

// A tab that records what the gateway sends it.
class RecordingPeer : public hasel::web::Peer {
 public:
  void send(hasel::web::Text t, bool) override {
    std::lock_guard lk(m);
    got.push_back(json::parse(*t));
    cv.notify_all();
  }
  void close(const std::string&) override {}
  json wait_next() {
    std::unique_lock lk(m);
    // A bound, not a timing assertion: the refusals come back without a round trip.
    EXPECT_TRUE(cv.wait_for(lk, std::chrono::seconds(10), [&] { return !got.empty(); })) << "no reply";
    if (got.empty()) return json();
    json j = got.front();
    got.erase(got.begin());
    return j;
  }
  std::mutex m;
  std::condition_variable cv;
  std::vector<json> got;
};

struct Gateway {
  // No shoulderd on this port: everything tested here is refused before a call is made.
  hasel::web::Upstream up{hasel::web::UpstreamOptions{"127.0.0.1:1", "", "", ""}};
  hasel::web::Hub hub;
  hasel::web::Feed feed{up, hub, "", std::chrono::milliseconds(25)};
  boost::asio::thread_pool calls{1}, estop{1};
  hasel::web::Services services{up, hub, feed, calls, estop};
};

}  // namespace

TEST(ConsoleSession, BadMessagesAreRefusedNamingWhatIsWrong) {
  Gateway g;
  auto peer = std::make_shared<RecordingPeer>();
  auto s = std::make_shared<hasel::web::ConsoleSession>(g.services, peer);
  s->on_text("{not json");
  auto r = peer->wait_next();
  EXPECT_EQ(r["code"], "INVALID_ARGUMENT");
  EXPECT_NE(r["message"].get<std::string>().find("not JSON"), std::string::npos) << r;
  s->on_text(R"({"id": 3})");
  r = peer->wait_next();
  EXPECT_NE(r["message"].get<std::string>().find("\"type\""), std::string::npos) << r;
  s->on_text(R"({"type": "call", "id": 4, "method": "Arm", "request": {}})");
  r = peer->wait_next();
  EXPECT_EQ(r["id"], 4);
  EXPECT_EQ(r["code"], "UNAUTHENTICATED") << "a call before hello is refused: " << r;
  s->on_text(R"({"type": "call", "method": "GetInfo", "method": "Arm"})");
  r = peer->wait_next();
  EXPECT_NE(r["message"].get<std::string>().find("key \"method\" is given twice"), std::string::npos)
      << "a duplicate key is refused, not 'the last one wins': " << r;
  for (const char* bad : {R"({"type": "call", "id": "x"})", R"({"type": "call", "id": 1.5})", R"({"type": "call", "id": -2})"}) {
    s->on_text(bad);
    r = peer->wait_next();
    EXPECT_NE(r["message"].get<std::string>().find("must be a non-negative integer"), std::string::npos) << bad << " -> " << r;
  }
  s->on_binary();
  r = peer->wait_next();
  EXPECT_NE(r["message"].get<std::string>().find("binary frames are not accepted"), std::string::npos) << r;
  s->on_text(R"({"type": "hello", "token": 7})");
  r = peer->wait_next();
  EXPECT_NE(r["message"].get<std::string>().find("token must be a string"), std::string::npos) << r;
  s->on_close();
}

TEST(HostAllowed, OnlyThisConsolesNamesAndPort) {
  hasel::web::ServerConfig c;
  c.allowed_hosts = {"localhost", "127.0.0.1", "::1", "rig-pc.lab"};
  c.port = 8080;
  for (const char* ok : {"localhost:8080", "127.0.0.1:8080", "[::1]:8080", "RIG-PC.lab:8080", "LocalHost:8080"})
    EXPECT_TRUE(hasel::web::host_allowed(c, ok)) << ok;
  // A DNS-rebinding page carries its own name; another port is another server.
  for (const char* bad : {"evil.example:8080", "localhost:8081", "localhost", "127.0.0.1:80", "[::1]", "", ":8080",
                          "localhost:8080x", "localhost:99999999999", "[::1:8080", "127.0.0.1.evil.example:8080"})
    EXPECT_FALSE(hasel::web::host_allowed(c, bad)) << bad;
  c.port = 80;
  EXPECT_TRUE(hasel::web::host_allowed(c, "localhost")) << "no port: the scheme's";
}

TEST(Upstream, OnlyTheConsolesMethodsAndKnownFieldsAreSent) {
  hasel::web::Upstream up(hasel::web::UpstreamOptions{"127.0.0.1:1", "", "", ""});
  auto r = up.call("InjectFault", "", "{}");
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.code, "INVALID_ARGUMENT");
  EXPECT_NE(r.message.find("\"InjectFault\" is not one the console may call"), std::string::npos) << r.message;
  r = up.call("Arm", "", R"({"lease": "x"})");
  EXPECT_EQ(r.code, "INVALID_ARGUMENT");
  EXPECT_NE(r.message.find("lease"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("the gateway sent nothing"), std::string::npos) << r.message;
}
