#include "hasel/estimation/polynomial_model.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <numbers>
#include <numeric>
#include <sstream>

#include "hasel/common/error.h"
#include "hasel/common/rng.h"

namespace hasel::estimation {

namespace {
constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr const char* kFormat = "hasel.polynomial_model/1";
constexpr double kRangeMargin = 0.05;

std::array<Exponents, kNumMonomials> build_order() {
  std::array<Exponents, kNumMonomials> out{};
  std::size_t k = 0;
  for (int deg = 0; deg <= 3; ++deg)
    for (int a = deg; a >= 0; --a)
      for (int b = deg - a; b >= 0; --b)
        for (int c = deg - a - b; c >= 0; --c) out[k++] = {a, b, c, deg - a - b - c};
  return out;
}

// Monomial values of normalized inputs z, in monomial_order(). Powers up to 3, no allocation.
void monomials(const PerChannel& z, std::array<double, kNumMonomials>& m) {
  const auto& order = monomial_order();
  std::array<std::array<double, 4>, kNumChannels> pw{};
  for (std::size_t i = 0; i < kNumChannels; ++i) pw[i] = {1.0, z[i], z[i] * z[i], z[i] * z[i] * z[i]};
  for (std::size_t k = 0; k < kNumMonomials; ++k) {
    const auto& e = order[k];
    m[k] = pw[0][e[0]] * pw[1][e[1]] * pw[2][e[2]] * pw[3][e[3]];
  }
}

double r2_of(const std::vector<double>& y, const std::vector<double>& yhat) {
  const double mean = std::accumulate(y.begin(), y.end(), 0.0) / static_cast<double>(y.size());
  double ss_res = 0, ss_tot = 0;
  for (std::size_t i = 0; i < y.size(); ++i) {
    ss_res += (y[i] - yhat[i]) * (y[i] - yhat[i]);
    ss_tot += (y[i] - mean) * (y[i] - mean);
  }
  return ss_tot > 0 ? 1.0 - ss_res / ss_tot : 0.0;
}

template <typename T>
T get(const nlohmann::json& j, const std::string& key, const std::string& path) {
  if (!j.contains(key)) throw IoError("model JSON: missing key '" + path + key + "'");
  try {
    return j.at(key).get<T>();
  } catch (const nlohmann::json::exception& e) {
    throw IoError("model JSON: key '" + path + key + "' has the wrong type: " + e.what());
  }
}

template <std::size_t N>
std::array<double, N> get_finite_array(const nlohmann::json& j, const std::string& key, const std::string& path) {
  const auto v = get<std::vector<double>>(j, key, path);
  if (v.size() != N)
    throw IoError("model JSON: '" + path + key + "' has " + std::to_string(v.size()) + " values, expected " +
                  std::to_string(N));
  std::array<double, N> out{};
  for (std::size_t i = 0; i < N; ++i) {
    if (!std::isfinite(v[i])) throw IoError("model JSON: '" + path + key + "[" + std::to_string(i) + "]' is not finite");
    out[i] = v[i];
  }
  return out;
}
}  // namespace

const std::array<Exponents, kNumMonomials>& monomial_order() {
  static const auto order = build_order();
  return order;
}

PolynomialModel PolynomialModel::fit(const std::vector<Sample>& samples, const FitOptions& opt,
                                     const Provenance& prov) {
  require(opt.test_fraction > 0.0 && opt.test_fraction < 0.5, "test_fraction", opt.test_fraction, "must be in (0, 0.5)");
  const std::size_t min_samples = 4 * kNumMonomials;
  require(samples.size() >= min_samples, "samples.size", samples.size(),
          "too few training samples for 35 coefficients (need at least " + std::to_string(min_samples) + ")");
  for (std::size_t i = 0; i < samples.size(); ++i) {
    const auto& s = samples[i];
    for (std::size_t c = 0; c < kNumChannels; ++c)
      require(std::isfinite(s.voltage_V[c]), "samples[" + std::to_string(i) + "].voltage_V[" +
                                                 std::string(kChannelNames[c]) + "]",
              s.voltage_V[c], "must be finite");
    require(std::isfinite(s.phi_rad) && std::isfinite(s.theta_rad), "samples[" + std::to_string(i) + "].phi/theta",
            s.phi_rad, "must be finite");
  }

  // Chunked split: whole chunks of chunk_s go to train or test, chosen by a seeded shuffle.
  const std::size_t chunk = std::max<std::size_t>(1, static_cast<std::size_t>(opt.chunk_s / opt.sample_period_s));
  const std::size_t n_chunks = (samples.size() + chunk - 1) / chunk;
  std::vector<std::size_t> chunk_ids(n_chunks);
  std::iota(chunk_ids.begin(), chunk_ids.end(), 0);
  Rng rng(opt.seed);
  for (std::size_t i = n_chunks; i > 1; --i) std::swap(chunk_ids[i - 1], chunk_ids[rng.next() % i]);
  const std::size_t n_test_chunks = std::max<std::size_t>(1, static_cast<std::size_t>(std::lround(opt.test_fraction * static_cast<double>(n_chunks))));
  std::vector<bool> is_test(n_chunks, false);
  for (std::size_t i = 0; i < n_test_chunks; ++i) is_test[chunk_ids[i]] = true;
  std::vector<const Sample*> train, test;
  for (std::size_t i = 0; i < samples.size(); ++i) (is_test[i / chunk] ? test : train).push_back(&samples[i]);
  require(train.size() >= min_samples, "train.size", train.size(), "too few training samples after the split");

  PolynomialModel m;
  m.provenance_ = prov;
  m.transform_ = opt.transform;
  m.excitation_rms_V_ = opt.excitation_rms_V;
  require(opt.transform == InputTransform::kNone || opt.excitation_rms_V > 0.0, "excitation_rms_V",
          opt.excitation_rms_V, "must be positive for the inverse-rc transform");
  std::vector<PerChannel> tr(train.size());
  for (std::size_t i = 0; i < train.size(); ++i) {
    // The range check and the clamp act on the raw voltages; the transform follows.
    tr[i] = m.transformed(train[i]->voltage_V);
  }
  for (std::size_t c = 0; c < kNumChannels; ++c) {
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (const auto* s : train) {
      lo = std::min(lo, s->voltage_V[c]);
      hi = std::max(hi, s->voltage_V[c]);
    }
    double sum = 0, sum2 = 0;
    for (const auto& t : tr) {
      sum += t[c];
      sum2 += t[c] * t[c];
    }
    const double n = static_cast<double>(train.size());
    const double mean = sum / n, var = std::max(0.0, sum2 / n - mean * mean);
    require(std::sqrt(var) > 1e-6, std::string("samples.voltage_V[") + std::string(kChannelNames[c]) + "].std",
            std::sqrt(var), "degenerate: the input does not vary across the training data");
    m.mean_[c] = mean;
    m.scale_[c] = std::sqrt(var);
    m.in_min_[c] = lo;
    m.in_max_[c] = hi;
  }

  Eigen::MatrixXd A(train.size(), kNumMonomials);
  Eigen::MatrixXd Y(train.size(), 2);
  std::array<double, kNumMonomials> row{};
  for (std::size_t i = 0; i < train.size(); ++i) {
    PerChannel z{};
    for (std::size_t c = 0; c < kNumChannels; ++c) z[c] = (tr[i][c] - m.mean_[c]) / m.scale_[c];
    monomials(z, row);
    for (std::size_t k = 0; k < kNumMonomials; ++k) A(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(k)) = row[k];
    Y(static_cast<Eigen::Index>(i), 0) = train[i]->phi_rad;
    Y(static_cast<Eigen::Index>(i), 1) = train[i]->theta_rad;
  }
  Eigen::MatrixXd N = A.transpose() * A;
  const double lambda = opt.ridge_lambda * N.diagonal().mean();
  for (Eigen::Index k = 1; k < N.rows(); ++k) N(k, k) += lambda;  // the intercept is not penalized
  Eigen::LDLT<Eigen::MatrixXd> ldlt(N);
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive())
    throw InvalidArgument(field_message("samples", train.size(), "normal equations are singular (degenerate inputs)"));
  const Eigen::MatrixXd W = ldlt.solve(A.transpose() * Y);
  if (!W.allFinite()) throw InvalidArgument(field_message("samples", train.size(), "fit produced non-finite coefficients"));
  for (std::size_t k = 0; k < kNumMonomials; ++k) {
    m.coef_phi_[k] = W(static_cast<Eigen::Index>(k), 0);
    m.coef_theta_[k] = W(static_cast<Eigen::Index>(k), 1);
  }

