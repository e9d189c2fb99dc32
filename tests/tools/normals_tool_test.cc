#include "server/tools/normals_tool.h"

#include <gtest/gtest.h>

#include <random>

#include "server/tools/registry.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::ViewFixture;

// z = noise over a 40 x 40 grid of spacing 0.1.
PointSet NoisyPlane(float noise, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> n(0.0f, 1.0f);
  PointSet set;
  for (int i = 0; i < 40; ++i) {
    for (int j = 0; j < 40; ++j) set.Add({0.1f * i, 0.1f * j, noise * n(rng)});
  }
  return set;
}

// Points on a unit sphere (Fibonacci spiral), centred at `center`.
PointSet Sphere(int n, const Eigen::Vector3f& center) {
  PointSet set;
  const float golden = 3.14159265f * (3.0f - std::sqrt(5.0f));
  for (int i = 0; i < n; ++i) {
    const float z = 1.0f - 2.0f * (i + 0.5f) / n;
    const float r = std::sqrt(1.0f - z * z);
    set.Add(center + Eigen::Vector3f(r * std::cos(golden * i), r * std::sin(golden * i), z));
  }
  return set;
}

std::vector<Slot> AllSlots(const ViewFixture& f) { return ResolveScope(f.view(), ToolScope{}); }

TEST(NormalsToolTest, PlaneNormalsFaceTheViewpointAndTheColumnIsAdded) {
  ViewFixture f(NoisyPlane(0.002f, 1));
  ASSERT_FALSE(f.points.has_normals());
  NormalsToolOptions options;
  options.viewpoint = Eigen::Vector3d(2, 2, 10);
  absl::StatusOr<Edit> edit = RecomputeNormals(f.view(), AllSlots(f), options);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(edit->add_columns, static_cast<unsigned>(kNormalColumn));
  ASSERT_EQ(edit->changed.size(), f.points.size());
  ASSERT_EQ(edit->changed.normals.size(), f.points.size());
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    EXPECT_GT(edit->changed.normals[i].z(), 0.99f) << i;
    EXPECT_EQ(edit->changed.positions[i],
              f.points.positions()[f.points.SlotOf(edit->changed.ids[i])]);
  }
  // Applying it gives the session the column.
  PointSet after = f.points;
  absl::StatusOr<Delta> delta = MakeDelta(after, *edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  ASSERT_TRUE(ApplyDelta(*delta, &after).ok());
  EXPECT_TRUE(after.has_normals());

  // With the viewpoint below, the normals flip; the column now exists, so none is added.
  ViewFixture g(std::move(after));
  options.viewpoint = Eigen::Vector3d(2, 2, -10);
  edit = RecomputeNormals(g.view(), AllSlots(g), options);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->add_columns, 0u);
  for (const Eigen::Vector3f& n : edit->changed.normals) EXPECT_LT(n.z(), -0.99f);
}

TEST(NormalsToolTest, SphereNormalsAreRadial) {
  const Eigen::Vector3f center(1, 2, 3);
  ViewFixture f(Sphere(2000, center));
  absl::StatusOr<ToolRequest> request =
      ParseToolStep("normals k=12 viewpoint=1,2,3");  // towards the centre: inward
  ASSERT_TRUE(request.ok()) << request.status();
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->changed.size(), 2000u);
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const Eigen::Vector3f radial = (edit->changed.positions[i] - center).normalized();
    EXPECT_LT(edit->changed.normals[i].dot(radial), -0.98f) << i;
  }
}

TEST(NormalsToolTest, BrushScopeChangesOnlyPointsInside) {
  ViewFixture f(NoisyPlane(0.0f, 2));
  absl::StatusOr<ToolRequest> request = ParseToolStep("normals brush=box:1,1,0,0.25,0.25,1");
  ASSERT_TRUE(request.ok());
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->changed.size(), 25u);  // 5 x 5 grid points within 0.25 of (1, 1)
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const Eigen::Vector3f p = edit->changed.positions[i];
    EXPECT_LE(std::abs(p.x() - 1.0f), 0.25f + 1e-6f);
    EXPECT_LE(std::abs(p.y() - 1.0f), 0.25f + 1e-6f);
  }
}

