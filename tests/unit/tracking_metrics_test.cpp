// The one RMSE definition (control/tracking_metrics.h; issue 13): which ticks count in which
// window, and what a pose that is not known does.
#include "hasel/control/tracking_metrics.h"

#include <gtest/gtest.h>

#include <cmath>

namespace {
using hasel::control::TrackingMetrics;
using V = Eigen::Vector3d;

TEST(TrackingMetrics, TheLeadInCountsNowhereAndTheLastPeriodIsPartOfTheRun) {
  TrackingMetrics m({3.0, 8.0});  // lead-in to 3 s, last period from 8 s
  const V ref(0, 0, -100);
  for (int k = 0; k < 1000; ++k) {
    const double t = 0.01 * k;  // 0 to 10 s
    // 5 mm off during the lead-in, 1 mm in the run's first periods, 2 mm in the last one.
    const V arm = ref + V(t < 3.0 ? 5.0 : (t < 8.0 ? 1.0 : 2.0), 0, 0);
    m.add(t, ref, nullptr, &arm, &arm);
  }
  const auto r = m.report();
  EXPECT_NEAR(r.reference_last_period_vs_mocap.mm, 2.0, 1e-12);
  EXPECT_EQ(r.reference_last_period_vs_mocap.samples, 200u);
  EXPECT_EQ(r.reference_run_vs_mocap.samples, 700u);
  EXPECT_NEAR(r.reference_run_vs_mocap.mm, std::sqrt((500 * 1.0 + 200 * 4.0) / 700.0), 1e-12);
  EXPECT_NEAR(r.reference_run_vs_truth.mm, r.reference_run_vs_mocap.mm, 1e-12);
  EXPECT_FALSE(r.estimate_run_vs_mocap.known()) << "no estimate was given";
  EXPECT_TRUE(std::isnan(r.estimate_run_vs_mocap.mm));
}

TEST(TrackingMetrics, APoseNotKnownOrNotFiniteIsLeftOutNotCountedAsZero) {
  TrackingMetrics m({0.0, 0.0});
  const V ref(0, 0, -100), off = ref + V(0, 3, 0), bad(NAN, 0, -100);
  m.add(0.0, ref, &off, &off, nullptr);      // no true tip (a real rig)
  m.add(0.1, ref, &bad, nullptr, nullptr);   // no mocap frame; an estimate that is NaN
  m.add(0.2, ref, &off, &off, nullptr);
  m.add(NAN, ref, &off, &off, nullptr);      // a NaN time counts nowhere
  const auto r = m.report();
  EXPECT_EQ(r.reference_run_vs_mocap.samples, 2u);
  EXPECT_NEAR(r.reference_run_vs_mocap.mm, 3.0, 1e-12);
  EXPECT_EQ(r.estimate_run_vs_mocap.samples, 2u);
  EXPECT_NEAR(r.estimate_run_vs_mocap.mm, 0.0, 1e-12);
  EXPECT_FALSE(r.reference_run_vs_truth.known());
}

TEST(TrackingMetrics, EveryFigureHasItsName) {
  int n = 0;
  hasel::control::for_each_metric(hasel::control::TrackingReport{}, [&](std::string_view name, const hasel::control::Rmse&) {
    EXPECT_EQ(name.substr(name.size() - 3), "_mm") << name;
    ++n;
  });
  EXPECT_EQ(n, 8);
}

// issue 13: the error by the reference's angle from rest, in 5 deg bands.
TEST(ConeBandErrors, SortsEachTickIntoTheBandOfItsReferencesAngle) {
  using hasel::control::ConeBandErrors;
  const double l = 100.0;
  auto at = [l](double deg) {
    const double a = deg * M_PI / 180.0;
    return Eigen::Vector3d(l * std::sin(a), 0.0, -l * std::cos(a));
  };
  ConeBandErrors b(1.0);
  const Eigen::Vector3d up(0, 0, 1), two(0, 0, 2);
  const Eigen::Vector3d r3 = at(3.0), r42 = at(42.0), r60 = at(60.0);
  const Eigen::Vector3d t3 = r3 + up, t42 = r42 + two, e42 = r42 + up, t60 = r60 + up;
  b.add(0.5, r3, nullptr, nullptr, &t3);    // the lead-in counts nowhere
  b.add(1.0, r3, nullptr, nullptr, &t3);
  b.add(1.1, r42, &e42, &t42, &t42);
  b.add(1.2, r60, nullptr, nullptr, &t60);  // past the last band: counted in it
  std::size_t n = 0;
  const auto r = b.report(n);
  ASSERT_EQ(n, 3u);
  EXPECT_DOUBLE_EQ(r[0].from_deg, 0.0);
  EXPECT_EQ(r[0].reference_vs_truth.samples, 1u);
  EXPECT_NEAR(r[0].reference_vs_truth.mm, 1.0, 1e-12);
  EXPECT_FALSE(r[0].estimate_vs_truth.known());
  EXPECT_DOUBLE_EQ(r[1].from_deg, 40.0);
  EXPECT_NEAR(r[1].reference_vs_truth.mm, 2.0, 1e-12);
  EXPECT_NEAR(r[1].estimate_vs_truth.mm, 1.0, 1e-12);
  EXPECT_NEAR(r[1].reference_vs_mocap.mm, 2.0, 1e-12);
  EXPECT_DOUBLE_EQ(r[2].from_deg, 45.0);
  EXPECT_EQ(r[2].reference_vs_truth.samples, 1u);
}

}  // namespace