  auto evaluate = [&m](const std::vector<const Sample*>& set, double& rmse_phi, double& rmse_theta, double* r2p,
                       double* r2t) {
    std::vector<double> yp, yt, hp, ht;
    for (const auto* s : set) {
      const auto p = m.predict(s->voltage_V);
      yp.push_back(s->phi_rad); yt.push_back(s->theta_rad); hp.push_back(p.phi_rad); ht.push_back(p.theta_rad);
    }
    double ep = 0, et = 0;
    for (std::size_t i = 0; i < yp.size(); ++i) { ep += (yp[i] - hp[i]) * (yp[i] - hp[i]); et += (yt[i] - ht[i]) * (yt[i] - ht[i]); }
    rmse_phi = std::sqrt(ep / static_cast<double>(yp.size())) * kRadToDeg;
    rmse_theta = std::sqrt(et / static_cast<double>(yt.size())) * kRadToDeg;
    if (r2p) *r2p = r2_of(yp, hp);
    if (r2t) *r2t = r2_of(yt, ht);
  };
  auto& mt = m.metrics_;
  evaluate(train, mt.train_rmse_phi_deg, mt.train_rmse_theta_deg, nullptr, nullptr);
  evaluate(test, mt.test_rmse_phi_deg, mt.test_rmse_theta_deg, &mt.r2_phi, &mt.r2_theta);
  mt.r2 = 0.5 * (mt.r2_phi + mt.r2_theta);
  mt.train_samples = train.size();
  mt.test_samples = test.size();
  {
    // The angle from rest of the link at (phi, theta): R = Ry(theta) Rx(phi) takes -z to a vector
    // whose z is -cos(phi) cos(theta) (control::workspace_angle_rad, one layer up).
    std::vector<double> a;
    a.reserve(samples.size());
    for (const auto& s : samples)
      if (std::isfinite(s.phi_rad) && std::isfinite(s.theta_rad))
        a.push_back(std::acos(std::clamp(std::cos(s.phi_rad) * std::cos(s.theta_rad), -1.0, 1.0)) * kRadToDeg);
    if (!a.empty()) {
      const auto k = static_cast<std::size_t>(std::ceil(0.99 * static_cast<double>(a.size()))) - 1;
      std::nth_element(a.begin(), a.begin() + static_cast<long>(k), a.end());
      mt.covered_cone_deg = a[k];
    }
  }
  return m;
}

