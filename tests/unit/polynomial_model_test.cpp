#include <gtest/gtest.h>

#include <cmath>

#include "hasel/common/error.h"
#include "hasel/common/rng.h"
#include "hasel/estimation/estimator.h"
#include "hasel/estimation/polynomial_model.h"
#include <nlohmann/json.hpp>

namespace {
using namespace hasel::estimation;
using hasel::PerChannel;

// A known cubic of the four voltages (mixed terms included).
double phi_of(const PerChannel& v) { return 0.1 + 0.3 * v[0] - 0.2 * v[1] + 0.05 * v[0] * v[2] - 0.01 * v[3] * v[3] * v[1]; }
double theta_of(const PerChannel& v) { return -0.2 + 0.1 * v[2] * v[2] - 0.02 * v[3] * v[3] * v[3] + 0.04 * v[1]; }

std::vector<Sample> cubic_samples(std::size_t n, std::uint64_t seed) {
  hasel::Rng rng(seed);
  std::vector<Sample> s(n);
  for (auto& x : s) {
    for (double& v : x.voltage_V) v = 1.0 + 5.0 * rng.uniform();
    x.phi_rad = phi_of(x.voltage_V);
    x.theta_rad = theta_of(x.voltage_V);
  }
  return s;
}

std::string error_of(auto f) {
  try { f(); } catch (const hasel::Error& e) { return e.what(); }
  return "no throw";
}

TEST(PolynomialModel, HasAll35MonomialsInGradedOrder) {
  const auto& m = monomial_order();
  EXPECT_EQ(m.size(), 35u);
  EXPECT_EQ(m[0], (Exponents{0, 0, 0, 0}));
  EXPECT_EQ(m[1], (Exponents{1, 0, 0, 0}));
  EXPECT_EQ(m[34], (Exponents{0, 0, 0, 3}));
  for (std::size_t i = 0; i < m.size(); ++i)
    for (std::size_t j = i + 1; j < m.size(); ++j) EXPECT_NE(m[i], m[j]);
}

TEST(PolynomialModel, RecoversAKnownCubic) {
  FitOptions opt;
  opt.ridge_lambda = 1e-12;
  const auto model = PolynomialModel::fit(cubic_samples(2000, 1), opt, {});
  for (const auto& s : cubic_samples(100, 2)) {
    const auto p = model.predict(s.voltage_V);
    EXPECT_NEAR(p.phi_rad, s.phi_rad, 1e-7);
    EXPECT_NEAR(p.theta_rad, s.theta_rad, 1e-7);
    EXPECT_TRUE(p.in_range);
  }
  EXPECT_GT(model.metrics().r2, 1.0 - 1e-12);
  EXPECT_LT(model.metrics().test_rmse_phi_deg, 1e-5);
  EXPECT_NEAR(static_cast<double>(model.metrics().test_samples) / 2000.0, 0.2, 0.02);
}

TEST(PolynomialModel, JsonRoundTripKeepsPredictionsAndTransform) {
  FitOptions opt;
  opt.transform = InputTransform::kInverseRc;
  opt.excitation_rms_V = 7.07;
  auto samples = cubic_samples(1000, 3);
  const auto a = PolynomialModel::fit(samples, opt, {"test", "lock-in", "cubic", 5.0, 3, "0.1.0"});
  const auto b = PolynomialModel::from_json(a.to_json());
  for (const auto& s : cubic_samples(20, 4)) {
    EXPECT_DOUBLE_EQ(a.predict(s.voltage_V).phi_rad, b.predict(s.voltage_V).phi_rad);
    EXPECT_DOUBLE_EQ(a.predict(s.voltage_V).theta_rad, b.predict(s.voltage_V).theta_rad);
  }
  EXPECT_EQ(b.provenance().front_end, "lock-in");
  EXPECT_EQ(b.metrics().test_samples, a.metrics().test_samples);
}

TEST(PolynomialModel, FlagsAndBoundsInputsOutsideTheTrainingRange) {
  const auto model = PolynomialModel::fit(cubic_samples(1000, 5), {}, {});
  PerChannel v = {3, 3, 3, 3};
  EXPECT_TRUE(model.predict(v).in_range);
  v[2] = 50.0;  // far outside 1..6 V
  const auto p = model.predict(v);
  EXPECT_FALSE(p.in_range);
  PerChannel edge = {3, 3, 6.25, 3};  // the clamp bound: max + 5 % of the span
  EXPECT_DOUBLE_EQ(p.theta_rad, model.predict(edge).theta_rad);
}

TEST(PolynomialModel, NanVoltageGivesAnInvalidEstimateNotANumber) {
  const auto model = PolynomialModel::fit(cubic_samples(1000, 6), {}, {});
  const auto e = estimate_pose(model, {3, std::nan(""), 3, 3}, 100.0);
  EXPECT_FALSE(e.valid);
  EXPECT_FALSE(model.predict({3, INFINITY, 3, 3}).in_range);
}

TEST(PolynomialModel, RejectsTooFewDegenerateOrNonFiniteSamples) {
  EXPECT_NE(error_of([] { PolynomialModel::fit(cubic_samples(50, 7), {}, {}); }).find("too few"), std::string::npos);
  auto flat = cubic_samples(1000, 8);
  for (auto& s : flat) s.voltage_V[1] = 2.5;
  const auto e = error_of([&] { PolynomialModel::fit(flat, {}, {}); });
  EXPECT_NE(e.find("voltage_V[phi2]"), std::string::npos) << e;
  EXPECT_NE(e.find("degenerate"), std::string::npos) << e;
  auto bad = cubic_samples(1000, 9);
  bad[17].voltage_V[3] = std::nan("");
  EXPECT_NE(error_of([&] { PolynomialModel::fit(bad, {}, {}); }).find("samples[17].voltage_V[theta2]"), std::string::npos);
}

TEST(PolynomialModel, RejectsMalformedJsonNamingTheKey) {
  const auto good = PolynomialModel::fit(cubic_samples(1000, 10), {}, {}).to_json();
  EXPECT_NE(error_of([] { PolynomialModel::from_json("{not json"); }).find("not valid JSON"), std::string::npos);
  EXPECT_NE(error_of([] { PolynomialModel::from_json("[]"); }).find("object"), std::string::npos);
  auto j = nlohmann::json::parse(good);
  j["coefficients"]["phi_rad"].erase(3);
  EXPECT_NE(error_of([&] { PolynomialModel::from_json(j.dump()); }).find("coefficients.phi_rad"), std::string::npos);
  j = nlohmann::json::parse(good);
  j["normalization"]["std"][2] = 0.0;
  EXPECT_NE(error_of([&] { PolynomialModel::from_json(j.dump()); }).find("normalization.std[2]"), std::string::npos);
  j = nlohmann::json::parse(good);
  j.erase("input_range");
  EXPECT_NE(error_of([&] { PolynomialModel::from_json(j.dump()); }).find("input_range"), std::string::npos);
  j = nlohmann::json::parse(good);
  j["monomials"][5] = {9, 9, 9, 9};
  EXPECT_NE(error_of([&] { PolynomialModel::from_json(j.dump()); }).find("monomials[5]"), std::string::npos);
}

}  // namespace

namespace {

// Issue 13: the estimator reports its calibrated region, kept in its file.
TEST(PolynomialModel, ReportsTheConeItsTrainingPosesCover) {
  auto s = cubic_samples(2000, 4);
  hasel::Rng rng(9);
  const double deg = 3.14159265358979323846 / 180.0;
  for (std::size_t i = 0; i < s.size(); ++i) {
    // Poses on rings up to 20 deg from rest, and 1 % strays out at 40 deg that claim nothing.
    const double a = (i % 100 == 0 ? 40.0 : 20.0 * rng.uniform()) * deg, az = 6.283185307 * rng.uniform();
    s[i].phi_rad = std::asin(std::sin(a) * std::sin(az));
    s[i].theta_rad = std::atan2(std::sin(a) * std::cos(az), std::cos(a));
  }
  const auto m = PolynomialModel::fit(s, {}, {});
  EXPECT_GT(m.metrics().covered_cone_deg, 19.0);
  EXPECT_LT(m.metrics().covered_cone_deg, 20.0 + 1e-9) << "the strays claimed coverage";
  EXPECT_DOUBLE_EQ(PolynomialModel::from_json(m.to_json()).metrics().covered_cone_deg, m.metrics().covered_cone_deg);
}

}  // namespace
