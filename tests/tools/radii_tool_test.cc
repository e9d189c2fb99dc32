#include "server/tools/radii_tool.h"

#include <gtest/gtest.h>

#include <cmath>

#include "server/tools/registry.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::ViewFixture;

// A square grid of spacing `h` in the z = 0 plane.
PointSet Grid(int n, float h) {
  PointSet set;
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) set.Add({h * i, h * j, 0.0f});
  }
  return set;
}

std::vector<Slot> AllSlots(const ViewFixture& f) { return ResolveScope(f.view(), ToolScope{}); }

// On a square grid with k = 8 an interior point has 4 neighbours at h and 4 at sqrt(2) h:
// r = scale * (1 + sqrt(2)) / 2 * h.
TEST(RadiiToolTest, GridRadiiMatchTheSpacing) {
  const float h = 0.05f;
  ViewFixture f(Grid(20, h));
  RadiiToolOptions options;
  options.scale = 2.0f;
  absl::StatusOr<Edit> edit = RecomputeSplatRadii(f.view(), AllSlots(f), options);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(edit->add_columns, static_cast<unsigned>(kRadiusColumn));
  ASSERT_EQ(edit->changed.radii.size(), 400u);
  const float expected = 2.0f * (1.0f + std::sqrt(2.0f)) / 2.0f * h;
  int interior = 0;
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const Eigen::Vector3f p = edit->changed.positions[i];
    const bool inner =
        p.x() > 1.5f * h && p.y() > 1.5f * h && p.x() < 17.5f * h && p.y() < 17.5f * h;
    if (inner) {
      EXPECT_NEAR(edit->changed.radii[i], expected, 1e-4f);
      ++interior;
    }
    EXPECT_GT(edit->changed.radii[i], 0.0f);
  }
  EXPECT_EQ(interior, 16 * 16);
}

TEST(RadiiToolTest, BrushScopeAndExistingColumn) {
  PointSet set = Grid(10, 1.0f);
  set.EnableRadii();
  ViewFixture f(std::move(set));
  absl::StatusOr<ToolRequest> request = ParseToolStep("radii k=4 brush=box:5,5,0,1,1,1");
  ASSERT_TRUE(request.ok()) << request.status();
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(edit->add_columns, 0u);
  ASSERT_EQ(edit->changed.size(), 9u);
  for (float r : edit->changed.radii) EXPECT_NEAR(r, 1.0f, 1e-5f);  // 4 neighbours at h = 1
}

TEST(RadiiToolTest, EdgeCasesNeverGiveNaN) {
  PointSet one;
  one.Add({0, 0, 0});
  ViewFixture single(std::move(one));
  absl::StatusOr<Edit> edit =
      RecomputeSplatRadii(single.view(), AllSlots(single), RadiiToolOptions{});
  ASSERT_TRUE(edit.ok());
  ASSERT_EQ(edit->changed.radii.size(), 1u);
  EXPECT_TRUE(std::isfinite(edit->changed.radii[0]));

  PointSet dup;
  for (int i = 0; i < 5; ++i) dup.Add({1, 1, 1});
  dup.Add({2, 1, 1});
  ViewFixture duplicates(std::move(dup));
  edit = RecomputeSplatRadii(duplicates.view(), AllSlots(duplicates), RadiiToolOptions{});
  ASSERT_TRUE(edit.ok());
  for (float r : edit->changed.radii) EXPECT_TRUE(std::isfinite(r));

  ViewFixture empty((PointSet()));
  edit = RecomputeSplatRadii(empty.view(), {}, RadiiToolOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
}

TEST(RadiiToolTest, InvalidOptions) {
  RadiiToolOptions options;
  options.k = 0;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.k = 8;
  options.scale = 0.0f;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.scale = NAN;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.scale = 101.0f;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.scale = 1.0f;
  EXPECT_TRUE(Validate(options).ok());
}

TEST(RadiiToolTest, DeterministicAndCancellable) {
  ViewFixture f(Grid(30, 0.1f));
  RadiiToolOptions one;
  one.threads = 1;
  RadiiToolOptions many;
  many.threads = 3;
  absl::StatusOr<Edit> a = RecomputeSplatRadii(f.view(), AllSlots(f), one);
  absl::StatusOr<Edit> b = RecomputeSplatRadii(f.view(), AllSlots(f), many);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->changed.radii, b->changed.radii);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(RecomputeSplatRadii(f.view(), AllSlots(f), one, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_FALSE(f.points.has_radii());
}

}  // namespace
}  // namespace scanclean
