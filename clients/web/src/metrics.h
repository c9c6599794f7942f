#pragma once
// GET /metrics: Prometheus text format (version 0.0.4), for monitoring many rigs (docs/WEB.md).
#include <cstddef>
#include <string>

#include "feed.h"
#include "upstream.h"

namespace hasel::web {

/// info: GetInfo's answer, or null when shoulderd did not answer (then only the gateway's own
/// figures and hasel_up 0 are written).
std::string metrics_text(const pb::RigInfo* info, const Feed::Stats& feed, std::size_t viewers);

}  // namespace hasel::web
