// The neighbourhood, noise floor and calibration that outlier classification chooses from the
// data (server/tools/outliers/scales.h, calibration.h; docs/tools/outliers.md).
#include "server/tools/outliers/scales.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "server/tools/outliers/calibration.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using outliers_internal::ChooseScales;
using outliers_internal::kMaxAutoSkip;
using outliers_internal::kMinAutoSkip;
using outliers_internal::kProfileLength;
using outliers_internal::SkipFromMates;
using outliers_internal::TightGroupMates;
using testing::ViewFixture;

std::vector<Slot> AllSlots(const ViewFixture& f) { return ResolveScope(f.view(), ToolScope{}); }

// A jittered grid of side x side points with the given spacing on z = 0, Gaussian noise of
// `noise` spacings along z; then `clusters` groups of `size` points (Gaussian, 0.5 spacing)
// hovering 4 spacings above it. Surface ids first.
PointSet PlaneWithClusters(int side, double noise, int clusters, int size, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  PointSet set;
  for (int y = 0; y < side; ++y) {
    for (int x = 0; x < side; ++x) {
      set.Add(
          Eigen::Vector3d(x + 0.3 * u(rng), y + 0.3 * u(rng), noise * gauss(rng)).cast<float>());
    }
  }
  for (int c = 0; c < clusters; ++c) {
    const Eigen::Vector3d centre(5 + (side - 10) * u(rng), 5 + (side - 10) * u(rng), 4.0);
    for (int j = 0; j < size; ++j) {
      set.Add((centre + 0.5 * Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng))).cast<float>());
    }
  }
  return set;
}

// --- 1. Analytic references -------------------------------------------------------------------

TEST(OutlierScalesTest, TightGroupOfAProfile) {
  // A surface profile: squared distances grow linearly with the rank (uniform density).
  std::vector<float> surface(kProfileLength);
  for (int j = 0; j < kProfileLength; ++j) surface[j] = static_cast<float>(j + 1);
  EXPECT_EQ(TightGroupMates(surface), 0);
  // Nine mates packed 20 times closer than the surface, then the surface.
  std::vector<float> group = surface;
  for (int j = 0; j < 9; ++j) group[j] = 0.05f * static_cast<float>(j + 1) / kProfileLength;
  for (int j = 9; j < kProfileLength; ++j) group[j] = 10.0f + static_cast<float>(j);
  EXPECT_EQ(TightGroupMates(group), 9);
  // Short profiles and a zero last distance (all duplicates) count no group.
  EXPECT_EQ(TightGroupMates(std::span<const float>(group).first(kProfileLength - 1)), 0);
  EXPECT_EQ(TightGroupMates(std::vector<float>(kProfileLength, 0.0f)), 0);
}

TEST(OutlierScalesTest, SkipFromMatesCoversTheLargestGroupsWithAMargin) {
  int q = -1;
  EXPECT_EQ(SkipFromMates(std::vector<int>(1000, 0), &q), kMinAutoSkip);
  EXPECT_EQ(q, 0);
  // Groups below the counted size do not count.
  EXPECT_EQ(SkipFromMates(std::vector<int>(1000, 3), &q), kMinAutoSkip);
  // 12 mates: skip ceil(1.5 * 12) = 18.
  std::vector<int> mates(1000, 0);
  std::fill(mates.begin(), mates.begin() + 300, 12);
  EXPECT_EQ(SkipFromMates(mates, &q), 18);
  EXPECT_EQ(q, 12);
  // One stray large group among 300 is above the quantile.
  mates[500] = 40;
  EXPECT_EQ(SkipFromMates(mates, &q), 18);
  // Large groups are capped.
  std::fill(mates.begin(), mates.begin() + 300, 40);
  EXPECT_EQ(SkipFromMates(mates, &q), kMaxAutoSkip);
}

// --- 2. Properties ------------------------------------------------------------------------------

