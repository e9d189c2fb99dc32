// The metrics endpoint's text: the latency windows' quantiles and the exposition format.
#include "server/service/metrics.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <map>
#include <regex>
#include <sstream>
#include <string>

#include "server/core/memory_budget.h"
#include "server/service/latency_window.h"
#include "server/service/service_core.h"
#include "server/session/session_manager.h"

namespace scanclean::service {
namespace {

TEST(LatencyWindowTest, QuantilesAreNearestRanksOfTheLastSamples) {
  LatencyWindow window(100);
  EXPECT_EQ(window.Summarize().count, 0u);
  EXPECT_EQ(window.Summarize().p99, 0.0);
  for (int i = 100; i >= 1; --i) window.Add(i / 1000.0);  // 1..100 ms, in any order
  LatencyWindow::Summary s = window.Summarize();
  EXPECT_EQ(s.count, 100u);
  EXPECT_EQ(s.window, 100u);
  EXPECT_DOUBLE_EQ(s.p50, 0.050);
  EXPECT_DOUBLE_EQ(s.p99, 0.099);
  EXPECT_DOUBLE_EQ(s.max, 0.100);
  EXPECT_NEAR(s.sum, 5.050, 1e-12);
  // 100 more samples of 1 s: the window holds only them, the count and sum every sample.
  for (int i = 0; i < 100; ++i) window.Add(1.0);
  s = window.Summarize();
  EXPECT_EQ(s.count, 200u);
  EXPECT_EQ(s.window, 100u);
  EXPECT_DOUBLE_EQ(s.p50, 1.0);
  EXPECT_NEAR(s.sum, 105.050, 1e-9);
  // Nonsense counts as zero rather than poisoning the sum.
  window.Add(std::numeric_limits<double>::quiet_NaN());
  window.Add(-3.0);
  EXPECT_NEAR(window.Summarize().sum, 105.050, 1e-9);
}

// Every sample line of the text: name{labels} -> value.
std::map<std::string, double> Samples(const std::string& text) {
  std::map<std::string, double> out;
  std::istringstream in(text);
  std::string line;
  const std::regex sample(R"(^([a-z_]+(\{[a-z_]+="[^"]*"\})?) (\S+)$)");
  const std::regex comment(R"(^# (HELP|TYPE) [a-z_]+ .+$)");
  while (std::getline(in, line)) {
    std::smatch m;
    if (std::regex_match(line, m, sample)) {
      out[m[1]] = std::stod(m[3]);
    } else {
      EXPECT_TRUE(std::regex_match(line, comment)) << "not a metrics line: " << line;
    }
  }
  return out;
}

TEST(MetricsTest, TheTextHoldsTheCountersTheBudgetAndEverySession) {
  SessionManager::Options manager_options;  // in memory
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = SessionManager::Open(manager_options);
  ASSERT_TRUE(manager.ok()) << manager.status();
  MemoryBudget budget(64u << 20);
  ServiceOptions options;
  options.memory_budget = &budget;
  ServiceCore core(manager->get(), options);
  core.counters().edits = 3;
  core.counters().edit_seconds.Add(0.002);
  core.counters().edit_seconds.Add(0.004);
  core.counters().watch_delivery_seconds.Add(0.010);
  absl::StatusOr<MemoryReservation> held = budget.Reserve(1u << 20, "a test");
  ASSERT_TRUE(held.ok());
  PointSet points;
  for (int i = 0; i < 5; ++i) points.Add(Eigen::Vector3f(static_cast<float>(i), 0.0f, 0.0f));
  absl::StatusOr<std::shared_ptr<Session>> session =
      (*manager)->Create("metrics", std::move(points));
  ASSERT_TRUE(session.ok()) << session.status();

  const std::string text = RenderMetrics(core);
  const std::map<std::string, double> m = Samples(text);
  EXPECT_EQ(m.at("scanclean_edits_total"), 3.0);
  EXPECT_EQ(m.at("scanclean_edit_seconds_count"), 2.0);
  EXPECT_DOUBLE_EQ(m.at("scanclean_edit_seconds_sum"), 0.006);
  EXPECT_DOUBLE_EQ(m.at("scanclean_edit_seconds{quantile=\"0.5\"}"), 0.002);
  EXPECT_DOUBLE_EQ(m.at("scanclean_edit_seconds{quantile=\"0.99\"}"), 0.004);
  EXPECT_EQ(m.at("scanclean_watch_delivery_seconds_count"), 1.0);
  EXPECT_EQ(m.at("scanclean_watchers"), 0.0);
  EXPECT_EQ(m.at("scanclean_memory_budget_limit_bytes"), double{64u << 20});
  EXPECT_GE(m.at("scanclean_memory_budget_used_bytes"), double{1u << 20});
  EXPECT_EQ(m.at("scanclean_sessions"), 1.0);
  EXPECT_EQ(m.at("scanclean_sessions_damaged"), 0.0);
  const std::string label = "{session=\"" + (*session)->id() + "\"}";
  EXPECT_EQ(m.at("scanclean_session_points" + label), 5.0);
  EXPECT_EQ(m.at("scanclean_session_version" + label), 0.0);
  // Each family is announced once, before its samples.
  EXPECT_EQ(text.find("# TYPE scanclean_edit_seconds summary"),
            text.rfind("# TYPE scanclean_edit_seconds summary"));
  EXPECT_LT(text.find("# TYPE scanclean_session_points gauge"),
            text.find("scanclean_session_points{"));
}

}  // namespace
}  // namespace scanclean::service