Prediction PolynomialModel::predict(const PerChannel& v) const {
  Prediction p;
  PerChannel clamped{};
  for (std::size_t c = 0; c < kNumChannels; ++c) {
    if (!std::isfinite(v[c])) {
      p.phi_rad = p.theta_rad = std::numeric_limits<double>::quiet_NaN();
      p.in_range = false;
      return p;
    }
    const double span = in_max_[c] - in_min_[c];
    const double lo = in_min_[c] - kRangeMargin * span, hi = in_max_[c] + kRangeMargin * span;
    if (v[c] < lo || v[c] > hi) p.in_range = false;
    // A cubic diverges fast outside its data; saturating the input keeps the estimate bounded while
    // in_range reports the extrapolation (the supervisor's estimator watchdog acts on it).
    clamped[c] = std::clamp(v[c], lo, hi);
  }
  const PerChannel t = transformed(clamped);
  PerChannel z{};
  for (std::size_t c = 0; c < kNumChannels; ++c) z[c] = (t[c] - mean_[c]) / scale_[c];
  std::array<double, kNumMonomials> m{};
  monomials(z, m);
  for (std::size_t k = 0; k < kNumMonomials; ++k) {
    p.phi_rad += coef_phi_[k] * m[k];
    p.theta_rad += coef_theta_[k] * m[k];
  }
  return p;
}

