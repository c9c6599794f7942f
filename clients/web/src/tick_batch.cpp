#include "tick_batch.h"

#include <charconv>
#include <cmath>

#include "hasel/common/tick_schema.h"

namespace hasel::web {
namespace {

void put(std::string& o, double v) {
  if (!std::isfinite(v)) {
    o += "null";
    return;
  }
  char buf[32];
  // Seven significant digits: 0.1 µm at the arm's 100 mm, 1 V of 5.5 kV; a third of what 17 would
  // cost to send, and more than the plots can show.
  auto r = std::to_chars(buf, buf + sizeof buf, v, std::chars_format::general, 7);
  o.append(buf, r.ptr);
}

template <class T>
void put_int(std::string& o, T v) {
  char buf[24];
  auto r = std::to_chars(buf, buf + sizeof buf, v);
  o.append(buf, r.ptr);
}

template <class T>
void column(std::string& o, const std::string& name, const std::vector<T>& v) {
  o += '"';
  o += name;
  o += "\":[";
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (i) o += ',';
    if constexpr (std::is_floating_point_v<T>)
      put(o, v[i]);
    else
      put_int(o, v[i]);
  }
  o += "],";
}

void put_string(std::string& o, const std::string& s) {
  o += '"';
  for (char ch : s) {  // fault codes and channel names: plain ASCII, but never trust that
    if (ch == '"' || ch == '\\')
      o += '\\', o += ch;
    else if (static_cast<unsigned char>(ch) < 0x20)
      o += ' ';
    else
      o += ch;
  }
  o += '"';
}

void string_column(std::string& o, const std::string& name, const std::vector<std::string>& v) {
  o += '"';
  o += name;
  o += "\":[";
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (i) o += ',';
    put_string(o, v[i]);
  }
  o += "],";
}

double at(const google::protobuf::RepeatedField<double>& r, int i) { return i < r.size() ? r.Get(i) : NAN; }

}  // namespace

const char* state_name(int s) {
  switch (s) {
    case 1: return "disarmed";
    case 2: return "arming";
    case 3: return "armed";
    case 4: return "running";
    case 5: return "stopping";
    case 6: return "fault";
    case 7: return "estopped";
    default: return "unknown";
  }
}

TickBatch::TickBatch(std::size_t max_ticks) : max_ticks_(max_ticks) {
  seq_.reserve(max_ticks);
  t_s_.reserve(max_ticks);
}

void TickBatch::add(const hasel::shoulder::v1::RigState& s) {
  seq_.push_back(s.sequence());
  t_s_.push_back(s.t_s());
  state_.push_back(static_cast<int>(s.state()));
  const hasel::shoulder::v1::Vector3* v[3] = {&s.reference(), &s.estimate(), &s.mocap()};
  for (int k = 0; k < 3; ++k) {
    pose_[3 * k].push_back(v[k]->x_mm());
    pose_[3 * k + 1].push_back(v[k]->y_mm());
    pose_[3 * k + 2].push_back(v[k]->z_mm());
  }
  const google::protobuf::RepeatedField<double>* groups[4] = {&s.q_ref_mm(), &s.q_est_mm(), &s.commanded_kv(),
                                                              &s.sensing_v()};
  for (int g = 0; g < 4; ++g)
    for (int c = 0; c < 4; ++c) per_channel_[g][c].push_back(at(*groups[g], c));
  est_valid_.push_back(s.estimate_valid());
  est_in_range_.push_back(s.estimate_in_range());
  mocap_valid_.push_back(s.mocap_valid());
  fault_.push_back(s.latched_fault());
  fault_channel_.push_back(s.latched_fault_channel());
  compute_s_.push_back(s.tick_compute_s());
  overruns_.push_back(s.overruns());
  published_steady_ns_.push_back(s.published_steady_ns());
}

std::string TickBatch::take(std::int64_t encoded_steady_ns, std::int64_t encoded_unix_ns) {
  // Names built once: the schema's own (tick_schema::core_columns), never typed twice.
  static const std::vector<std::string> cols = tick_schema::core_columns();
  std::string o;
  o.reserve(64 + seq_.size() * 520);
  o += "{\"type\":\"ticks\",";
  std::size_t k = 0;
  column(o, cols[k++], seq_);
  column(o, cols[k++], t_s_);
  o += '"';
  o += cols[k++];
  o += "\":[";
  for (std::size_t i = 0; i < state_.size(); ++i) {
    if (i) o += ',';
    o += '"';
    o += state_name(state_[i]);
    o += '"';
  }
  o += "],";
  for (const auto& p : pose_) column(o, cols[k++], p);
  column(o, cols[k++], est_valid_);
  column(o, cols[k++], est_in_range_);
  column(o, cols[k++], mocap_valid_);
  for (const auto& g : per_channel_)
    for (const auto& c : g) column(o, cols[k++], c);
  string_column(o, cols[k++], fault_);
  string_column(o, cols[k++], fault_channel_);
  column(o, cols[k++], compute_s_);
  column(o, cols[k++], overruns_);
  column(o, "published_steady_ns", published_steady_ns_);
  o += "\"encoded_steady_ns\":";
  put_int(o, encoded_steady_ns);
  o += ",\"encoded_unix_ns\":";
  put_int(o, encoded_unix_ns);
  o += '}';
  clear();
  return o;
}

void TickBatch::clear() {
  seq_.clear();
  t_s_.clear();
  state_.clear();
  for (auto& p : pose_) p.clear();
  for (auto& g : per_channel_)
    for (auto& c : g) c.clear();
  est_valid_.clear();
  est_in_range_.clear();
  mocap_valid_.clear();
  fault_.clear();
  fault_channel_.clear();
  compute_s_.clear();
  overruns_.clear();
  published_steady_ns_.clear();
}

}  // namespace hasel::web
