// shoulderd under subscriber load, in one process and one run: the real Runtime (simulated rig at
// time scale 1, armed, tracking the lemniscate on self-sensing) and the real gRPC service on
// loopback, with N C++ state subscribers (one connection each) plus one that subscribes and never
// reads. For each N in turn it measures, over `phase_s`:
//   - the loop's wake-up jitter and tick compute time (p50, p99, max) and overruns;
//   - tick-to-client latency (the loop's publish time to the client's receipt, same host clock);
//   - per-client delivery: the fraction of ticks received and the sequence gaps.
//   build/bin/hasel_fanout_bench [--rate-Hz 200] [--phase-s 20] [--subscribers 0,1,32,100] [--json]
// docs/PERFORMANCE.md has the figures and the commands.
#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

#include "hasel/rig/rig_config.h"
#include "hasel/service/grpc_service.h"

namespace pb = hasel::shoulder::v1;

namespace {

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::shared_ptr<grpc::Channel> own_channel(const std::string& target, int i) {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own, like a separate client
  args.SetInt("hasel.bench.client", i);
  return grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
}

struct Client {
  std::unique_ptr<pb::Shoulder::Stub> stub;
  grpc::ClientContext ctx;
  std::thread thread;
  std::atomic<bool> measuring{false};
  std::vector<float> latency_us;
  std::uint64_t received = 0, gaps = 0, first = 0, last = 0, prev = 0;

  /// One received state: its latency and sequence.
  void on_state(const pb::RigState& m) {
    const std::int64_t now = steady_ns();
    if (!measuring.load(std::memory_order_relaxed)) {
      prev = m.sequence();
      return;
    }
    if (received == 0) first = m.sequence();
    if (prev != 0 && m.sequence() != prev + 1) ++gaps;
    prev = last = m.sequence();
    ++received;
    latency_us.push_back(static_cast<float>(static_cast<double>(now - m.published_steady_ns()) * 1e-3));
  }
  /// The blocking API: a thread per client, blocked in Read().
  void run_sync() {
    auto reader = stub->StreamState(&ctx, pb::StreamStateRequest());
    pb::RigState m;
    while (reader->Read(&m)) on_state(m);
    reader->Finish();
  }
};

/// The callback API: no thread of its own; gRPC's threads deliver each state (OnReadDone).
class CallbackReader final : public grpc::ClientReadReactor<pb::RigState> {
 public:
  explicit CallbackReader(Client* c) : c_(c) {
    c_->stub->async()->StreamState(&c_->ctx, &req_, this);
    StartRead(&m_);
    StartCall();
  }
  void OnReadDone(bool ok) override {
    if (!ok) return;
    c_->on_state(m_);
    StartRead(&m_);
  }
  void OnDone(const grpc::Status&) override {
    std::lock_guard<std::mutex> lock(mu_);
    done_ = true;
    cv_.notify_all();
  }
  void wait() {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [this] { return done_; });
  }

 private:
  Client* c_;
  pb::StreamStateRequest req_;
  pb::RigState m_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool done_ = false;
};

