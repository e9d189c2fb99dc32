// Progress of running tool requests, thinned and handed to the session's watchers.
#ifndef SCANCLEAN_SERVER_SERVICE_PROGRESS_H_
#define SCANCLEAN_SERVER_SERVICE_PROGRESS_H_

#include <cstdint>
#include <string>

#include "server/core/interrupter.h"
#include "server/service/service_core.h"

namespace scanclean::service {

// Progress of one running tool request, for the session's watchers. Reports (from the tool
// thread or its parallel workers) are clamped to [0, 1], kept non-decreasing per stage and
// thinned to one per `progress_min_interval` unless the fraction advanced by
// `progress_min_step`, a stage changed or the stage completed. A report that races another
// one being published is dropped: the sink never waits for a lock and never for the network.
// Watchers keep only the latest event (coalesced) and drop it when the next delta arrives.
Interrupter::ProgressSink MakeProgressSink(ServiceCore* core, std::string session_id,
                                           std::uint64_t request_id, std::string tool);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_PROGRESS_H_
