#pragma once
// The append-only safety log: one JSON object per line for every fault (with its black box) and
// every state change, limit change, reset and refused command. Written outside the tick by
// draining the supervisor's lock-free queues; flushed after every drain that wrote anything.
#include <cstdio>
#include <functional>
#include <string>

#include "hasel/safety/supervisor.h"

namespace hasel::safety {

class FaultLog {
 public:
  /// Opens `path` for appending (creating it). Throws IoError when it cannot.
  explicit FaultLog(const std::string& path);
  ~FaultLog();
  FaultLog(const FaultLog&) = delete;
  FaultLog& operator=(const FaultLog&) = delete;

  /// Writes everything queued; returns the number of lines written. `sink`, if given, also gets
  /// each line (a fault's without its black box), for the live event stream.
  std::size_t drain(Supervisor& s, const std::function<void(const std::string&)>& sink = {});
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::FILE* f_ = nullptr;
  FaultRecord scratch_;
};

}  // namespace hasel::safety
