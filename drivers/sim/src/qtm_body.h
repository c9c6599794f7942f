#pragma once
// The simulated QTM's one rigid body, shared by its parameter replies (qtm_parameters.cpp) and
// its frames (qtm_server.cpp).

namespace hasel::drivers::sim::qtm_body {

/// The body's markers in its own frame (the 6D settings' Points, the 3D labels, the 3D components).
inline constexpr double kPoints_mm[3][3] = {{0, 0, 10}, {10, 0, 0}, {0, 10, 0}};

}  // namespace hasel::drivers::sim::qtm_body
