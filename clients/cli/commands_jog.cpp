// jog: drive the arm live from the keyboard through the Teleop stream (docs/CLI.md, "jog").
// The arrow keys move the setpoint a step in joint space; shoulderd's filter makes the motion
// smooth whatever the keys do. A sender thread streams the setpoint at --rate, so holding still
// is a setpoint too, not a stall; the stream's end (q, end of input, Ctrl-C) cancels first, so
// the arm stops and holds before the lease is released and the rig disarms.
#include <poll.h>
#include <termios.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <numbers>
#include <thread>

#include "commands.h"
#include "number_option.h"

namespace hasel::cli {

namespace {

/// The terminal in character mode while jog runs: keys arrive one by one, unechoed, and a read
/// returns after 0.1 s without one, so Ctrl-C (still a signal) is noticed. Restored however jog
/// ends. Not a terminal (a pipe, a test): nothing to change.
class RawTerminal {
 public:
  RawTerminal() {
    if (!isatty(STDIN_FILENO) || tcgetattr(STDIN_FILENO, &saved_) != 0) return;
    termios raw = saved_;
    raw.c_lflag &= ~static_cast<tcflag_t>(ICANON | ECHO);
    raw.c_cc[VMIN] = 0;
    raw.c_cc[VTIME] = 1;
    active_ = tcsetattr(STDIN_FILENO, TCSANOW, &raw) == 0;
  }
  ~RawTerminal() {
    if (active_) tcsetattr(STDIN_FILENO, TCSANOW, &saved_);
  }
  RawTerminal(const RawTerminal&) = delete;
  RawTerminal& operator=(const RawTerminal&) = delete;

