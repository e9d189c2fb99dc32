// The viewer's panels without the window: tool forms built from a ListTools description and
// the outlier slider's cut on transported scores.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "client/viewer/outlier_cut.h"
#include "client/viewer/tool_form.h"
#include "server/core/scores.h"

namespace scanclean::viewer {
namespace {

v1::ToolDescription Smoother() {
  v1::ToolDescription d;
  d.set_name("smooth");
  v1::ToolParam* alpha = d.add_params();
  alpha->set_name("alpha");
  alpha->set_type(v1::PARAM_TYPE_REAL);
  alpha->set_default_value("1");
  alpha->set_min(-2);
  alpha->set_max(2);
  v1::ToolParam* h = d.add_params();
  h->set_name("h");
  h->set_type(v1::PARAM_TYPE_REAL);
  h->set_default_value("auto");
  h->set_auto_default(true);
  h->set_min(0);
  v1::ToolParam* radius = d.add_params();
  radius->set_name("radius_factor");
  radius->set_type(v1::PARAM_TYPE_REAL);
  radius->set_min(0);
  radius->set_min_exclusive(true);
  radius->set_max(10);
  v1::ToolParam* scope = d.add_params();
  scope->set_name("scope");
  scope->set_type(v1::PARAM_TYPE_CHOICE);
  scope->set_default_value("all");
  return d;
}

TEST(ToolFormTest, OnlyGivenParametersAreSent) {
  ToolForm form(Smoother());
  EXPECT_EQ(form.name(), "smooth");
  ASSERT_EQ(form.fields().size(), 4u);
  EXPECT_TRUE(form.Params().empty());  // the tool's defaults (and autos) apply
  ASSERT_TRUE(form.Set("alpha", "0.5").ok());
  ASSERT_TRUE(form.Set("h", "0.01").ok());
  ASSERT_TRUE(form.Set("scope", "selection").ok());  // the panel's scope sets that
  EXPECT_EQ(form.Params(), (client::SessionHandle::Params{{"alpha", "0.5"}, {"h", "0.01"}}));
  ASSERT_TRUE(form.Set("h", "auto").ok());  // back to auto
  ASSERT_TRUE(form.Set("alpha", "").ok());
  EXPECT_TRUE(form.Params().empty());
  EXPECT_EQ(form.Find("alpha")->value, "1");
  EXPECT_EQ(form.Set("beta", "1").code(), absl::StatusCode::kNotFound);
}

TEST(ToolFormTest, NumbersForWidgetsStayWithinTheBounds) {
  ToolForm form(Smoother());
  EXPECT_DOUBLE_EQ(ToolForm::Number(*form.Find("alpha"), 1e-6), 1.0);  // the default
  ASSERT_TRUE(form.Set("alpha", "7").ok());
  EXPECT_DOUBLE_EQ(ToolForm::Number(*form.Find("alpha"), 1e-6), 2.0);
  EXPECT_DOUBLE_EQ(ToolForm::Number(*form.Find("h"), 1e-6), 0.0);  // "auto": the lower bound
  // An exclusive bound is moved inside by the step.
  EXPECT_DOUBLE_EQ(ToolForm::Number(*form.Find("radius_factor"), 0.25), 0.25);
  EXPECT_TRUE(IsScopeParam(form.Find("scope")->param));
  EXPECT_FALSE(IsScopeParam(form.Find("h")->param));
}

TEST(OutlierCutTest, SnappedThresholdsCutFloatAndTransportedScoresAlike) {
  // Scores that are exactly nice values (a weight of 0.9 times a criterion of 1 in max mode)
  // and scores spread around them, as floats.
  std::vector<float> scores = {0.9f, 0.5f, 0.25f, 0.85f, 1.0f, 0.0f};
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int i = 0; i < 20000; ++i) scores.push_back(u(rng));
  for (float s : {0.9f, 0.5f, 0.85f}) {
    float x = s;
    for (int i = 0; i < 64; ++i) {  // the floats next to the nice values
      scores.push_back(x = std::nextafter(x, 2.0f));
      scores.push_back(std::nextafter(s, -1.0f) - static_cast<float>(i) * 1e-8f);
    }
  }
  const std::vector<std::uint16_t> q = QuantizeScores(scores);
  for (double t : {0.9, 0.5, 0.85, 0.25, 0.123456, 0.0, 1.0}) {
    const double snapped = SnapThreshold(t);
    EXPECT_LE(std::abs(snapped - t), 0.5 / 65535 + 1e-7) << t;
    const float tf = static_cast<float>(snapped);
    int differ = 0;
    for (std::size_t i = 0; i < scores.size(); ++i) {
      differ += (scores[i] > tf) != (DequantizeScore(q[i]) > tf) ? 1 : 0;
    }
    EXPECT_EQ(differ, 0) << "threshold " << t << " snapped to " << snapped;
  }
}

TEST(OutlierCutTest, PreviewIdsFollowTheToolsRules) {
  client::OutlierPreview preview;
  preview.ids = {7, 3, 9, 1, 4};
  const std::vector<float> combined = {0.2f, 0.95f, 0.95f, 0.5f, 0.91f};
  preview.combined = QuantizeScores(combined);
  OutlierCut cut{false, SnapThreshold(0.9)};
  EXPECT_EQ(PreviewIds(preview, cut), (std::vector<PointId>{3, 4, 9}));
  cut = OutlierCut{true, 40.0};  // two of five: the highest scores, ties by lower id
  EXPECT_EQ(PreviewIds(preview, cut), (std::vector<PointId>{3, 9}));
  cut.value = 20.0;  // one: of the tie 0.95, the lower id
  EXPECT_EQ(PreviewIds(preview, cut), (std::vector<PointId>{3}));
  EXPECT_EQ(cut.key(), "percent");
}

}  // namespace
}  // namespace scanclean::viewer
