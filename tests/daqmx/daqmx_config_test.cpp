// The `daqmx:` config section: the paper's rig file parses to the paper's amplifiers, and every
// bad value is refused naming its key.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "hasel/common/error.h"
#include "hasel/drivers/daqmx/daqmx_config.h"

namespace {
using namespace hasel;
using drivers::daqmx::parse_daqmx_config_text;

std::string paper_rig_text() {
  std::ifstream in(std::string(HASEL_SOURCE_DIR) + "/config/paper-rig-daqmx.yaml");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

/// The paper rig's file with one line replaced (the first line containing `from`).
std::string edited(const std::string& from, const std::string& to) {
  auto t = paper_rig_text();
  const auto at = t.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  return at == std::string::npos ? t : t.replace(at, from.size(), to);
}

/// The message of the InvalidArgument that parsing `text` throws ("" if none).
std::string refusal(const std::string& text) {
  try {
    parse_daqmx_config_text(text);
  } catch (const InvalidArgument& e) {
    return e.what();
  }
  return "";
}

TEST(DaqmxConfig, ThePaperRigFileGivesThePapersAmplifiersAndWiring) {
  const auto c = parse_daqmx_config_text(paper_rig_text());
  EXPECT_EQ(c.library, "libnidaqmx.so.1");
  EXPECT_EQ(c.block_size(), 1000u);
  EXPECT_EQ(c.channel[0].amplifier.model, "Trek 20/20C");
  EXPECT_EQ(c.channel[0].amplifier.gain_V_per_V, 2000.0);
  EXPECT_EQ(c.channel[1].amplifier.model, "Trek 610E");
  for (std::size_t i = 1; i < kNumChannels; ++i) EXPECT_EQ(c.channel[i].amplifier.gain_V_per_V, 1000.0);
  EXPECT_EQ(c.channel[2].amplifier.model, "PolyK PK-HVA10005");
  EXPECT_EQ(c.channel[3].amplifier.model, "PolyK PK-HVA10005");
  EXPECT_EQ(c.ai_devices(), (std::vector<std::string>{"myDAQ1", "myDAQ2"}));
  EXPECT_EQ(c.channel[2].ai, "myDAQ2/ai0");
  EXPECT_EQ(c.interlock.line, "myDAQ1/port0/line0");
  EXPECT_EQ(c.hv_enable.line, "myDAQ1/port0/line1");
}

TEST(DaqmxConfig, AGainThatCannotReachTheLimitIsRefusedNamingTheKey) {
  // 500 V/V x 10 V = 5 kV < the channel's 5.5 kV limit.
  const auto m = refusal(edited("gain_V_per_V: 2000", "gain_V_per_V: 500"));
  EXPECT_EQ(m.rfind("daqmx.channels.phi1.amplifier.gain_V_per_V = 500: ", 0), 0u) << m;
  EXPECT_NE(m.find("below the channel's limit_kV"), std::string::npos) << m;
}

TEST(DaqmxConfig, AnAoRangeThatCannotReachTheLimitIsRefusedNamingTheKey) {
  // The Trek 610E at 1000 V/V needs 5.5 V for 5.5 kV; a +-5 V output range cannot give it.
  const auto m = refusal(edited("ao_range_V: 10         # phi2", "ao_range_V: 5          # phi2"));
  EXPECT_EQ(m.rfind("daqmx.channels.phi2.amplifier.gain_V_per_V = 1000: with ao_range_V = 5", 0), 0u) << m;
}

TEST(DaqmxConfig, ALimitAboveTheAmplifiersCeilingIsRefused) {
  const auto m = refusal(edited("output_ceiling_kV: 10, slew_kV_per_s: 300}   # theta2",
                                "output_ceiling_kV: 5, slew_kV_per_s: 300}   # theta2"));
  EXPECT_EQ(m.rfind("daqmx.channels.theta2.limit_kV = 5.5: above the amplifier's own output_ceiling_kV", 0), 0u) << m;
}

TEST(DaqmxConfig, BadValuesNameTheirKeys) {
  EXPECT_EQ(refusal(edited("library: libnidaqmx.so.1", "library: libnidaqmx.so.1\n  colour: blue")).rfind("daqmx.colour = (unknown key)", 0), 0u);
  EXPECT_EQ(refusal(edited("ai: myDAQ1/ai0", "ai: myDAQ1")).rfind("daqmx.channels.phi1.ai = myDAQ1: must be a physical channel", 0), 0u);
  EXPECT_EQ(refusal(edited("ai: myDAQ1/ai1", "ai: myDAQ1/ai0")).rfind("daqmx.channels.phi2.ai = myDAQ1/ai0: is already used", 0), 0u);
  EXPECT_EQ(refusal(edited("closed_level: high", "closed_level: up")).rfind("daqmx.interlock.closed_level = up: must be high or low", 0), 0u);
  EXPECT_EQ(refusal(edited("loop_rate_Hz: 200", "loop_rate_Hz: 300")).rfind("daqmx.loop_rate_Hz = 300: the sample rate", 0), 0u);
  EXPECT_EQ(refusal(edited("sample_rate_Hz: 200000", "sample_rate_Hz: fast")).rfind("daqmx.sample_rate_Hz = fast: must be a number", 0), 0u);
  EXPECT_EQ(refusal(edited("line: myDAQ1/port0/line1", "line: myDAQ1/port0/line0")).rfind("daqmx.hv_enable.line = myDAQ1/port0/line0: is the interlock's line too", 0), 0u);
  EXPECT_EQ(refusal("rig: {}\n").rfind("daqmx = (missing)", 0), 0u);
}

TEST(DaqmxConfig, AnAnalogLineOfTheWrongKindIsNamedWhereItWasWritten) {
  // Regression (an outside test): these named another channel's key, "already used by another channel".
  auto e = refusal(edited("ai: myDAQ1/ai0", "ai: myDAQ1/ao1"));
  EXPECT_EQ(e.rfind("daqmx.channels.phi1.ai = myDAQ1/ao1: is an analog output line", 0), 0u) << e;
  e = refusal(edited("ai: myDAQ1/ai0", "ai: myDAQ1/ao0"));
  EXPECT_EQ(e.rfind("daqmx.channels.phi1.ai = myDAQ1/ao0: is an analog output line", 0), 0u) << e;
  e = refusal(edited("ao: myDAQ2/ao1", "ao: myDAQ2/ai1"));
  EXPECT_EQ(e.rfind("daqmx.channels.theta2.ao = myDAQ2/ai1: is an analog input line", 0), 0u) << e;
  e = refusal(edited("ao: myDAQ2/ao1", "ao: myDAQ2/port0/line3"));
  EXPECT_EQ(e.rfind("daqmx.channels.theta2.ao = myDAQ2/port0/line3: must be an analog output line", 0), 0u) << e;
}

TEST(DaqmxConfig, ADigitalLineMustBeNamedAsOne) {
  // Regression (an outside test): an AI-style or port-less name reached DAQmxCreateDIChan.
  for (const char* bad : {"myDAQ1/line0", "myDAQ1/prt0/line0", "myDAQ1/port0", "myDAQ1/port0/line", "myDAQ1/port0/line0x"}) {
    const auto e = refusal(edited("line: myDAQ1/port0/line0", std::string("line: ") + bad));
    EXPECT_EQ(e.rfind(std::string("daqmx.interlock.line = ") + bad + ": must be a digital line DEVICE/portN/lineM", 0), 0u) << e;
    const auto h = refusal(edited("line: myDAQ1/port0/line1", std::string("line: ") + bad));
    EXPECT_EQ(h.rfind(std::string("daqmx.hv_enable.line = ") + bad + ": must be a digital line", 0), 0u) << h;
  }
  EXPECT_EQ(refusal(edited("line: myDAQ1/port0/line1", "line: myDAQ2/port1/line3")), "");
}

TEST(DaqmxConfig, TheSlipBoundIsParsedAndMustLieBelowTheSkewFault) {
  EXPECT_EQ(parse_daqmx_config_text(paper_rig_text()).slip_skew_samples, 2);
  EXPECT_EQ(parse_daqmx_config_text(edited("slip_skew_samples: 2", "slip_skew_samples: 5")).slip_skew_samples, 5);
  // Slips that held the skew at the fault's bound would fault on drift alone.
  const auto m = refusal(edited("slip_skew_samples: 2", "slip_skew_samples: 200"));
  EXPECT_EQ(m.rfind("daqmx.slip_skew_samples = 200: must be below daqmx.max_skew_samples = 200", 0), 0u) << m;
  EXPECT_EQ(refusal(edited("slip_skew_samples: 2", "slip_skew_samples: 0")).rfind("daqmx.slip_skew_samples = 0: must be in [1", 0), 0u);
  EXPECT_EQ(refusal(edited("slip_skew_samples: 2", "slip_skew_samples: 2.5")).rfind("daqmx.slip_skew_samples = 2.5: must be a whole number", 0), 0u);
}

}  // namespace
