#include "hasel/control/pid.h"

namespace hasel::control {

PaperGainSet table_ii_gains(PaperRun run) {
  // [P] Table II: Kp, Ki x 1e-3, Kd per HASEL (phi1, phi2, theta1, theta2).
  auto make = [](std::array<double, 4> kp, std::array<double, 4> ki_e3, std::array<double, 4> kd) {
    PaperGainSet s;
    for (std::size_t i = 0; i < kNumChannels; ++i) s.gains[i] = {kp[i], ki_e3[i] * 1e-3, kd[i]};
    return s;
  };
  switch (run) {
    case PaperRun::kLemniscateSelfSensing: return make({0.3, 0.75, 0.95, 0.85}, {1, 2, 2, 2}, {0, 0, 0, 0});
    case PaperRun::kLemniscateMocap: return make({0.4, 0.85, 1.05, 0.95}, {2, 3, 3, 3}, {0.5, 1, 1, 1});
    case PaperRun::kStarSelfSensing: return make({0.45, 0.85, 0.8, 0.90}, {1, 2, 2, 2}, {0, 0, 0, 0});
    case PaperRun::kStarMocap: return make({0.45, 0.95, 0.9, 0.95}, {1, 2, 2, 2}, {0.5, 1, 1, 1});
  }
  return {};
}

}  // namespace hasel::control
