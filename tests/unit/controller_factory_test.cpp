// The one controller factory (experiments::make_controller), which shoulder-sim's experiments and
// shoulderd both call: the paper's PID scales by each channel's amplifier gain as given (the
// backend's, issue 12), filters its output on self-sensing feedback only ([P]), and ours refuses
// to exist without an inverse model.
#include <gtest/gtest.h>

#include <limits>

#include "hasel/common/error.h"
#include "hasel/experiments/protocol.h"

namespace {
using namespace hasel;

experiments::ControllerSpec paper_spec(rig::Feedback fb) {
  experiments::ControllerSpec s;
  s.kind = experiments::ControllerKind::kPaper;
  s.feedback = fb;
  for (auto& g : s.paper.gains) g = {1.0, 0.0, 0.0};  // 1 V at the amplifier input per mm
  s.amplifier_gain_V_per_V = {2000.0, 1000.0, 1000.0, 500.0};
  s.limit_kV = {5.5, 5.5, 5.5, 5.5};
  return s;
}

PerChannel one_tick(control::Controller& c, double error_mm) {
  control::ControlInput in;
  in.feedback_valid = true;
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    in.q_ref_mm[i] = error_mm;
    in.q_fb_mm[i] = 0.0;
    in.q_ref_ahead_mm[i] = error_mm;
  }
  PerChannel kV{};
  c.update(in, kV);
  return kV;
}

TEST(ControllerFactory, PaperPidScalesByEachChannelsAmplifierGainAsGiven) {
  const auto cfg = experiments::default_protocol_config(1);
  auto c = experiments::make_controller(paper_spec(rig::Feedback::kMocap), cfg);
  EXPECT_EQ(c->name(), "paper");
  const auto kV = one_tick(*c, 2.0);  // 2 V at each input; no filter on mocap feedback
  EXPECT_DOUBLE_EQ(kV[0], 4.0);  // x 2000 V/V
  EXPECT_DOUBLE_EQ(kV[1], 2.0);  // x 1000 V/V
  EXPECT_DOUBLE_EQ(kV[2], 2.0);
  EXPECT_DOUBLE_EQ(kV[3], 1.0);  // x 500 V/V
}

TEST(ControllerFactory, PaperPidFiltersItsOutputOnSelfSensingOnly) {
  const auto cfg = experiments::default_protocol_config(1);
  auto ss = experiments::make_controller(paper_spec(rig::Feedback::kSelfSensing), cfg);
  const auto kV = one_tick(*ss, 2.0);
  const double alpha = 1.0 - std::exp(-cfg.loop.tick_s / cfg.paper_ss_control_lowpass_tau_s);
  ASSERT_LT(alpha, 1.0);
  EXPECT_NEAR(kV[1], alpha * 2.0, 1e-12);  // the first step of the one-pole filter
}

TEST(ControllerFactory, OursNeedsAnInverseModel) {
  const auto cfg = experiments::default_protocol_config(1);
  experiments::ControllerSpec s = paper_spec(rig::Feedback::kMocap);
  s.kind = experiments::ControllerKind::kFfPi;
  try {
    experiments::make_controller(s, cfg);
    FAIL() << "an FF+PI controller without an inverse model was built";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("inverse_model"), std::string::npos) << e.what();
  }
}

}  // namespace

TEST(FieldMessage, ShowsANumberSoThatItReadsBackAsTheValueThatFailed) {
  // Regression (an outside test): 60.0000001 was refused as "lead_in_s = 60: must be in [0, 60] s".
  EXPECT_EQ(hasel::field_message("lead_in_s", 60.0000001, "must be in [0, 60] s"),
            "lead_in_s = 60.0000001: must be in [0, 60] s");
  // Values six digits give back keep their short form; so do integers and non-finite values.
  EXPECT_EQ(hasel::field_message("kd", 0.05, "r"), "kd = 0.05: r");
  EXPECT_EQ(hasel::field_message("t", 9.3e9, "r"), "t = 9.3e+09: r");
  EXPECT_EQ(hasel::field_message("n", 200, "r"), "n = 200: r");
  EXPECT_EQ(hasel::format_number(-0.01), "-0.01");
  EXPECT_EQ(hasel::format_number(1.0 / 3.0), "0.3333333333333333");
  EXPECT_EQ(hasel::format_number(std::numeric_limits<double>::infinity()), "inf");
}
