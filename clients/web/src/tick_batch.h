#pragma once
// The console's tick feed: every tick shoulderd publishes, batched per browser frame (about 30 per
// second) and encoded once as column arrays, the layout uPlot draws from. docs/WEB.md, "The feed".
// The columns are docs/DATA.md's (common/tick_schema.h), the names of state.csv, plus the live
// published_steady_ns; web_gateway_test checks them against the schema.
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
  std::vector<std::uint64_t> seq_, overruns_;
  std::vector<std::int64_t> published_steady_ns_;
  std::vector<int> state_;
  std::vector<double> t_s_, compute_s_;
  std::vector<double> pose_[9];  // reference, estimate, mocap: x, y, z
  std::vector<double> per_channel_[4][4];  // q_ref, q_est, commanded, sensing: phi1..theta2
  std::vector<unsigned char> est_valid_, est_in_range_, mocap_valid_;
  std::vector<std::string> fault_, fault_channel_;
};

/// A supervisor state as the page names it ("disarmed", "armed", ..., "estopped").
const char* state_name(int s);

}  // namespace hasel::web
