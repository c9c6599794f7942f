#pragma once
// GET /metrics: Prometheus text format (version 0.0.4), for monitoring many rigs (docs/WEB.md).
#include <cstddef>
#include <string>

#include "feed.h"
#include "upstream.h"

namespace hasel::web {

/// A scrape shoulderd answered (GetInfo with the scrape's token).
std::string metrics_text(const pb::RigInfo& info, const Feed::Stats& feed, std::size_t viewers);

/// A scrape shoulderd refused or could not answer: hasel_up 0 and why, and nothing from the
/// gateway's feed either (the feed is for accepted tokens only).
std::string metrics_refused(const grpc::Status& st);

}  // namespace hasel::web
