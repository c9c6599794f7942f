#pragma once
// The four muscles, in the paper's order (Section II-A "Terminology"): phi1, phi2, theta1, theta2.
#include <array>
#include <cstddef>
#include <string_view>

namespace hasel {

inline constexpr std::size_t kNumChannels = 4;

enum class Channel : std::size_t { kPhi1 = 0, kPhi2 = 1, kTheta1 = 2, kTheta2 = 3 };

inline constexpr std::array<std::string_view, kNumChannels> kChannelNames = {"phi1", "phi2", "theta1",
                                                                             "theta2"};

/// One value per channel, in channel order.
using PerChannel = std::array<double, kNumChannels>;

}  // namespace hasel
