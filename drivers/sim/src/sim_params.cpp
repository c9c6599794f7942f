#include "hasel/drivers/sim/sim_params.h"

#include <algorithm>
#include <cmath>

#include "hasel/common/error.h"
#include "hasel/common/rng.h"

namespace hasel::drivers::sim {

void fit_to_table_i(HaselParams& p, const TableIRow& row) {
  const double F1 = kTableILightLoad_kg * kGravity_m_per_s2;
  const double F2 = kTableIHeavyLoad_kg * kGravity_m_per_s2;
  // The laser reads the displacement from the unactuated pose, where the film is already stretched
  // by F / k_stretch; take that out before fitting the straight line q = q_free (1 - F / F_block).
  const double q1 = row.displacement_14g_mm - F1 / p.k_stretch_N_per_mm;
  const double q2 = row.displacement_34g_mm - F2 / p.k_stretch_N_per_mm;
  const double slope_mm_per_N = (q1 - q2) / (F2 - F1);
  require(slope_mm_per_N > 0.0, std::string("table_i.") + row.actuator, slope_mm_per_N,
          "displacement must fall with load");
  p.name = row.actuator;
  p.q_free_5kV_mm = q1 + slope_mm_per_N * F1;
  p.F_block_5kV_N = p.q_free_5kV_mm / slope_mm_per_N;
}

namespace {

/// Another copy of the paper's rig (issue 13, "a rig per seed"): each HASEL, tendon and the joint
/// drawn within the tolerances docs/SIMULATED_RIG.md ("A rig per seed") documents. Truncated at
/// 2 sigma, so every draw lies inside the plausible range of the sim.plant overrides.
void draw_plausible_rig(SimRigParams& p, std::uint64_t seed) {
  Rng rng = Rng(seed ^ 0x816B).fork(7);  // its own stream: the sensing draws of SimRig are unchanged
  const auto t = [&rng] { return std::clamp(rng.normal(), -2.0, 2.0); };
  for (std::size_t i = 0; i < kNumChannels; ++i) {
    auto& h = p.hasel[i];
    h.q_free_5kV_mm *= 1.0 + 0.03 * t();   // [T1] 1.2 % across one batch; [A] 3 % between batches
    h.F_block_5kV_N *= 1.0 + 0.07 * t();   // [A] film thickness and pouch geometry
    h.tau_s *= 1.0 + 0.2 * t();            // [A] oil viscosity, channel width: 6-14 ms
    h.C_parasitic_pF *= 1.0 + 0.2 * t();   // [A] lead length and routing
    p.joint.slack_mm[i] += 0.2 * t();      // [A] the lead screw set by hand to ~q_t, +-0.4 mm
  }
  p.joint.damping_N_m_s_per_rad *= std::exp(0.3 * t());  // [A] the bearing, greased or dry
}

}  // namespace

SimRigParams SimRigParams::paper_defaults(std::uint64_t seed) {
  SimRigParams p;
  p.seed = seed;
  for (std::size_t i = 0; i < kNumChannels; ++i) fit_to_table_i(p.hasel[i], kTableI[i]);
  // [P] "Experimental Setup": H_phi1 on a Trek 20/20C (2000 V/V), one Trek 610E and two PolyK
  // PK-HVA10005 at 1000 V/V. Ceilings are the amplifiers' own ([DS]: 20 kV, 10 kV, 10 kV).
  p.amplifier[0] = {"Trek 20/20C", 2000.0, 20.0, 300.0, 500.0, 10.0};
  p.amplifier[1] = {"Trek 610E", 1000.0, 10.0, 300.0, 500.0, 10.0};
  p.amplifier[2] = {"PolyK PK-HVA10005", 1000.0, 10.0, 300.0, 500.0, 10.0};
  p.amplifier[3] = {"PolyK PK-HVA10005", 1000.0, 10.0, 300.0, 500.0, 10.0};
  // Seed 1 is the rig fitted to Table I; every other seed another plausible copy of it. Before
  // (issue 13), a seed changed only the sensing noise and the pouches' fabrication spread, so "five
  // seeds" said nothing about how the mechanics vary.
  if (seed != 1) draw_plausible_rig(p, seed);
  return p;
}

}  // namespace hasel::drivers::sim
