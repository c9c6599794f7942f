// The recorder on the fan-out and calibration threads: a run directory that cannot be created
// (disk full, runs directory gone or replaced) must come back as an error, never an exception
// (which on those threads is std::terminate), and nothing of that run reaches the next one's file.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "hasel/service/recorder.h"
#include "hasel/service/runtime.h"

namespace hasel::service {
namespace {
namespace fs = std::filesystem;

fs::path fresh_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / (name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

StateSample sample(std::uint32_t run, std::uint64_t seq) {
  StateSample s;
  s.run = run;
  s.sequence = seq;
  s.state = safety::SupervisorState::kRunning;
  return s;
}
StateSample end_marker(std::uint32_t run, std::uint64_t seq, RunEnd end, safety::FaultCode fault = safety::FaultCode::kNone) {
  StateSample s = sample(run, seq);
  s.state = end == RunEnd::kFault ? safety::SupervisorState::kFault : safety::SupervisorState::kArmed;
  s.latched = fault;
  s.run_end = static_cast<std::uint8_t>(end);
  return s;
}
std::vector<std::string> sequences(const fs::path& csv_path) {
  std::ifstream csv(csv_path);
  std::string header, line;
  std::getline(csv, header);
  std::vector<std::string> rows;
  while (std::getline(csv, line)) rows.push_back(line.substr(0, line.find(',')));
  return rows;
}
std::string run_status(const fs::path& meta) {
  std::ifstream m(meta);
  std::stringstream ss;
  ss << m.rdbuf();
  const auto t = ss.str();
  const auto at = t.find("\"status\": \"");
  return at == std::string::npos ? "" : t.substr(at + 11, t.find('"', at + 11) - at - 11);
}

TEST(Recorder, ARunAKilledShoulderdLeftRunningIsMarkedInterruptedAtTheNextStart) {
  const auto d = fresh_dir("orphans");
  fs::create_directories(d / "20261224T010000Z-1");
  fs::create_directories(d / "20261224T010100Z-2");
  std::ofstream(d / "20261224T010000Z-1" / "meta.json") << "{\"trajectory\": \"teleop\",\n  \"status\": \"running\"\n}\n";
  std::ofstream(d / "20261224T010100Z-2" / "meta.json") << "{\"status\": \"completed\"}\n";
  Recorder r(d.string());
  r.start();
  r.stop();
  EXPECT_EQ(run_status(d / "20261224T010000Z-1" / "meta.json"), "interrupted");
  EXPECT_EQ(run_status(d / "20261224T010100Z-2" / "meta.json"), "completed");
  std::ifstream m(d / "20261224T010000Z-1" / "meta.json");
  std::stringstream ss;
  ss << m.rdbuf();
  EXPECT_NE(ss.str().find("\"trajectory\": \"teleop\""), std::string::npos) << ss.str();
  EXPECT_NE(ss.str().find("interrupted_note"), std::string::npos) << ss.str();
}

TEST(Recorder, ARunsDirectoryThatCannotBeCreatedIsAnErrorNotAnException) {
  // Root ignores permissions, so the runs directory's parent is a regular file instead.
  const auto base = fresh_dir("recorder-unwritable");
  { std::ofstream(base / "file") << "x"; }
  Recorder r((base / "file" / "runs").string());
  r.start();
  std::string error;
  std::string id;
  EXPECT_NO_THROW(id = r.begin_run(1, "{\n}\n", {0.0, 0.0}, error));
  EXPECT_EQ(id, "");
  EXPECT_NE(error.find((base / "file").string()), std::string::npos) << error;
  EXPECT_EQ(r.current_dir(), "");
  r.stop();
}

TEST(Recorder, AFailedRunsSamplesNeverReachTheNextRunsFile) {
  const auto base = fresh_dir("recorder-next");
  const auto runs = base / "runs";
  { std::ofstream(base / "runs") << "x"; }  // a file where the runs directory should be
  Recorder r(runs.string());  // not started: this test drains by hand through end_run
  std::string error;
  r.push(sample(1, 1));
  EXPECT_EQ(r.begin_run(1, "{\n}\n", {0.0, 0.0}, error), "");
  r.push(sample(1, 2));  // the loop goes on pushing until the rig has ramped down
  r.push(end_marker(1, 3, RunEnd::kStopped));
  fs::remove(runs);
  fs::create_directories(runs);
  r.push(sample(2, 4));
  const auto id = r.begin_run(2, "{\n}\n", {0.0, 0.0}, error);
  ASSERT_NE(id, "") << error;
  r.push(end_marker(2, 5, RunEnd::kCompleted));
  r.drain();
  const auto rows = sequences(runs / id / "state.csv");
  EXPECT_EQ(rows, (std::vector<std::string>{"4", "5"}));  // its row and its end tick's
  EXPECT_EQ(run_status(runs / id / "meta.json"), "completed");
}

TEST(Recorder, EveryRunEndsWithItsOwnStatusAndNoFileHoldsTwoRuns) {
  // Issue 11 item 6: run 1 faults on its first tick, before the service has called begin_run;
  // run 2's rows are queued behind it, also before its begin_run.
  const auto runs = fresh_dir("recorder-two-runs");
  Recorder r(runs.string());
  r.push(sample(1, 10));
  r.push(end_marker(1, 11, RunEnd::kFault, safety::FaultCode::kAmplifierFault));
  for (std::uint64_t k = 20; k < 25; ++k) r.push(sample(2, k));
  r.push(end_marker(2, 25, RunEnd::kCompleted));
  std::string error;
  const auto id1 = r.begin_run(1, "{\n}\n", {0.0, 0.0}, error);
  const auto id2 = r.begin_run(2, "{\n}\n", {0.0, 0.0}, error);
  ASSERT_FALSE(id1.empty() || id2.empty()) << error;
  r.drain();
  EXPECT_EQ(run_status(runs / id1 / "meta.json"), "fault: amplifier_fault");
  EXPECT_EQ(sequences(runs / id1 / "state.csv"), (std::vector<std::string>{"10", "11"}));
  EXPECT_EQ(run_status(runs / id2 / "meta.json"), "completed");
  EXPECT_EQ(sequences(runs / id2 / "state.csv"), (std::vector<std::string>{"20", "21", "22", "23", "24", "25"}));
  r.stop();
}

TEST(Recorder, TheTickARunEndsIsItsLastRowWithTheStateAndTheFault) {
  // Regression (an outside test of issue 15): a run that faulted had every row "running" and
  // latched_fault "none": the end tick, the one row that says what happened, was not written.
  const auto runs = fresh_dir("recorder-end-row");
  Recorder r(runs.string());
  std::string error;
  r.push(sample(1, 1));
  const auto id = r.begin_run(1, "{\n}\n", {0.0, 0.0}, error);
  ASSERT_NE(id, "") << error;
  auto end = end_marker(1, 2, RunEnd::kFault, safety::FaultCode::kSensingOpen);
  end.latched_channel = 2;
  r.push(end);
  r.drain();
  std::ifstream csv(runs / id / "state.csv");
  std::string line, last;
  while (std::getline(csv, line)) last = line;
  EXPECT_EQ(last.substr(0, last.find(',')), "2") << last;
  EXPECT_NE(last.find(",fault,"), std::string::npos) << last;
  EXPECT_NE(last.find(",sensing_open,theta1,"), std::string::npos) << last;
  EXPECT_EQ(run_status(runs / id / "meta.json"), "fault: sensing_open");
}

}  // namespace
}  // namespace hasel::service
