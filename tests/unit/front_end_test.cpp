#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "hasel/common/error.h"
#include "hasel/common/rng.h"
#include "hasel/estimation/front_end.h"

namespace {
using namespace hasel::estimation;
using hasel::drivers::SensingBlock;
constexpr double kFs = 200000.0, kF = 2000.0, kTick = 0.005;
constexpr std::size_t kN = 1000;

// One block of a known sinusoid per channel (with phase), white noise and 16-bit quantization.
void fill(SensingBlock& b, std::uint64_t first, const std::array<double, 4>& amp_V, double noise_V, hasel::Rng& rng) {
  b.num_samples = kN;
  b.sample_rate_Hz = kFs;
  b.volts_per_code = 20.0 / 65536.0;
  b.codes.resize(kN * 4);
  b.first_sample = first;
  const double w = 2 * std::numbers::pi * kF / kFs;
  b.excitation = {kF, 10.0, std::fmod(w * static_cast<double>(first), 2 * std::numbers::pi)};
  for (std::size_t n = 0; n < kN; ++n)
    for (std::size_t c = 0; c < 4; ++c) {
      const double t = static_cast<double>(first + n);
      const double v = amp_V[c] * std::sin(w * t + 0.3 * static_cast<double>(c)) + noise_V * rng.normal() +
                       0.005 * std::sin(2 * std::numbers::pi * 50.0 * t / kFs);
      b.codes[n * 4 + c] = static_cast<std::int16_t>(std::lround(v / b.volts_per_code));
    }
}

TEST(LockIn, AmplitudeErrorBelowATenthOfAPercentInNoise) {
  LockInFrontEnd fe({}, kFs, kTick, kN);
  hasel::Rng rng(3);
  SensingBlock b;
  const std::array<double, 4> amp = {1.5, 3.0, 5.0, 8.0};
  hasel::PerChannel out{};
  for (int k = 0; k < 40; ++k) {
    fill(b, static_cast<std::uint64_t>(k) * kN, amp, 0.005, rng);
    fe.process(b, out);
  }
  for (std::size_t c = 0; c < 4; ++c) {
    const double expect = amp[c] / std::numbers::sqrt2;
    EXPECT_LT(std::abs(out[c] - expect) / expect, 1e-3) << "channel " << c;
    EXPECT_NEAR(fe.phase_rad()[c], 0.3 * static_cast<double>(c), 2e-3);
  }
  EXPECT_DOUBLE_EQ(fe.group_delay_s(), 0.0075);
}

TEST(PaperFrontEnd, RmsOfTheCarrierThroughTheBandPassAndMovingAverage) {
  PaperFrontEnd fe({}, kFs, kTick);
  hasel::Rng rng(4);
  SensingBlock b;
  hasel::PerChannel out{};
  for (int k = 0; k < 40; ++k) {
    fill(b, static_cast<std::uint64_t>(k) * kN, {2, 2, 2, 2}, 0.005, rng);
    fe.process(b, out);
  }
  // 0 dB at the centre frequency: the RMS of a 2 V sinusoid, plus the band-passed noise power.
  for (double v : out) EXPECT_NEAR(v, 2.0 / std::numbers::sqrt2, 5e-3);
  EXPECT_DOUBLE_EQ(fe.group_delay_s(), 0.0025 + 9.5 * 0.005);
}

TEST(LockIn, IsLessLaggyThanThePaperChainOnAStep) {
  LockInFrontEnd li({}, kFs, kTick, kN);
  PaperFrontEnd pa({}, kFs, kTick);
  hasel::Rng rng(5);
  SensingBlock b;
  hasel::PerChannel o1{}, o2{};
  int li_ticks = -1, pa_ticks = -1;
  for (int k = 0; k < 60; ++k) {
    const double a = k < 20 ? 2.0 : 4.0;
    fill(b, static_cast<std::uint64_t>(k) * kN, {a, a, a, a}, 0.002, rng);
    li.process(b, o1);
    pa.process(b, o2);
    const double half = (2.0 + 4.0) / 2 / std::numbers::sqrt2;
    if (k >= 20 && li_ticks < 0 && o1[0] > half) li_ticks = k - 20;
    if (k >= 20 && pa_ticks < 0 && o2[0] > half) pa_ticks = k - 20;
  }
  EXPECT_LE(li_ticks, 1);
  EXPECT_GE(pa_ticks, 9);  // the 20-tick moving average crosses half way after ~10 ticks
}

TEST(FrontEnd, FactoryNamesTheBadValue) {
  try {
    make_front_end("rms", kFs, kTick, kN, "sensing.front_end");
    FAIL();
  } catch (const hasel::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("sensing.front_end = rms"), std::string::npos);
  }
  EXPECT_EQ(make_front_end("lock-in", kFs, kTick, kN)->name(), "lock-in");
}

}  // namespace
