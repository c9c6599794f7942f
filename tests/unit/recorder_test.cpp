// The recorder on the fan-out and calibration threads: a run directory that cannot be created
// (disk full, runs directory gone or replaced) must come back as an error, never an exception
// (which on those threads is std::terminate), and nothing of that run reaches the next one's file.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "hasel/service/recorder.h"
#include "hasel/service/runtime.h"

namespace hasel::service {
namespace {
namespace fs = std::filesystem;

fs::path fresh_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

StateSample sample(std::uint64_t seq) {
  StateSample s;
  s.sequence = seq;
  s.state = safety::SupervisorState::kRunning;
  return s;
}

TEST(Recorder, ARunsDirectoryThatCannotBeCreatedIsAnErrorNotAnException) {
  // Root ignores permissions, so the runs directory's parent is a regular file instead.
  const auto base = fresh_dir("recorder-unwritable");
  { std::ofstream(base / "file") << "x"; }
  Recorder r((base / "file" / "runs").string());
  r.start();
  std::string error;
  std::string id;
  EXPECT_NO_THROW(id = r.begin_run("{\n}\n", 0.0, error));
  EXPECT_EQ(id, "");
  EXPECT_NE(error.find((base / "file").string()), std::string::npos) << error;
  EXPECT_FALSE(r.recording());
  EXPECT_TRUE(r.failed());
  r.stop();
}

TEST(Recorder, AFailedRunsSamplesNeverReachTheNextRunsFile) {
  const auto base = fresh_dir("recorder-next");
  const auto runs = base / "runs";
  { std::ofstream(base / "runs") << "x"; }  // a file where the runs directory should be
  Recorder r(runs.string());  // not started: this test drains by hand through end_run
  std::string error;
  r.push(sample(1));
  EXPECT_EQ(r.begin_run("{\n}\n", 0.0, error), "");
  r.push(sample(2));  // the loop goes on pushing until the rig has ramped down
  r.discard_pending();
  EXPECT_FALSE(r.failed());
  fs::remove(runs);
  fs::create_directories(runs);
  r.push(sample(3));
  const auto id = r.begin_run("{\n}\n", 0.0, error);
  ASSERT_NE(id, "") << error;
  r.end_run("completed");
  std::ifstream csv(runs / id / "state.csv");
  std::string header, line;
  std::getline(csv, header);
  std::vector<std::string> rows;
  while (std::getline(csv, line)) rows.push_back(line.substr(0, line.find(',')));
  EXPECT_EQ(rows, std::vector<std::string>{"3"});
}

}  // namespace
}  // namespace hasel::service