TEST(NormalsToolTest, EdgeCases) {
  ViewFixture empty((PointSet()));
  absl::StatusOr<Edit> edit = RecomputeNormals(empty.view(), {}, NormalsToolOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());

  PointSet one;
  one.Add({1, 1, 1});
  ViewFixture single(std::move(one));
  edit = RecomputeNormals(single.view(), AllSlots(single), NormalsToolOptions{});
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->changed.normals.size(), 1u);
  EXPECT_TRUE(edit->changed.normals[0].allFinite());
  EXPECT_NEAR(edit->changed.normals[0].norm(), 1.0f, 1e-5f);

  PointSet dup;
  for (int i = 0; i < 10; ++i) dup.Add({0, 0, 0});
  ViewFixture duplicates(std::move(dup));
  edit = RecomputeNormals(duplicates.view(), AllSlots(duplicates), NormalsToolOptions{});
  ASSERT_TRUE(edit.ok());
  for (const auto& n : edit->changed.normals) EXPECT_TRUE(n.allFinite());
}

TEST(NormalsToolTest, InvalidOptions) {
  NormalsToolOptions options;
  options.k = 2;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.k = 257;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.k = 16;
  options.threads = -1;
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  options.threads = 0;
  options.viewpoint = Eigen::Vector3d(0, std::nan(""), 0);
  EXPECT_EQ(Validate(options).code(), absl::StatusCode::kInvalidArgument);
  ViewFixture f(NoisyPlane(0.0f, 3));
  EXPECT_EQ(RecomputeNormals(f.view(), AllSlots(f), options).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(NormalsToolTest, DeterministicAndThreadIndependent) {
  ViewFixture f(NoisyPlane(0.01f, 4));
  NormalsToolOptions one;
  one.threads = 1;
  NormalsToolOptions many;
  many.threads = 4;
  absl::StatusOr<Edit> a = RecomputeNormals(f.view(), AllSlots(f), one);
  absl::StatusOr<Edit> b = RecomputeNormals(f.view(), AllSlots(f), many);
  absl::StatusOr<Edit> c = RecomputeNormals(f.view(), AllSlots(f), many);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ(a->changed.ids, b->changed.ids);
  EXPECT_EQ(a->changed.normals, b->changed.normals);
  EXPECT_EQ(b->changed.normals, c->changed.normals);
}

TEST(NormalsToolTest, PreCancelledReturnsCancelled) {
  ViewFixture f(NoisyPlane(0.0f, 5));
  const PointSet before = f.points;
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(
      RecomputeNormals(f.view(), AllSlots(f), NormalsToolOptions{}, &interrupter).status().code(),
      absl::StatusCode::kCancelled);
  EXPECT_TRUE(SamePoints(before, f.points));
  EXPECT_FALSE(f.points.has_normals());
}

TEST(NormalsToolTest, OtherAttributesAndIdsAreKept) {
  PointSet set = NoisyPlane(0.0f, 6);
  set.EnableColors();
  for (Slot s = 0; s < set.slot_count(); ++s)
    set.mutable_colors()[s] = Rgba{10, 20, static_cast<std::uint8_t>(s % 256), 255};
  ViewFixture f(std::move(set));
  absl::StatusOr<Edit> edit = RecomputeNormals(f.view(), AllSlots(f), NormalsToolOptions{});
  ASSERT_TRUE(edit.ok());
  PointSet after = f.points;
  absl::StatusOr<Delta> delta = MakeDelta(after, *edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  ASSERT_TRUE(ApplyDelta(*delta, &after).ok());
  EXPECT_EQ(after.LiveIds(), f.points.LiveIds());
  for (Slot s = 0; s < after.slot_count(); ++s) {
    EXPECT_EQ(after.colors()[s], f.points.colors()[s]);
    EXPECT_EQ(after.positions()[s], f.points.positions()[s]);
  }
}

}  // namespace
}  // namespace scanclean
