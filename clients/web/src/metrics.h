#pragma once
// GET /metrics: Prometheus text format (version 0.0.4), for monitoring many rigs (docs/WEB.md).
#include <cstddef>
#include <string>

#include "feed.h"
#include "upstream.h"

namespace hasel::web {

/// info: GetInfo's answer for the scrape's token; a scrape without one gets nothing but hasel_up 0
/// (server.cpp), so this is only called with an answer.
std::string metrics_text(const pb::RigInfo* info, const Feed::Stats& feed, std::size_t viewers);

}  // namespace hasel::web
