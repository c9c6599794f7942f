#pragma once
// The console's tick feed: every tick shoulderd publishes, batched per browser frame (about 30 per
// second) and encoded once as column arrays, the layout uPlot draws from. docs/WEB.md, "The feed".
#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "hasel/shoulder/v1/shoulder.pb.h"

namespace hasel::web {

class TickBatch {
 public:
  /// At most max_ticks in one batch: a batch is sent early when it is full.
  explicit TickBatch(std::size_t max_ticks = 512);

  void add(const hasel::shoulder::v1::RigState& s);
  std::size_t size() const { return seq_.size(); }
  bool full() const { return seq_.size() >= max_ticks_; }

  /// The batch as one JSON text (type "ticks"), then empty. Non-finite numbers are null.
  /// encoded_unix_ns (the system clock) lets a page on the same host time the feed: the newest
  /// tick's age at encoding (steady clock) plus now - encoded_unix_ns.
  std::string take(std::int64_t encoded_steady_ns, std::int64_t encoded_unix_ns = 0);
  void clear();

 private:
  std::size_t max_ticks_;
  std::vector<std::uint64_t> seq_;
  std::vector<int> state_;
  std::vector<double> t_s_;
  std::vector<double> pose_[9];  // reference, estimate, mocap: x, y, z
  std::vector<double> kV_[4], sensing_V_[4];
  std::vector<unsigned char> est_valid_, est_in_range_, mocap_valid_;
  std::string fault_, fault_channel_;
  std::uint64_t overruns_ = 0;
  std::int64_t published_steady_ns_ = 0;
};

/// A supervisor state as the page names it ("disarmed", "armed", ..., "estopped").
const char* state_name(int s);

}  // namespace hasel::web
