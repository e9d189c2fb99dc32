#include "server/service/metrics.h"

#include <cstdint>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"
#include "server/core/memory.h"
#include "server/service/service_core.h"

namespace scanclean::service {
namespace {

// One metric family: its HELP and TYPE lines, then its samples.
class Writer {
 public:
  void Family(absl::string_view name, absl::string_view type, absl::string_view help) {
    absl::StrAppend(&out_, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type, "\n");
  }
  void Sample(absl::string_view name, double value, absl::string_view labels = {}) {
    absl::StrAppend(&out_, name, labels.empty() ? "" : "{", labels, labels.empty() ? "" : "}", " ",
                    absl::StrFormat("%.9g", value), "\n");
  }
  void Scalar(absl::string_view name, absl::string_view type, absl::string_view help,
              double value) {
    Family(name, type, help);
    Sample(name, value);
  }
  void Summary(absl::string_view name, absl::string_view help, const LatencyWindow& window) {
    const LatencyWindow::Summary s = window.Summarize();
    Family(name, "summary", help);
    Sample(name, s.p50, "quantile=\"0.5\"");
    Sample(name, s.p99, "quantile=\"0.99\"");
    Sample(absl::StrCat(name, "_sum"), s.sum);
    Sample(absl::StrCat(name, "_count"), static_cast<double>(s.count));
  }
  std::string Take() { return std::move(out_); }

 private:
  std::string out_;
};

// A label value with \, " and newlines escaped, as the format asks.
std::string LabelValue(absl::string_view v) {
  std::string out;
  for (char c : v) {
    if (c == '\\' || c == '"') out.push_back('\\');
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out.push_back(c);
  }
  return out;
}

}  // namespace

std::string RenderMetrics(ServiceCore& core) {
  Writer w;
  const ServiceStats stats = core.Stats();
  ServiceCounters& counters = core.counters();
  w.Scalar("scanclean_edits_total", "counter",
           "Tool requests, undos and redos answered OK (those that changed nothing included).",
           static_cast<double>(stats.edits));
  w.Summary("scanclean_edit_seconds",
            "Time of an edit in its session (the tool, applying it, storing it); "
            "quantiles over the last 4096 edits.",
            counters.edit_seconds);
  w.Scalar("scanclean_watchers", "gauge", "Open Watch streams.",
           static_cast<double>(stats.watchers));
  w.Summary("scanclean_watch_delivery_seconds",
            "From the commit of a delta until a watcher's stream has written it, per watcher "
            "and delta; quantiles over the last 4096.",
            counters.watch_delivery_seconds);
  w.Scalar("scanclean_watch_queued_bytes", "gauge", "Delta bytes queued for watchers, unsent.",
           static_cast<double>(stats.watch_queued_bytes));
  w.Scalar("scanclean_watch_queued_peak_bytes", "gauge",
           "The most delta bytes ever queued for watchers at once.",
           static_cast<double>(stats.watch_queued_peak_bytes));
  w.Scalar("scanclean_watch_resyncs_total", "counter",
           "Resync events sent to watchers that fell behind.", static_cast<double>(stats.resyncs));
  w.Scalar("scanclean_progress_events_total", "counter", "Progress events of running tools.",
           static_cast<double>(stats.progress_events));
  w.Scalar("scanclean_presence_updates_total", "counter", "UpdatePresence calls accepted.",
           static_cast<double>(stats.presence_updates));
  w.Scalar("scanclean_outlier_classifications_total", "counter",
           "Outlier classifications that searched neighbours.",
           static_cast<double>(stats.outlier_classifications));
  w.Scalar("scanclean_outlier_scores_reused_total", "counter",
           "Outlier classifications answered from a session's cached scores.",
           static_cast<double>(stats.outlier_scores_reused));

  const MemoryBudget* budget = core.options().memory_budget;
  w.Scalar("scanclean_memory_budget_limit_bytes", "gauge",
           "The memory budget (--max-memory-mib); 0: none.",
           budget != nullptr ? static_cast<double>(budget->limit_bytes()) : 0.0);
  w.Scalar("scanclean_memory_budget_used_bytes", "gauge", "Bytes reserved from the budget now.",
           budget != nullptr ? static_cast<double>(budget->used_bytes()) : 0.0);
  w.Scalar("scanclean_memory_budget_peak_bytes", "gauge",
           "The most bytes ever reserved from the budget at once.",
           budget != nullptr ? static_cast<double>(budget->peak_bytes()) : 0.0);
  w.Scalar("scanclean_memory_budget_refusals_total", "counter",
           "Reservations refused (answered RESOURCE_EXHAUSTED).",
           budget != nullptr ? static_cast<double>(budget->refusals()) : 0.0);
  w.Scalar("scanclean_process_resident_bytes", "gauge", "Resident memory of the process.",
           static_cast<double>(ResidentMemoryBytes()));

  if (core.manager() != nullptr) {
    const std::vector<SessionSummary> sessions = core.manager()->List();
    w.Scalar("scanclean_sessions", "gauge", "Sessions in the store.",
             static_cast<double>(sessions.size()));
    std::size_t damaged = 0;
    for (const SessionSummary& s : sessions) damaged += s.damage.empty() ? 0 : 1;
    w.Scalar("scanclean_sessions_damaged", "gauge",
             "Sessions the store cannot serve (they answer DATA_LOSS; ListSessions says why).",
             static_cast<double>(damaged));
    w.Family("scanclean_session_points", "gauge", "Live points of a session, by id.");
    for (const SessionSummary& s : sessions) {
      w.Sample("scanclean_session_points", static_cast<double>(s.points),
               absl::StrCat("session=\"", LabelValue(s.id), "\""));
    }
    w.Family("scanclean_session_version", "gauge", "Version of a session, by id.");
    for (const SessionSummary& s : sessions) {
      w.Sample("scanclean_session_version", static_cast<double>(s.version),
               absl::StrCat("session=\"", LabelValue(s.id), "\""));
    }
  }
  return w.Take();
}

}  // namespace scanclean::service