TEST(OutlierScalesTest, SkipFromTheDataLooksPastTheClusters) {
  // 80 clusters of 14 points above a noisy plane: the skip covers them; the plane alone gets
  // the smallest automatic skip.
  ViewFixture with(PlaneWithClusters(120, 0.1, 80, 14, 3));
  absl::StatusOr<OutlierScales> s =
      ChooseScales(with.view(), AllSlots(with), OutlierOptions{}, nullptr);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_TRUE(s->skip_from_data);
  EXPECT_GE(s->skip, 13);
  EXPECT_LE(s->skip, kMaxAutoSkip);
  EXPECT_GT(s->probes, 0u);
  EXPECT_NEAR(s->spacing, 0.8, 0.3);
  ViewFixture without(PlaneWithClusters(120, 0.1, 0, 0, 3));
  s = ChooseScales(without.view(), AllSlots(without), OutlierOptions{}, nullptr);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->skip, kMinAutoSkip);
  // An explicit skip is kept (k is still chosen); with k given as well nothing is probed.
  OutlierOptions explicit_skip;
  explicit_skip.skip = 5;
  s = ChooseScales(with.view(), AllSlots(with), explicit_skip, nullptr);
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s->skip, 5);
  EXPECT_FALSE(s->skip_from_data);
  EXPECT_TRUE(s->k_from_data);
  EXPECT_GT(s->probes, 0u);
  explicit_skip.k = 12;
  s = ChooseScales(with.view(), AllSlots(with), explicit_skip, nullptr);
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s->k, 12);
  EXPECT_EQ(s->skip, 5);
  EXPECT_FALSE(s->k_from_data);
  EXPECT_EQ(s->probes, 0u);
}

TEST(OutlierScalesTest, KFromTheRoughnessOfTheScan) {
  // Noise 0.1 spacing: the paper's 16; noise 0.6 spacing: the larger neighbourhood. The
  // roughness follows the noise (RMS distance to the patch plane over the nearest distance,
  // about 0.8 spacing on this grid).
  ViewFixture quiet(PlaneWithClusters(120, 0.1, 20, 8, 12));
  ViewFixture rough(PlaneWithClusters(120, 0.6, 20, 8, 12));
  absl::StatusOr<OutlierScales> q =
      ChooseScales(quiet.view(), AllSlots(quiet), OutlierOptions{}, nullptr);
  absl::StatusOr<OutlierScales> r =
      ChooseScales(rough.view(), AllSlots(rough), OutlierOptions{}, nullptr);
  ASSERT_TRUE(q.ok() && r.ok());
  EXPECT_TRUE(q->k_from_data);
  EXPECT_EQ(q->k, outliers_internal::kQuietK) << q->roughness;
  EXPECT_EQ(r->k, outliers_internal::kRoughK) << r->roughness;
  EXPECT_LT(q->roughness, outliers_internal::kRoughPatch);
  EXPECT_GT(r->roughness, outliers_internal::kRoughPatch);
  // The classification uses the chosen k; an explicit k wins.
  absl::StatusOr<OutlierScores> scores =
      ClassifyOutliers(rough.view(), AllSlots(rough), OutlierOptions{});
  ASSERT_TRUE(scores.ok());
  EXPECT_EQ(scores->k, outliers_internal::kRoughK);
  OutlierOptions given;
  given.k = 16;
  scores = ClassifyOutliers(rough.view(), AllSlots(rough), given);
  ASSERT_TRUE(scores.ok());
  EXPECT_EQ(scores->k, 16);
  EXPECT_EQ(scores->scales.k, 16);
}

TEST(OutlierScalesTest, DefaultsRemoveClustersAnExplicitZeroSkipKeeps) {
  const int clusters = 80, size = 14;
  ViewFixture f(PlaneWithClusters(120, 0.1, clusters, size, 4));
  const PointId first_outlier = 120 * 120;
  auto recall = [&](const OutlierOptions& options) {
    absl::StatusOr<Edit> edit = RemoveOutliers(f.view(), AllSlots(f), options);
    EXPECT_TRUE(edit.ok()) << edit.status();
    int hits = 0;
    for (PointId id : edit->removed) hits += id >= first_outlier;
    return hits / static_cast<double>(clusters * size);
  };
  OutlierOptions paper;
  paper.skip = 0;
  const double defaults = recall(OutlierOptions{});
  const double no_skip = recall(paper);
  EXPECT_GT(defaults, 0.9) << "skip 0: " << no_skip;
  EXPECT_LT(no_skip, 0.5);
}