double quantile(std::vector<float> v, double p) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<std::size_t>(std::clamp(p, 0.0, 1.0) * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

int main(int argc, char** argv) {
  using namespace hasel;
  CLI::App app{"shoulderd's loop and fan-out under subscriber load"};
  double rate = 200.0, phase_s = 20.0;
  std::string subs_list = "0,1,32,100";
  bool json = false;
  std::string client_api = "sync";
  app.add_option("--rate-Hz", rate, "loop rate (200..1000)");
  app.add_option("--phase-s", phase_s, "measured seconds per subscriber count");
  app.add_option("--subscribers", subs_list, "comma-separated subscriber counts, in order");
  app.add_flag("--json", json, "one JSON object instead of a table");
  app.add_option("--client-api", client_api, "the subscribers' gRPC API: sync (a thread each, blocked in Read) or callback")
      ->check(CLI::IsMember({"sync", "callback"}));
  CLI11_PARSE(app, argc, argv);

  auto rc = rig::load_rig_config(HASEL_SOURCE_DIR "/config/sim-rig.yaml");
  rc.control_rate_Hz = rate;
  service::RuntimeConfig cfg;
  cfg.protocol = experiments::protocol_config_from(rc, rc.sim_seed);
  cfg.motion_limits = rc.motion_limits;
  cfg.deadman_s = 1.0;
  cfg.runs_dir = "/tmp/hasel-fanout-bench";
  service::Runtime rt(cfg);
  for (const auto& w : rt.start()) std::fprintf(stderr, "real-time: %s\n", w.c_str());
  service::ShoulderService svc(rt, service::Authenticator{});
  svc.start_fanout();
  grpc::ServerBuilder b;
  int port = 0;
  b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  b.RegisterService(&svc);
  auto server = b.BuildAndStart();
  const std::string target = "127.0.0.1:" + std::to_string(port);

  // Armed and tracking the whole time: the tick does its full work.
  auto ctl = pb::Shoulder::NewStub(own_channel(target, -1));
  pb::Lease lease;
  {
    grpc::ClientContext c;
    pb::AcquireLeaseRequest r;
    r.set_client_name("bench");
    if (!ctl->AcquireLease(&c, r, &lease).ok()) return 1;
  }
  std::atomic<bool> beat{true};
  std::thread hb([&] {
    auto s = pb::Shoulder::NewStub(own_channel(target, -2));
    while (beat.load()) {
      grpc::ClientContext c;
      pb::HeartbeatRequest r;
      r.set_lease_id(lease.lease_id());
      pb::Lease out;
      s->Heartbeat(&c, r, &out);
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
  {
    grpc::ClientContext c;
    pb::ArmRequest r;
    r.set_lease_id(lease.lease_id());
    pb::CommandResponse out;
    ctl->Arm(&c, r, &out);
  }
  service::StateSample s;
  while (!rt.latest(s) || s.state != safety::SupervisorState::kArmed) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  {
    grpc::ClientContext c;
    pb::RunTrajectoryRequest r;
    r.set_lease_id(lease.lease_id());
    r.mutable_lemniscate();
    r.set_repeats(100);
    pb::CommandResponse out;
    const auto st = ctl->RunTrajectory(&c, r, &out);
    if (!st.ok()) std::fprintf(stderr, "run: %s\n", st.error_message().c_str());
  }

  nlohmann::ordered_json out;
  out["rate_Hz"] = rate;
  out["phase_s"] = phase_s;
  out["client_api"] = client_api;
  out["phases"] = nlohmann::ordered_json::array();
  std::stringstream list(subs_list);
  if (!json)
    std::printf("%5s | %-22s | %-22s | %5s | %-20s | %s\n", "subs", "wake jitter us p50/p99/max",
                "compute us p50/p99/max", "overr", "latency us p50/p99", "delivery min/mean, gaps");
  for (std::string item; std::getline(list, item, ',');) {
    const int n = std::stoi(item);
    std::vector<std::unique_ptr<Client>> clients;
    for (int i = 0; i < n; ++i) {
      auto c = std::make_unique<Client>();
      c->stub = pb::Shoulder::NewStub(own_channel(target, i));
      c->latency_us.reserve(static_cast<std::size_t>(phase_s * rate * 1.2));
      clients.push_back(std::move(c));
    }
    std::vector<std::unique_ptr<CallbackReader>> readers;
    for (auto& c : clients) {
      if (client_api == "sync") c->thread = std::thread([p = c.get()] { p->run_sync(); });
      else readers.push_back(std::make_unique<CallbackReader>(c.get()));
    }
    // The slow subscriber: subscribes, never reads.
    grpc::ClientContext slow_ctx;
    auto slow_stub = pb::Shoulder::NewStub(own_channel(target, 100000 + n));
    std::unique_ptr<grpc::ClientReader<pb::RigState>> slow;
    if (n > 0) slow = slow_stub->StreamState(&slow_ctx, pb::StreamStateRequest());
    std::this_thread::sleep_for(std::chrono::seconds(2));  // every stream open and flowing
    const auto overruns0 = rt.runner().overruns();
    rt.reset_loop_statistics();
    for (auto& c : clients) c->measuring = true;
    std::this_thread::sleep_for(std::chrono::duration<double>(phase_s));
    for (auto& c : clients) c->measuring = false;
    const auto& j = rt.runner().wake_jitter();
    const auto& k = rt.runner().compute_time();
    auto us = [](std::chrono::nanoseconds d) { return static_cast<double>(d.count()) * 1e-3; };
    const double jp50 = us(j.quantile(0.5)), jp99 = us(j.quantile(0.99)), jmax = us(j.max());
    const double kp50 = us(k.quantile(0.5)), kp99 = us(k.quantile(0.99)), kmax = us(k.max());
    const auto overruns = rt.runner().overruns() - overruns0;
    const std::size_t served = svc.subscribers();
    for (auto& c : clients) c->ctx.TryCancel();
    if (slow) slow_ctx.TryCancel();
    for (auto& c : clients)
      if (c->thread.joinable()) c->thread.join();
    for (auto& r : readers) r->wait();
    std::vector<float> lat;
    double min_frac = n > 0 ? 1.0 : 0.0, sum_frac = 0.0;
    std::uint64_t gaps = 0;
    const double expected = phase_s * rate;
    for (auto& c : clients) {
      lat.insert(lat.end(), c->latency_us.begin(), c->latency_us.end());
      const double f = static_cast<double>(c->received) / expected;
      min_frac = std::min(min_frac, f);
      sum_frac += f;
      gaps += c->gaps;
    }
    const double lp50 = quantile(lat, 0.5), lp99 = quantile(lat, 0.99);
    nlohmann::ordered_json ph = {{"subscribers", n}, {"slow_subscriber", n > 0}, {"served_streams", served},
                                 {"wake_jitter_us", {{"p50", jp50}, {"p99", jp99}, {"max", jmax}}},
                                 {"compute_us", {{"p50", kp50}, {"p99", kp99}, {"max", kmax}}},
                                 {"overruns", overruns},
                                 {"latency_us", {{"p50", lp50}, {"p99", lp99}}},
                                 {"delivery_min", min_frac}, {"delivery_mean", n > 0 ? sum_frac / n : 0.0},
                                 {"gaps", gaps}};
    out["phases"].push_back(ph);
    if (!json)
      std::printf("%5d | %6.0f %6.0f %8.1f | %6.0f %6.0f %8.1f | %5llu | %8.0f %8.0f   | %.3f %.3f, %llu\n", n, jp50,
                  jp99, jmax, kp50, kp99, kmax, static_cast<unsigned long long>(overruns), lp50, lp99, min_frac,
                  n > 0 ? sum_frac / n : 0.0, static_cast<unsigned long long>(gaps));
    std::fflush(stdout);
  }
  if (json) std::printf("%s\n", out.dump(2).c_str());
  service::StateSample end;
  rt.latest(end);
  std::fprintf(stderr, "supervisor at the end: %s (latched %s)\n", safety::to_string(end.state).data(),
               safety::to_string(end.latched).data());
  beat = false;
  hb.join();
  rt.stop();
  svc.finish_streams();
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
  return 0;
}