 private:
  termios saved_{};
  bool active_ = false;
};

enum class Key { kNone, kUp, kDown, kLeft, kRight, kCentre, kEStop, kQuit, kEnd };

/// One key from stdin; kNone after 0.1 s without one, from a terminal or a pipe alike, so that
/// a session the rig ended is noticed while no key comes (a pipe's read blocked: jog then never
/// exited after another client's e-stop).
Key read_key() {
  pollfd p{STDIN_FILENO, POLLIN, 0};
  if (poll(&p, 1, 100) <= 0) return Key::kNone;
  char ch = 0;
  const auto n = read(STDIN_FILENO, &ch, 1);
  if (n == 0) return isatty(STDIN_FILENO) ? Key::kNone : Key::kEnd;
  if (n < 0) return g_interrupted ? Key::kQuit : Key::kNone;
  switch (ch) {
    case 'q': case 'Q': return Key::kQuit;
    case 'c': case 'C': return Key::kCentre;
    case ' ': return Key::kEStop;
    case 'w': return Key::kUp;  // also without arrow keys
    case 's': return Key::kDown;
    case 'a': return Key::kLeft;
    case 'd': return Key::kRight;
    case '\x1b': {  // an arrow: ESC [ A..D
      char seq[2] = {0, 0};
      if (read(STDIN_FILENO, &seq[0], 1) != 1 || read(STDIN_FILENO, &seq[1], 1) != 1 || seq[0] != '[') return Key::kNone;
      switch (seq[1]) {
        case 'A': return Key::kUp;
        case 'B': return Key::kDown;
        case 'C': return Key::kRight;
        case 'D': return Key::kLeft;
        default: return Key::kNone;
      }
    }
    default: return Key::kNone;
  }
}

constexpr double kDegToRad = std::numbers::pi / 180.0;

}  // namespace

CLI::App* add_jog(CLI::App& app, JogOptions& opt) {
  auto* jog = app.add_subcommand(
      "jog", "drive the arm live from the keyboard: arrows (or w/a/s/d) step the setpoint, c centres, space e-stops, q quits");
  jog->add_option("--step-deg", opt.step_deg, "degrees per key press, in [0.1, 10]")
      ->check(number_in(kJogStepRange, "DEGREES"))
      ->capture_default_str();
  jog->add_option("--rate", opt.rate_hz, "setpoints per second sent, in [1, 200]")
      ->check(number_in(kJogRateRange, "HZ"))
      ->capture_default_str();
  jog->add_option("--max-deg", opt.max_deg, "how far from rest the keys go, in [1, 44]")
      ->check(number_in(kJogMaxRange, "DEGREES"))
      ->capture_default_str();
  return jog;
}

int cmd_jog(const Client& c, const Options& o, const JogOptions& opt) {
  Lease l(c);
  arm(c, l);
  grpc::ClientContext ctx;
  c.prepare(ctx, false);
  auto stream = c.stub().Teleop(&ctx);
  std::mutex mu;  // the setpoint, shared by the keys and the sender
  double phi_deg = 0.0, theta_deg = 0.0;
  pb::TeleopRequest first;
  first.set_lease_id(l.id());
  if (!stream->Write(first)) {
    const auto st = stream->Finish();
    throw RpcFailure{"Teleop", st.ok() ? grpc::Status(grpc::StatusCode::UNAVAILABLE, "the stream closed at once") : st};
  }
  // Feedback: the newest, and every refusal said at once.
  std::atomic<bool> ended{false}, started{false};
  pb::TeleopFeedback last;
  std::thread reader([&] {
    pb::TeleopFeedback m;
    while (stream->Read(&m)) {
      if (m.started()) started = true;
      for (const auto& r : m.refusals()) std::fprintf(stderr, "\nshoulderctl: jog: refused: %s\n", r.reason().c_str());
      std::lock_guard<std::mutex> lock(mu);
      last = m;
    }
    ended = true;
  });
  std::atomic<bool> stop_sending{false};
  std::thread sender([&] {
    const auto period = std::chrono::duration<double>(1.0 / opt.rate_hz);
    auto next = std::chrono::steady_clock::now();
    while (!stop_sending && !ended) {
      pb::TeleopRequest r;
      {
        std::lock_guard<std::mutex> lock(mu);
        r.mutable_joint()->set_phi_rad(phi_deg * kDegToRad);
        r.mutable_joint()->set_theta_rad(theta_deg * kDegToRad);
      }
      if (!stream->Write(r)) break;
      next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(period);
      std::this_thread::sleep_until(next);
    }
  });
  std::printf("jogging (arrows or w/a/s/d: %.1f deg a press; c: centre; space: e-stop; q: quit)\n", opt.step_deg);
  std::fflush(stdout);
  bool estopped = false;
  {
    RawTerminal raw;
    auto next_print = std::chrono::steady_clock::now();
    while (!g_interrupted && !ended) {
      const Key k = read_key();
      if (k == Key::kQuit || k == Key::kEnd) break;
      if (k == Key::kEStop) {
        pb::EStopRequest r;
        r.set_reason("shoulderctl jog: space");
        c.call("EStop", &pb::Shoulder::Stub::EStop, r);
        estopped = true;
        break;
      }
      {
        std::lock_guard<std::mutex> lock(mu);
        // Up/down: phi (about x), left/right: theta (about y). A press that would take the
        // setpoint beyond --max-deg from rest is ignored: scaling it back onto the circle moved
        // the other angle too (an outside test: theta keys changed phi).
        double phi = phi_deg, theta = theta_deg;
        if (k == Key::kUp) phi += opt.step_deg;
        if (k == Key::kDown) phi -= opt.step_deg;
        if (k == Key::kRight) theta -= opt.step_deg;  // theta > 0 moves the tip toward -x
        if (k == Key::kLeft) theta += opt.step_deg;
        if (k == Key::kCentre) phi = theta = 0.0;
        const double angle = std::acos(std::cos(phi * kDegToRad) * std::cos(theta * kDegToRad)) / kDegToRad;
        if (angle <= opt.max_deg + 1e-9) {
          phi_deg = phi;
          theta_deg = theta;
        }
      }
      // The status line on a terminal only: from a pipe, reads block until the next key and the
      // line went stale (an outside test).
      if (!o.json && isatty(STDIN_FILENO) && std::chrono::steady_clock::now() >= next_print) {
        std::lock_guard<std::mutex> lock(mu);
        const auto& s = last.state();
        std::printf("\rsetpoint phi %+6.1f theta %+6.1f deg | %s | tip %+6.1f %+6.1f %+6.1f mm %s   ", phi_deg, theta_deg,
                    state_name(s.state()), s.mocap().x_mm(), s.mocap().y_mm(), s.mocap().z_mm(),
                    last.holding() ? "(holding)" : "");
        std::fflush(stdout);
        next_print = std::chrono::steady_clock::now() + std::chrono::milliseconds(100);
      }
    }
  }
  // An end of input before the session's first feedback (`jog < /dev/null`, a script's empty
  // pipe): wait for the session to start, bounded, so that it too ends by Cancel. It closed the
  // stream with no Cancel, which shoulderd rightly took for a dead client: a `deadman` fault
  // latched, and the next `run` was refused (an outside test).
  const auto start_by = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (!estopped && !started && !ended && std::chrono::steady_clock::now() < start_by)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  // A normal end: the arm stops and holds (Cancel), then the stream closes with nothing to ramp.
  if (!estopped && started && !ended) {
    pb::CancelRequest r;
    r.set_lease_id(l.id());
    try {
      c.call("Cancel", &pb::Shoulder::Stub::Cancel, r);
    } catch (const RpcFailure&) {
    }
  }
  stop_sending = true;
  sender.join();
  stream->WritesDone();
  // The session ends once Cancel takes effect; after an e-stop or a lost stream at once.
  const auto wait_until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (!ended && std::chrono::steady_clock::now() < wait_until) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  if (!ended) ctx.TryCancel();
  reader.join();
  const auto st = stream->Finish();
  pb::TeleopFeedback end;
  {
    std::lock_guard<std::mutex> lock(mu);
    end = last;
  }
  if (o.json) std::printf("%s\n", to_json(end).c_str());
  else
    std::printf("\njog ended: run %s, %llu setpoints (%llu refused)\n", end.run_id().c_str(),
                static_cast<unsigned long long>(end.setpoints_accepted()),
                static_cast<unsigned long long>(end.setpoints_refused()));
  std::fflush(stdout);
  if (estopped) return kRunNotCompleted;
  // The session ended by the rig leaving Running (a fault, anyone's e-stop, a Disarm): as for a
  // run that ended other than completed (docs/CLI.md). It was exit 5 (an outside test).
  if (st.error_code() == grpc::StatusCode::ABORTED) {
    std::fprintf(stderr, "shoulderctl: jog: %s\n", st.error_message().c_str());
    return kRunNotCompleted;
  }
  if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) throw RpcFailure{"Teleop", st};
  l.release();
  return kFinished;
}

}  // namespace hasel::cli
