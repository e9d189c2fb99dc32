#include "server/service/progress.h"

#include <algorithm>
#include <chrono>
#include <memory>
#include <mutex>
#include <string_view>
#include <utility>

#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::service {
namespace {

// Thinning state of one request's progress (see MakeProgressSink).
struct ProgressThrottle {
  ServiceCore* core = nullptr;
  std::string session_id;
  std::uint64_t request_id = 0;
  std::string tool;
  std::chrono::steady_clock::duration min_interval{};
  double min_step = 0.0;

  std::mutex mu;  // only ever try-locked
  std::string stage;
  double fraction = -1.0;  // last published fraction of `stage`
  std::chrono::steady_clock::time_point published{};

  void Report(std::string_view report_stage, double report_fraction) {
    if (!(report_fraction >= 0.0)) report_fraction = 0.0;  // also NaN
    report_fraction = std::min(report_fraction, 1.0);
    std::unique_lock<std::mutex> lock(mu, std::try_to_lock);
    if (!lock.owns_lock()) return;  // another report is being published: drop this one
    const auto now = std::chrono::steady_clock::now();
    const bool new_stage = report_stage != stage;
    if (!new_stage) {
      if (report_fraction <= fraction) return;  // late or repeated report
      const bool done = report_fraction >= 1.0;
      if (!done && report_fraction - fraction < min_step && now - published < min_interval) {
        return;
      }
    } else {
      stage.assign(report_stage.data(), report_stage.size());
    }
    fraction = report_fraction;
    published = now;
    v1::ProgressEvent event;
    event.set_request_id(request_id);
    event.set_tool(tool);
    event.set_stage(stage);
    event.set_fraction(report_fraction);
    core->counters().progress_events.fetch_add(1, std::memory_order_relaxed);
    PublishProgress(core->watchers(), session_id, event);
  }
};

}  // namespace

Interrupter::ProgressSink MakeProgressSink(ServiceCore* core, std::string session_id,
                                           std::uint64_t request_id, std::string tool) {
  auto throttle = std::make_shared<ProgressThrottle>();
  throttle->core = core;
  throttle->session_id = std::move(session_id);
  throttle->request_id = request_id;
  throttle->tool = std::move(tool);
  throttle->min_interval = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double, std::milli>(
          std::max(0.0, core->options().progress_min_interval_ms)));
  throttle->min_step = std::max(0.0, core->options().progress_min_step);
  return [throttle](std::string_view stage, double fraction) { throttle->Report(stage, fraction); };
}

}  // namespace scanclean::service
