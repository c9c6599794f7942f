// The software version of every hasel-shoulder program: the one generated at configure time from
// `git describe` (cmake/HaselVersion.cmake; docs/DEPLOY.md, "Versions and releases").
#pragma once

#include <string_view>

namespace hasel {

/// "0.15.0" on the tag v0.15.0, "0.15.0-3-g1a2b3c4[-dirty]" after it, the CMakeLists.txt version
/// without git. What `--version` prints and GetInfo's software_version carries.
std::string_view version() noexcept;

}  // namespace hasel
