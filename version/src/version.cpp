#include "hasel/version/version.h"

#include "hasel_version_generated.h"

namespace hasel {

std::string_view version() noexcept { return HASEL_VERSION; }

}  // namespace hasel