TEST(OutlierScalesTest, QuantisedScanGetsANoiseFloorAndLosesLittle) {
  // A tilted noisy plane whose heights are rounded to steps of two spacings (a depth camera's
  // terraces): most rows lie on one terrace and fit exactly. Without the floor the terrace
  // edges score 1; with it the scan loses less than half a percent.
  std::mt19937_64 rng(5);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  PointSet quantised, smooth;
  for (int y = 0; y < 110; ++y) {
    for (int x = 0; x < 110; ++x) {
      const double px = x + 0.3 * u(rng), py = y + 0.3 * u(rng);
      const double z = 0.15 * px + 0.3 * gauss(rng);
      quantised.Add(Eigen::Vector3d(px, py, 2.0 * std::round(z / 2.0)).cast<float>());
      smooth.Add(Eigen::Vector3d(px, py, z).cast<float>());
    }
  }
  ViewFixture fq(std::move(quantised)), fs(std::move(smooth));
  absl::StatusOr<OutlierScores> q = ClassifyOutliers(fq.view(), AllSlots(fq), OutlierOptions{});
  absl::StatusOr<OutlierScores> s = ClassifyOutliers(fs.view(), AllSlots(fs), OutlierOptions{});
  ASSERT_TRUE(q.ok() && s.ok());
  EXPECT_GT(q->scales.noise_floor, 0.0);
  EXPECT_EQ(s->scales.noise_floor, 0.0);
  EXPECT_GT(s->scales.noise, 0.0);
  absl::StatusOr<Edit> edit = RemoveOutliers(fq.view(), AllSlots(fq), OutlierOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_LT(edit->removed.size(), fq.points.size() / 200) << edit->removed.size();
}

TEST(OutlierScalesTest, CalibrationLeavesAnIdealSurfaceAloneAndCapsARoughOne) {
  // An ideal scan: a noisy plane with clusters. A rough one: the same plane under a layer of
  // "canopy" (a third of the points scattered 2-6 spacings above it, dense enough not to be
  // sparse): the plane fit's body is wider than on the ideal surface, so it is capped to remove
  // at most about 0.5 % alone, and the defaults remove under 2 % of the scan.
  ViewFixture ideal(PlaneWithClusters(120, 0.1, 40, 10, 6));
  absl::StatusOr<OutlierScores> a =
      ClassifyOutliers(ideal.view(), AllSlots(ideal), OutlierOptions{});
  ASSERT_TRUE(a.ok());
  for (int c = 0; c < 4; ++c) {
    EXPECT_EQ(a->calibration.factor[c], 1.0f) << c;
    EXPECT_GT(a->calibration.body[c], 0.0f) << c;
    EXPECT_LE(a->calibration.body[c], outliers_internal::kBodyTolerance) << c;
  }
  PointSet rough = PlaneWithClusters(120, 0.1, 0, 0, 6);
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int i = 0; i < 7000; ++i) {
    rough.Add(Eigen::Vector3d(120 * u(rng), 120 * u(rng), 2.0 + 4.0 * u(rng)).cast<float>());
  }
  ViewFixture f(std::move(rough));
  absl::StatusOr<OutlierScores> b = ClassifyOutliers(f.view(), AllSlots(f), OutlierOptions{});
  ASSERT_TRUE(b.ok());
  EXPECT_GT(b->calibration.body[0], outliers_internal::kBodyTolerance);
  EXPECT_LT(b->calibration.factor[0], 1.0f);
  absl::StatusOr<Edit> edit = RemoveOutliers(f.view(), AllSlots(f), OutlierOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_LT(edit->removed.size(), f.points.size() * 2 / 100) << edit->removed.size();
  // Without the calibration (an explicit threshold keeps it: the same cut) the criteria
  // would remove far more of the canopy.
  std::size_t raw = 0;
  for (std::size_t i = 0; i < b->size(); ++i) raw += b->plane[i] > 0.85f;
  EXPECT_GT(raw, edit->removed.size() * 2);
}

TEST(OutlierScalesTest, SmallScopesAreNotCalibrated) {
  ViewFixture f(PlaneWithClusters(30, 0.1, 2, 5, 8));
  absl::StatusOr<OutlierScores> s = ClassifyOutliers(f.view(), AllSlots(f), OutlierOptions{});
  ASSERT_TRUE(s.ok());
  for (int c = 0; c < 4; ++c) {
    EXPECT_EQ(s->calibration.factor[c], 1.0f);
    EXPECT_EQ(s->calibration.body[c], 0.0f);
  }
}

TEST(OutlierScalesTest, StatsNameWhatWasChosen) {
  ViewFixture f(PlaneWithClusters(60, 0.1, 10, 8, 9));
  absl::StatusOr<Edit> edit = RemoveOutliers(f.view(), AllSlots(f), OutlierOptions{});
  ASSERT_TRUE(edit.ok());
  for (const char* key :
       {"k", "k_auto", "roughness", "skip", "skip_auto", "skip_probes", "skip_group_mates",
        "spacing", "noise", "noise_floor", "calibration_plane", "calibration_miniball",
        "calibration_reciprocity", "calibration_statistical", "body_plane", "cut", "cut_auto"}) {
    EXPECT_TRUE(edit->stats.contains(key)) << key;
  }
  EXPECT_EQ(edit->stats.at("skip_auto"), 1.0);
  EXPECT_EQ(edit->stats.at("cut_auto"), 1.0);
  EXPECT_EQ(edit->stats.at("cut"), OutlierOptions::kDefaultThreshold);
  EXPECT_EQ(edit->stats.at("k"), 16.0);
  EXPECT_EQ(edit->stats.at("k_auto"), 1.0);
  EXPECT_GT(edit->stats.at("roughness"), 0.0);
  OutlierOptions given;
  given.skip = 3;
  given.percent = 2.0;
  edit = RemoveOutliers(f.view(), AllSlots(f), given);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->stats.at("skip"), 3.0);
  EXPECT_EQ(edit->stats.at("skip_auto"), 0.0);
  EXPECT_EQ(edit->stats.at("k_auto"), 1.0);
  EXPECT_EQ(edit->stats.at("cut_auto"), 0.0);
  EXPECT_EQ(edit->stats.at("cut"), -1.0);
  EXPECT_EQ(edit->stats.at("cut_percent"), 2.0);
}

