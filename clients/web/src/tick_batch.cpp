#include "tick_batch.h"

#include <charconv>
#include <cmath>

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
void column(std::string& o, const char* name, const std::vector<T>& v) {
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

void channels(std::string& o, const char* name, const std::vector<double> (&v)[4]) {
  o += '"';
  o += name;
  o += "\":[";
  for (int c = 0; c < 4; ++c) {
    if (c) o += ',';
    o += '[';
    for (std::size_t i = 0; i < v[c].size(); ++i) {
      if (i) o += ',';
      put(o, v[c][i]);
    }
    o += ']';
  }
  o += "],";
}

void string_field(std::string& o, const char* name, const std::string& s) {
  o += '"';
  o += name;
  o += "\":\"";
  for (char ch : s) {  // fault codes and channel names: plain ASCII, but never trust that
    if (ch == '"' || ch == '\\')
      o += '\\', o += ch;
    else if (static_cast<unsigned char>(ch) < 0x20)
      o += ' ';
    else
      o += ch;
  }
  o += "\",";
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
  for (int c = 0; c < 4; ++c) {
    kV_[c].push_back(at(s.commanded_kv(), c));
    sensing_V_[c].push_back(at(s.sensing_v(), c));
  }
  est_valid_.push_back(s.estimate_valid());
  est_in_range_.push_back(s.estimate_in_range());
  mocap_valid_.push_back(s.mocap_valid());
  fault_ = s.latched_fault();
  fault_channel_ = s.latched_fault_channel();
  overruns_ = s.overruns();
  published_steady_ns_ = s.published_steady_ns();
}

std::string TickBatch::take(std::int64_t encoded_steady_ns, std::int64_t encoded_unix_ns) {
  std::string o;
  o.reserve(64 + seq_.size() * 260);
  o += "{\"type\":\"ticks\",";
  column(o, "sequence", seq_);
  column(o, "t_s", t_s_);
  column(o, "state", state_);
  static const char* pose_names[9] = {"reference_x_mm", "reference_y_mm", "reference_z_mm",
                                      "estimate_x_mm",  "estimate_y_mm",  "estimate_z_mm",
                                      "mocap_x_mm",     "mocap_y_mm",     "mocap_z_mm"};
  for (int k = 0; k < 9; ++k) column(o, pose_names[k], pose_[k]);
  column(o, "estimate_valid", est_valid_);
  column(o, "estimate_in_range", est_in_range_);
  column(o, "mocap_valid", mocap_valid_);
  channels(o, "commanded_kV", kV_);
  channels(o, "sensing_V", sensing_V_);
  string_field(o, "latched_fault", fault_);
  string_field(o, "latched_fault_channel", fault_channel_);
  o += "\"overruns\":";
  put_int(o, overruns_);
  o += ",\"published_steady_ns\":";
  put_int(o, published_steady_ns_);
  o += ",\"encoded_steady_ns\":";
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
  for (auto& c : kV_) c.clear();
  for (auto& c : sensing_V_) c.clear();
  est_valid_.clear();
  est_in_range_.clear();
  mocap_valid_.clear();
}

}  // namespace hasel::web