PerChannel PolynomialModel::transformed(const PerChannel& v) const {
  if (transform_ == InputTransform::kNone) return v;
  PerChannel u{};
  for (std::size_t c = 0; c < kNumChannels; ++c) {
    // |V_H| < V_AC always for a real capacitor; keep the root real for noisy samples near either end.
    const double r = std::clamp(v[c] / excitation_rms_V_, 1e-3, 0.999);
    u[c] = 1.0 / std::sqrt(1.0 / (r * r) - 1.0);
  }
  return u;
}

std::string PolynomialModel::to_json() const {
  nlohmann::ordered_json j;
  j["format"] = kFormat;
  j["degree"] = 3;
  j["inputs"] = {"V_phi1_V", "V_phi2_V", "V_theta1_V", "V_theta2_V"};
  j["outputs"] = {"phi_rad", "theta_rad"};
  nlohmann::ordered_json order = nlohmann::ordered_json::array();
  for (const auto& e : monomial_order()) order.push_back(e);
  j["monomials"] = order;
  j["input_transform"] = {{"kind", transform_ == InputTransform::kNone ? "none" : "inverse-rc"},
                          {"excitation_rms_V", excitation_rms_V_}};
  j["normalization"] = {{"mean", mean_}, {"std", scale_}};
  j["input_range"] = {{"min", in_min_}, {"max", in_max_}};
  j["coefficients"] = {{"phi_rad", coef_phi_}, {"theta_rad", coef_theta_}};
  j["metrics"] = {{"train_rmse_deg", {{"phi", metrics_.train_rmse_phi_deg}, {"theta", metrics_.train_rmse_theta_deg}}},
                  {"test_rmse_deg", {{"phi", metrics_.test_rmse_phi_deg}, {"theta", metrics_.test_rmse_theta_deg}}},
                  {"r2", {{"phi", metrics_.r2_phi}, {"theta", metrics_.r2_theta}, {"mean", metrics_.r2}}},
                  {"train_samples", metrics_.train_samples},
                  {"test_samples", metrics_.test_samples},
                  {"covered_cone_deg", metrics_.covered_cone_deg}};
  j["provenance"] = {{"source", provenance_.source}, {"front_end", provenance_.front_end},
                     {"sequence", provenance_.sequence}, {"duration_s", provenance_.duration_s},
                     {"seed", provenance_.seed}, {"software_version", provenance_.software_version}};
  return j.dump(2);
}

