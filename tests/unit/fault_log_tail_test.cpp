// GetFaultLog's reader (issue 11, item 8: expensive work never where it starves heartbeats): the
// newest entries of the append-only safety log, counted incrementally, read from the end.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "hasel/service/fault_log_tail.h"

namespace {
namespace fs = std::filesystem;
using hasel::service::FaultLogTail;

struct TempLog {
  TempLog() : path(fs::temp_directory_path() / ("fault-log-tail-" + std::to_string(::getpid()) + "-" + std::to_string(n++) + ".jsonl")) {}
  ~TempLog() { fs::remove(path); }
  void append(const std::string& s) {
    std::ofstream f(path, std::ios::app | std::ios::binary);
    f << s;
  }
  static inline int n = 0;
  fs::path path;
};

std::string entry(int i) { return R"({"event":"state","n":)" + std::to_string(i) + "}\n"; }

TEST(FaultLogTail, NewestEntriesOldestFirstAndTheTotalKeptAcrossAppends) {
  TempLog log;
  for (int i = 0; i < 5000; ++i) log.append(entry(i));
  FaultLogTail tail(log.path.string());
  auto p = tail.read(3, true, 1 << 20);
  ASSERT_EQ(p.json_lines.size(), 3u);
  EXPECT_EQ(p.total_entries, 5000u);
  EXPECT_EQ(p.json_lines.front(), R"({"event":"state","n":4997})");
  EXPECT_EQ(p.json_lines.back(), R"({"event":"state","n":4999})");
  log.append("\n");  // an empty line is no entry
  log.append(entry(5000));
  log.append(entry(5001));
  p = tail.read(2, true, 1 << 20);
  EXPECT_EQ(p.total_entries, 5002u);
  ASSERT_EQ(p.json_lines.size(), 2u);
  EXPECT_EQ(p.json_lines.back(), R"({"event":"state","n":5001})");
  p = tail.read(10000, true, 1 << 20);  // more than there are: all of them
  EXPECT_EQ(p.json_lines.size(), 5002u);
  EXPECT_EQ(p.json_lines.front(), R"({"event":"state","n":0})");
}

TEST(FaultLogTail, StripsBlackBoxesLeavesOutALineStillBeingWrittenAndReadsLinesLongerThanABlock) {
  TempLog log;
  std::string box = R"({"event":"fault","code":"watchdog","black_box":[)";
  for (int i = 0; i < 40000; ++i) {  // ~230 KB, several blocks
    if (i > 0) box += ',';
    box += std::to_string(i);
  }
  box += "]}\n";
  log.append(entry(0));
  log.append(box);
  // Half of a fault's line: the log thread is writing it (or a kill tore it). Regression (a busy
  // CI run): a page read then held the half line as it was, a black box in a stripped page.
  log.append(box.substr(0, box.size() / 2));
  FaultLogTail tail(log.path.string());
  auto p = tail.read(10, false, 1 << 20);
  ASSERT_EQ(p.json_lines.size(), 2u);
  EXPECT_EQ(p.total_entries, 2u);
  EXPECT_EQ(p.json_lines[0], R"({"event":"state","n":0})");
  EXPECT_EQ(p.json_lines[1], R"({"event":"fault","code":"watchdog"})");
  log.append(box.substr(box.size() / 2));  // the write completes
  p = tail.read(10, false, 1 << 20);
  ASSERT_EQ(p.json_lines.size(), 3u);
  EXPECT_EQ(p.total_entries, 3u);
  EXPECT_EQ(p.json_lines[2], R"({"event":"fault","code":"watchdog"})");
  p = tail.read(10, true, 1 << 20);
  ASSERT_EQ(p.json_lines.size(), 3u);
  EXPECT_EQ(p.json_lines[1] + "\n", box) << "a line of several blocks came back changed";
}

TEST(FaultLogTail, TheByteBudgetDropsTheOldestAndAReplacedLogIsCountedAfresh) {
  TempLog log;
  for (int i = 0; i < 100; ++i) log.append(entry(i));
  FaultLogTail tail(log.path.string());
  const auto one = entry(99).size() - 1;
  auto p = tail.read(100, true, 10 * one);
  EXPECT_EQ(p.json_lines.size(), 10u);
  EXPECT_EQ(p.json_lines.back(), R"({"event":"state","n":99})");
  fs::remove(log.path);
  log.append(entry(7));
  p = tail.read(100, true, 1 << 20);
  EXPECT_EQ(p.total_entries, 1u);
  ASSERT_EQ(p.json_lines.size(), 1u);
  EXPECT_EQ(p.json_lines[0], R"({"event":"state","n":7})");
  fs::remove(log.path);
  p = tail.read(100, true, 1 << 20);  // no log yet: nothing, no error
  EXPECT_EQ(p.total_entries, 0u);
  EXPECT_TRUE(p.json_lines.empty());
}

}  // namespace