// --- 5. Determinism ----------------------------------------------------------------------------

TEST(OutlierScalesTest, ChoicesDoNotDependOnTheThreadCount) {
  ViewFixture f(PlaneWithClusters(120, 0.2, 60, 12, 10));
  OutlierOptions one;
  one.threads = 1;
  OutlierOptions two;
  two.threads = 2;
  absl::StatusOr<OutlierScores> a = ClassifyOutliers(f.view(), AllSlots(f), one);
  absl::StatusOr<OutlierScores> b = ClassifyOutliers(f.view(), AllSlots(f), two);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->skip, b->skip);
  EXPECT_EQ(a->k, b->k);
  EXPECT_EQ(a->scales.roughness, b->scales.roughness);
  EXPECT_EQ(a->scales.group_mates, b->scales.group_mates);
  EXPECT_EQ(a->scales.noise, b->scales.noise);
  EXPECT_EQ(a->calibration.factor, b->calibration.factor);
  EXPECT_EQ(a->plane, b->plane);
}

// --- 6. Cancellation ---------------------------------------------------------------------------

TEST(OutlierScalesTest, PreCancelledProbeIsCancelled) {
  ViewFixture f(PlaneWithClusters(40, 0.1, 2, 5, 11));
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(ChooseScales(f.view(), AllSlots(f), OutlierOptions{}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