PolynomialModel PolynomialModel::from_json(const std::string& text) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    throw IoError(std::string("model JSON: not valid JSON: ") + e.what());
  }
  if (!j.is_object()) throw IoError("model JSON: top level must be an object");
  const auto format = get<std::string>(j, "format", "");
  if (format != kFormat) throw IoError("model JSON: 'format' is '" + format + "', expected '" + kFormat + "'");
  if (get<int>(j, "degree", "") != 3) throw IoError("model JSON: 'degree' must be 3");
  const auto order = get<std::vector<std::vector<int>>>(j, "monomials", "");
  if (order.size() != kNumMonomials) throw IoError("model JSON: 'monomials' must list 35 exponent tuples");
  for (std::size_t k = 0; k < kNumMonomials; ++k) {
    const auto& e = monomial_order()[k];
    if (order[k] != std::vector<int>(e.begin(), e.end()))
      throw IoError("model JSON: 'monomials[" + std::to_string(k) + "]' does not match the graded lexicographic order");
  }
  PolynomialModel m;
  if (j.contains("input_transform")) {
    const auto& t = j["input_transform"];
    const auto kind = get<std::string>(t, "kind", "input_transform.");
    if (kind == "none") {
      m.transform_ = InputTransform::kNone;
    } else if (kind == "inverse-rc") {
      m.transform_ = InputTransform::kInverseRc;
      m.excitation_rms_V_ = get<double>(t, "excitation_rms_V", "input_transform.");
      if (!(m.excitation_rms_V_ > 0.0) || !std::isfinite(m.excitation_rms_V_))
        throw IoError("model JSON: 'input_transform.excitation_rms_V' must be positive");
    } else {
      throw IoError("model JSON: 'input_transform.kind' is '" + kind + "', expected 'none' or 'inverse-rc'");
    }
  }
  const auto& norm = j.contains("normalization") ? j["normalization"] : throw IoError("model JSON: missing key 'normalization'");
  m.mean_ = get_finite_array<kNumChannels>(norm, "mean", "normalization.");
  m.scale_ = get_finite_array<kNumChannels>(norm, "std", "normalization.");
  for (std::size_t c = 0; c < kNumChannels; ++c)
    if (!(m.scale_[c] > 0)) throw IoError("model JSON: 'normalization.std[" + std::to_string(c) + "]' must be > 0");
  const auto& range = j.contains("input_range") ? j["input_range"] : throw IoError("model JSON: missing key 'input_range'");
  m.in_min_ = get_finite_array<kNumChannels>(range, "min", "input_range.");
  m.in_max_ = get_finite_array<kNumChannels>(range, "max", "input_range.");
  const auto& coef = j.contains("coefficients") ? j["coefficients"] : throw IoError("model JSON: missing key 'coefficients'");
  m.coef_phi_ = get_finite_array<kNumMonomials>(coef, "phi_rad", "coefficients.");
  m.coef_theta_ = get_finite_array<kNumMonomials>(coef, "theta_rad", "coefficients.");
  if (j.contains("metrics")) {
    const auto& mt = j["metrics"];
    m.metrics_.test_rmse_phi_deg = mt.value("/test_rmse_deg/phi"_json_pointer, 0.0);
    m.metrics_.test_rmse_theta_deg = mt.value("/test_rmse_deg/theta"_json_pointer, 0.0);
    m.metrics_.train_rmse_phi_deg = mt.value("/train_rmse_deg/phi"_json_pointer, 0.0);
    m.metrics_.train_rmse_theta_deg = mt.value("/train_rmse_deg/theta"_json_pointer, 0.0);
    m.metrics_.r2_phi = mt.value("/r2/phi"_json_pointer, 0.0);
    m.metrics_.r2_theta = mt.value("/r2/theta"_json_pointer, 0.0);
    m.metrics_.r2 = mt.value("/r2/mean"_json_pointer, 0.0);
    m.metrics_.train_samples = mt.value("train_samples", std::size_t{0});
    m.metrics_.test_samples = mt.value("test_samples", std::size_t{0});
    m.metrics_.covered_cone_deg = mt.value("covered_cone_deg", 0.0);  // 0: a file from before it was kept
  }
  if (j.contains("provenance")) {
    const auto& p = j["provenance"];
    m.provenance_.source = p.value("source", "");
    m.provenance_.front_end = p.value("front_end", "");
    m.provenance_.sequence = p.value("sequence", "");
    m.provenance_.duration_s = p.value("duration_s", 0.0);
    m.provenance_.seed = p.value("seed", std::uint64_t{0});
    m.provenance_.software_version = p.value("software_version", "");
  }
  return m;
}

void PolynomialModel::save(const std::string& path) const {
  std::ofstream f(path);
  if (!f) throw IoError("cannot write model file '" + path + "'");
  f << to_json() << '\n';
  if (!f) throw IoError("write failed for model file '" + path + "'");
}

PolynomialModel PolynomialModel::load(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw IoError("cannot read model file '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return from_json(ss.str());
}

}  // namespace hasel::estimation
