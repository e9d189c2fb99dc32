#include "server/tools/outliers/outliers.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <set>
#include <span>
#include <vector>

#include "server/core/plane_fit.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::ViewFixture;

std::vector<Slot> AllSlots(const ViewFixture& f) { return ResolveScope(f.view(), ToolScope{}); }

OutlierScores Classify(const ViewFixture& f, const OutlierOptions& options) {
  absl::StatusOr<OutlierScores> scores = ClassifyOutliers(f.view(), AllSlots(f), options);
  EXPECT_TRUE(scores.ok()) << scores.status();
  return scores.ok() ? *std::move(scores) : OutlierScores{};
}

std::size_t RowOf(const OutlierScores& s, PointId id) {
  return std::find(s.ids.begin(), s.ids.end(), id) - s.ids.begin();
}

void ExpectAllInUnitInterval(const OutlierScores& s) {
  for (const std::vector<float>* column : {&s.plane, &s.miniball, &s.reciprocity, &s.statistical}) {
    ASSERT_EQ(column->size(), s.size());
    for (float v : *column) {
      EXPECT_FALSE(std::isnan(v));
      EXPECT_GE(v, 0.0f);
      EXPECT_LE(v, 1.0f);
    }
  }
}

// A unit sphere of `n` noisy surface points (ids first), then `outliers` points uniform in
// [-1.5, 1.5]^3 at least 0.1 off the surface.
PointSet NoisySphere(int n, int outliers, double sigma, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  PointSet set;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3d d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    set.Add((d * (1.0 + sigma * gauss(rng))).cast<float>());
  }
  for (int i = 0; i < outliers;) {
    const Eigen::Vector3d p(u(rng), u(rng), u(rng));
    if (std::abs(p.norm() - 1.0) < 0.1) continue;
    set.Add(p.cast<float>());
    ++i;
  }
  return set;
}

// Area under the ROC curve of `score` for positives `is_outlier` (ties count half).
double RocAuc(const std::vector<float>& score, const std::vector<bool>& is_outlier) {
  double pos = 0, neg = 0, wins = 0;
  for (std::size_t i = 0; i < score.size(); ++i) (is_outlier[i] ? pos : neg) += 1;
  // O(n log n): rank by score.
  std::vector<std::size_t> order(score.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](auto a, auto b) { return score[a] < score[b]; });
  double neg_below = 0;
  for (std::size_t i = 0; i < order.size();) {
    std::size_t j = i;
    double tie_pos = 0, tie_neg = 0;
    while (j < order.size() && score[order[j]] == score[order[i]]) {
      (is_outlier[order[j]] ? tie_pos : tie_neg) += 1;
      ++j;
    }
    wins += tie_pos * (neg_below + 0.5 * tie_neg);
    neg_below += tie_neg;
    i = j;
  }
  return wins / (pos * neg);
}

// --- 1. Analytic references -------------------------------------------------------------

// 250 points in a thin slab |z| <= 0.05 over [-1, 1]^2 and 10 points 0.3 +- 0.5 above it
// (random floats: no distance ties), for the brute-force plane-scale oracles.
PointSet SlabWithPointsAbove(std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  PointSet set;
  for (int i = 0; i < 250; ++i) set.Add({u(rng), u(rng), 0.05f * u(rng)});
  for (int i = 0; i < 10; ++i) set.Add({u(rng), u(rng), 0.3f + 0.5f * u(rng)});
  return set;
}

// Brute force: the (skip+1)-th to (skip+k)-th nearest other points of every point.
std::vector<std::vector<int>> BruteForceRows(std::span<const Eigen::Vector3f> pos, int k,
                                             int skip) {
  const int n = static_cast<int>(pos.size());
  std::vector<std::vector<int>> nn(n);
  for (int i = 0; i < n; ++i) {
    std::vector<std::pair<double, int>> dist;
    for (int j = 0; j < n; ++j) {
      if (j != i) dist.push_back({(pos[i] - pos[j]).cast<double>().squaredNorm(), j});
    }
    std::sort(dist.begin(), dist.end());
    for (int j = skip; j < skip + k; ++j) nn[i].push_back(dist[j].second);
  }
  return nn;
}

double MedianOf(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t m = v.size();
  return m % 2 ? v[m / 2] : 0.5 * (v[m / 2 - 1] + v[m / 2]);
}

TEST(OutliersTest, PlaneFitMatchesEquation3OnACheckerboard) {
  // 16 neighbours on a 4x4 checkerboard at heights +-h: the least-squares plane is z = 0 and
  // dbar = h; p sits D above the plane, so chi_pl = D / (D + h).
  const float h = 0.25f;
  for (float D : {1.0f, 0.5f, 0.0f, 3.0f}) {
    PointSet set;
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) set.Add({i - 1.5f, j - 1.5f, (i + j) % 2 ? h : -h});
    }
    const PointId p = set.Add({0.0f, 0.0f, D});
    ViewFixture f(std::move(set));
    OutlierOptions options;
    options.skip = 0;                                 // the paper's neighbourhood: the 16 nearest
    options.plane_scale = OutlierPlaneScale::kLocal;  // eq. 3 as printed
    const OutlierScores s = Classify(f, options);
    EXPECT_NEAR(s.plane[RowOf(s, p)], D / (D + h), 1e-6) << "D=" << D;
  }
}

TEST(OutliersTest, MiniballMatchesEquation4OnACircle) {
  // 16 neighbours on a circle of radius R: the smallest enclosing sphere is that circle's
  // (centre 0, radius R), so chi_mb = D / (D + 2R / sqrt(16)).
  const float R = 2.0f;
  for (float D : {1.0f, 0.25f, 0.0f}) {
    PointSet set;
    for (int i = 0; i < 16; ++i) {
      const double a = 2 * M_PI * i / 16;
      set.Add({static_cast<float>(R * std::cos(a)), static_cast<float>(R * std::sin(a)), 0.0f});
    }
    const PointId p = set.Add({0.0f, 0.0f, D});
    ViewFixture f(std::move(set));
    OutlierOptions options;
    options.skip = 0;
    const OutlierScores s = Classify(f, options);
    EXPECT_NEAR(s.miniball[RowOf(s, p)], D / (D + 2 * R / 4), 1e-6) << "D=" << D;
    // The plane of the circle is z = 0 with dbar = 0: off it chi_pl = 1, on it 0/0 = 0.
    EXPECT_EQ(s.plane[RowOf(s, p)], D > 0 ? 1.0f : 0.0f);
  }
}

TEST(OutliersTest, ReciprocityIsZeroOnARegularRingAndOneForAFarPoint) {
  // Evenly spaced points on a circle with k = 4: the neighbours are the two adjacent points on
  // either side, a symmetric relation. A far point's neighbours never have it back.
  PointSet set;
  for (int i = 0; i < 60; ++i) {
    const double a = 2 * M_PI * i / 60;
    set.Add({static_cast<float>(std::cos(a)), static_cast<float>(std::sin(a)), 0.0f});
  }
  const PointId far = set.Add({50.0f, 0.0f, 0.0f});
  ViewFixture f(std::move(set));
  OutlierOptions options;
  options.k = 4;
  options.skip = 0;
  const OutlierScores s = Classify(f, options);
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_EQ(s.reciprocity[i], s.ids[i] == far ? 1.0f : 0.0f) << "id " << s.ids[i];
  }
  // The far point also has the largest spacing of the scope.
  const std::size_t r = RowOf(s, far);
  EXPECT_GT(s.statistical[r], 0.95f);
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (i != r) {
      EXPECT_LT(s.statistical[i], 0.5f);
    }
  }
}

TEST(OutliersTest, ReciprocityAndStatisticalMatchABruteForceOracle) {
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<float> u(-1, 1);
  PointSet set;
  for (int i = 0; i < 300; ++i) set.Add({u(rng), u(rng), 0.2f * u(rng)});
  for (int i = 0; i < 10; ++i) set.Add({3 * u(rng), 3 * u(rng), 2 + u(rng)});
  ViewFixture f(std::move(set));
  const int n = static_cast<int>(f.points.size());
  for (int skip : {0, 3}) {
    OutlierOptions options;
    options.k = 8;
    options.skip = skip;
    const OutlierScores s = Classify(f, options);
    // Brute-force neighbour lists (random floats: no distance ties).
    const auto pos = f.points.positions();
    std::vector<std::vector<int>> nn(n);
    std::vector<double> spacing(n);
    for (int i = 0; i < n; ++i) {
      std::vector<std::pair<double, int>> d;
      for (int j = 0; j < n; ++j) {
        if (j != i) d.push_back({(pos[i] - pos[j]).cast<double>().squaredNorm(), j});
      }
      std::sort(d.begin(), d.end());
      double sum = 0;
      for (int j = skip; j < skip + *options.k; ++j) {
        nn[i].push_back(d[j].second);
        sum += std::sqrt(d[j].first);
      }
      spacing[i] = sum / *options.k;
    }
    std::vector<double> logs;
    for (double m : spacing) logs.push_back(std::log(m));
    std::vector<double> sorted = logs;
    std::sort(sorted.begin(), sorted.end());
    const double med =
        sorted.size() % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
    std::vector<double> dev;
    for (double v : logs) dev.push_back(std::abs(v - med));
    std::sort(dev.begin(), dev.end());
    const double mad = dev.size() % 2 ? dev[n / 2] : 0.5 * (dev[n / 2 - 1] + dev[n / 2]);
    const double unit = 1.482602218505602 * mad * std::sqrt(2.0 / M_PI);
    auto median_of = [](std::vector<double> v) {
      std::sort(v.begin(), v.end());
      const std::size_t m = v.size() / 2;
      return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
    };
    for (int i = 0; i < n; ++i) {
      // q counts p as a neighbour when p is in N_q or nearer to q than N_q's first member
      // (among the l nearest the skip passes over).
      int uni = 0;
      for (int q : nn[i]) {
        const double first = (pos[q] - pos[nn[q].front()]).cast<double>().squaredNorm();
        const bool among_skipped =
            skip > 0 && (pos[q] - pos[i]).cast<double>().squaredNorm() < first;
        if (!among_skipped && std::find(nn[q].begin(), nn[q].end(), i) == nn[q].end()) ++uni;
      }
      const std::size_t r = RowOf(s, f.points.id(i));
      EXPECT_FLOAT_EQ(s.reciprocity[r], static_cast<float>(uni) / *options.k) << i;
      // The reference spacing: the scope's median, raised towards the median over p and N_p by
      // at most ln 2 where that is sparser.
      std::vector<double> around = {logs[i]};
      for (int q : nn[i]) around.push_back(logs[q]);
      const double reference = med + std::clamp(median_of(around) - med, 0.0, std::log(2.0));
      const double z = std::max(0.0, (logs[i] - reference) / unit);
      EXPECT_NEAR(s.statistical[r], z / (1 + z), 1e-5) << i;
    }
  }
}

TEST(OutliersTest, NeighbourhoodPlaneScaleMatchesABruteForceOracle) {
  // chi_pl = d / (d + sqrt(dbar_p * median of dbar over p and N_p)), every dbar from the
  // least-squares plane of that point's own neighbours (docs/tools/outliers.md).
  ViewFixture f(SlabWithPointsAbove(9));
  const int n = static_cast<int>(f.points.size());
  const auto pos = f.points.positions();
  for (int skip : {0, 4}) {
    OutlierOptions options;
    options.k = 10;
    options.skip = skip;
    options.plane_scale = OutlierPlaneScale::kNeighbourhood;
    const OutlierScores s = Classify(f, options);
    options.plane_scale = OutlierPlaneScale::kLocal;
    const OutlierScores local = Classify(f, options);
    EXPECT_EQ(s.plane_scale, OutlierPlaneScale::kNeighbourhood);
    EXPECT_EQ(local.plane_scale, OutlierPlaneScale::kLocal);
    const std::vector<std::vector<int>> nn = BruteForceRows(pos, *options.k, skip);
    std::vector<double> d(n), dbar(n);
    for (int i = 0; i < n; ++i) {
      std::vector<Eigen::Vector3d> local_points;
      for (int q : nn[i]) local_points.push_back((pos[q] - pos[i]).cast<double>());
      const PlaneFit fit = FitPlane(local_points);
      for (const Eigen::Vector3d& q : local_points) dbar[i] += fit.DistanceToHull(q);
      dbar[i] /= *options.k;
      d[i] = fit.DistanceToHull(Eigen::Vector3d::Zero());
    }
    int higher = 0;
    for (int i = 0; i < n; ++i) {
      std::vector<double> pool = {dbar[i]};
      for (int q : nn[i]) pool.push_back(dbar[q]);
      const double scale = std::sqrt(dbar[i] * MedianOf(pool));
      const std::size_t r = RowOf(s, f.points.id(i));
      EXPECT_NEAR(s.plane[r], d[i] / (d[i] + scale), 1e-5) << i;
      EXPECT_NEAR(local.plane[r], d[i] / (d[i] + dbar[i]), 1e-5) << i;
      // The other criteria do not depend on the plane scale.
      EXPECT_EQ(s.miniball[r], local.miniball[r]);
      EXPECT_EQ(s.reciprocity[r], local.reciprocity[r]);
      EXPECT_EQ(s.statistical[r], local.statistical[r]);
      higher += s.plane[r] > local.plane[r];
    }
    // The oracle is not trivially the local one: the scales differ on most points.
    EXPECT_GT(higher, n / 10);
    EXPECT_LT(higher, n - n / 10);
  }
}

TEST(OutliersTest, ConsensusPlaneScaleMatchesABruteForceOracle) {
  // chi_pl = med_q dist(p, H_q) / (med_q dist(p, H_q) + med_u dbar*_u), q over {p} u N_p and u
  // over the distinct points of {p} u N_p u (N_q for q in N_p), H_q the plane of q's own
  // neighbours refined by three passes of Tukey's biweight (c = 4.685 robust sigmas, sigma =
  // 1.4826 * the median residual) and dbar*_u = sqrt(2/pi) / 0.6745 times the median distance
  // of u's neighbours to H_u (docs/tools/outliers.md).
  ViewFixture f(SlabWithPointsAbove(10));
  const int n = static_cast<int>(f.points.size());
  const auto pos = f.points.positions();
  for (int skip : {0, 4}) {
    OutlierOptions options;
    options.k = 10;
    options.skip = skip;
    options.plane_scale = OutlierPlaneScale::kConsensus;
    const OutlierScores s = Classify(f, options);
    options.plane_scale = OutlierPlaneScale::kNeighbourhood;
    const OutlierScores pooled = Classify(f, options);
    EXPECT_EQ(s.plane_scale, OutlierPlaneScale::kConsensus);
    const std::vector<std::vector<int>> nn = BruteForceRows(pos, *options.k, skip);
    std::vector<PlaneFit> fit(n);
    std::vector<double> robust(n);
    for (int i = 0; i < n; ++i) {
      std::vector<Eigen::Vector3d> points;
      for (int q : nn[i]) points.push_back(pos[q].cast<double>());
      fit[i] = FitPlane(points);
      auto residuals = [&] {
        std::vector<double> r;
        for (const Eigen::Vector3d& q : points) r.push_back(fit[i].DistanceToHull(q));
        return r;
      };
      for (int pass = 0; pass < 3; ++pass) {
        const std::vector<double> r = residuals();
        const double limit = 4.685 * 1.482602218505602 * MedianOf(r);
        std::vector<double> w;
        for (double x : r) {
          w.push_back(x < limit ? std::pow(1.0 - (x / limit) * (x / limit), 2) : 0.0);
        }
        const PlaneFit refit = FitPlaneWeighted(points, w);
        ASSERT_EQ(refit.dimension, 2);
        fit[i] = refit;
      }
      robust[i] = std::sqrt(2.0 / M_PI) / 0.6744897501960817 * MedianOf(residuals());
    }
    int higher = 0;
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d p = pos[i].cast<double>();
      std::vector<double> d = {fit[i].DistanceToHull(p)};
      std::set<int> ring = {i};
      for (int q : nn[i]) {
        d.push_back(fit[q].DistanceToHull(p));
        ring.insert(q);
        ring.insert(nn[q].begin(), nn[q].end());
      }
      std::vector<double> scale;
      for (int u : ring) scale.push_back(robust[u]);
      const double dm = MedianOf(d), sm = MedianOf(scale);
      const std::size_t r = RowOf(s, f.points.id(i));
      EXPECT_NEAR(s.plane[r], dm / (dm + sm), 1e-5) << i;
      EXPECT_EQ(s.miniball[r], pooled.miniball[r]);
      EXPECT_EQ(s.reciprocity[r], pooled.reciprocity[r]);
      EXPECT_EQ(s.statistical[r], pooled.statistical[r]);
      higher += s.plane[r] > pooled.plane[r];
    }
    // Not the neighbourhood scale under another name: the scores differ on most points.
    EXPECT_GT(higher, n / 10);
    EXPECT_LT(higher, n - n / 10);
  }
}

// --- 2. Properties ------------------------------------------------------------------------

TEST(OutliersTest, CombinedScoreRanksUniformOutliersAboveTheSurface) {
  const int surface = 4000, outliers = 200;
  ViewFixture f(NoisySphere(surface, outliers, 0.005, 11));
  const OutlierScores s = Classify(f, OutlierOptions{});
  ExpectAllInUnitInterval(s);
  std::vector<bool> truth(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) truth[i] = s.ids[i] >= surface;
  // Defaults: the weighted maximum of all four criteria, reciprocity slightly damped
  // (docs/tools/outliers.md).
  const OutlierCombination defaults;
  EXPECT_EQ(defaults.mode, OutlierCombineMode::kMax);
  EXPECT_EQ(defaults.w_plane, 1.0);
  EXPECT_EQ(defaults.w_miniball, 1.0);
  EXPECT_EQ(defaults.w_reciprocity, 0.9);
  EXPECT_EQ(defaults.w_statistical, 1.0);
  const double auc_default = RocAuc(CombineScores(s, defaults), truth);
  EXPECT_GT(auc_default, 0.95);
  // The default combination is not worse than the maximum of plane fit and statistical alone.
  const double auc_two =
      RocAuc(CombineScores(s, OutlierCombination{1, 0, 0, 1, OutlierCombineMode::kMax}), truth);
  EXPECT_GE(auc_default, auc_two - 0.01) << "two-criterion max " << auc_two;
  // The paper's linear combination with all three classifiers.
  OutlierCombination linear;
  linear.mode = OutlierCombineMode::kLinear;
  linear.w_plane = linear.w_miniball = linear.w_reciprocity = 1.0;
  linear.w_statistical = 1.0;
  const double auc_linear = RocAuc(CombineScores(s, linear), truth);
  EXPECT_GT(auc_linear, 0.95);
  RecordProperty("auc_default", std::to_string(auc_default));
  RecordProperty("auc_linear", std::to_string(auc_linear));
}

TEST(OutliersTest, ClusterSkipRaisesPlaneFitRecallOnClusters) {
  // 60 clusters of 5 tight points hovering 0.2 above a unit sphere (4 spacings).
  std::mt19937_64 rng(21);
  std::normal_distribution<double> gauss;
  PointSet set = NoisySphere(5000, 0, 0.003, 21);
  const PointId first_outlier = set.next_id();
  for (int c = 0; c < 60; ++c) {
    Eigen::Vector3d d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    for (int j = 0; j < 5; ++j) {
      const Eigen::Vector3d p =
          d * 1.2 + 0.01 * Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng));
      set.Add(p.cast<float>());
    }
  }
  ViewFixture f(std::move(set));
  auto recall = [&](int skip) {
    OutlierOptions options;
    options.skip = skip;
    options.percent = 100.0 * 300 / f.points.size();
    options.combination =
        OutlierCombination{1, 0, 0, 0, OutlierCombineMode::kLinear};  // plane fit alone
    options.plane_scale = OutlierPlaneScale::kLocal;  // eq. 3, which the skip was made for
    const OutlierScores s = Classify(f, options);
    const std::vector<PointId> removed =
        SelectOutliers(s, CombineScores(s, options.combination), options);
    EXPECT_EQ(removed.size(), 300u);
    int hits = 0;
    for (PointId id : removed) hits += id >= first_outlier;
    return hits / 300.0;
  };
  const double without = recall(0);
  const double with = recall(5);
  EXPECT_GT(with, without + 0.3) << "without " << without << " with " << with;
  EXPECT_GT(with, 0.6);
}

TEST(OutliersTest, ConsensusPlaneScaleIsNotTiltedByClusterMates) {
  // Clusters of 8 points hovering 2-3 spacings above a noisy plane, skip 10 >= cluster size:
  // the rows of a cluster point and of the surface points under it still hold cluster mates,
  // which tilt eq. 3's plane and inflate its noise reference; the medians over the
  // neighbourhood of the consensus scale are not moved by that minority.
  std::mt19937_64 rng(31);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  PointSet set;
  const int side = 90;
  const double spacing = 1.0 / side;
  for (int y = 0; y < side; ++y) {
    for (int x = 0; x < side; ++x) {
      set.Add(Eigen::Vector3d((x + 0.3 * u(rng)) * spacing, (y + 0.3 * u(rng)) * spacing,
                              0.25 * spacing * gauss(rng))
                  .cast<float>());
    }
  }
  const PointId first_outlier = set.next_id();
  const int clusters = 40, size = 8;
  for (int c = 0; c < clusters; ++c) {
    const Eigen::Vector3d centre(0.1 + 0.8 * u(rng), 0.1 + 0.8 * u(rng), (2.0 + u(rng)) * spacing);
    for (int j = 0; j < size; ++j) {
      set.Add((centre + 0.6 * spacing * Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)))
                  .cast<float>());
    }
  }
  ViewFixture f(std::move(set));
  auto recall = [&](OutlierPlaneScale scale) {
    OutlierOptions options;
    options.skip = 10;
    options.plane_scale = scale;
    options.percent = 100.0 * clusters * size / f.points.size();
    options.combination = OutlierCombination{1, 0, 0, 0, OutlierCombineMode::kLinear};
    const OutlierScores s = Classify(f, options);
    const std::vector<PointId> removed =
        SelectOutliers(s, CombineScores(s, options.combination), options);
    int hits = 0;
    for (PointId id : removed) hits += id >= first_outlier;
    return hits / static_cast<double>(clusters * size);
  };
  const double local = recall(OutlierPlaneScale::kLocal);
  const double pooled = recall(OutlierPlaneScale::kNeighbourhood);
  const double consensus = recall(OutlierPlaneScale::kConsensus);
  RecordProperty("recall_local", std::to_string(local));
  RecordProperty("recall_neighbourhood", std::to_string(pooled));
  RecordProperty("recall_consensus", std::to_string(consensus));
  EXPECT_GT(consensus, pooled + 0.05) << "local " << local << " neighbourhood " << pooled;
  EXPECT_GT(consensus, local + 0.05) << "local " << local << " neighbourhood " << pooled;
}

// --- 3. Edge cases ------------------------------------------------------------------------

TEST(OutliersTest, EmptyScopeAndEmptySet) {
  ViewFixture f(PointSet{});
  absl::StatusOr<OutlierScores> s = ClassifyOutliers(f.view(), {}, OutlierOptions{});
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE(s->empty());
  absl::StatusOr<Edit> edit = RemoveOutliers(f.view(), {}, OutlierOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
}

TEST(OutliersTest, OnePointAndFewerPointsThanK) {
  PointSet one;
  one.Add({1, 2, 3});
  ViewFixture f1(std::move(one));
  OutlierScores s = Classify(f1, OutlierOptions{});  // the skip from the data: no groups
  ASSERT_EQ(s.size(), 1u);
  EXPECT_EQ(s.plane[0], 0.0f);
  EXPECT_EQ(s.miniball[0], 0.0f);
  EXPECT_EQ(s.reciprocity[0], 0.0f);
  EXPECT_EQ(s.statistical[0], 0.0f);

  PointSet five;
  for (int i = 0; i < 5; ++i)
    five.Add({static_cast<float>(i), static_cast<float>(i * i % 3), 0.5f * i});
  ViewFixture f5(std::move(five));
  OutlierOptions options;
  options.k = 16;
  options.skip = 2;
  s = Classify(f5, options);
  ASSERT_EQ(s.size(), 5u);
  ExpectAllInUnitInterval(s);
  // skip >= n - 1: no neighbours at all, every criterion 0.
  options.skip = 10;
  s = Classify(f5, options);
  for (std::size_t i = 0; i < s.size(); ++i)
    EXPECT_EQ(s.plane[i] + s.miniball[i] + s.reciprocity[i], 0.0f);
}

TEST(OutliersTest, DuplicatesCollinearAndNonFinitePositions) {
  // The paper's neighbourhoods (no skip) throughout. Twenty copies of one point plus one
  // point elsewhere.
  OutlierOptions paper;
  paper.skip = 0;
  PointSet dup;
  for (int i = 0; i < 20; ++i) dup.Add({0.5f, 0.5f, 0.5f});
  const PointId off = dup.Add({1.5f, 0.5f, 0.5f});
  ViewFixture fd(std::move(dup));
  OutlierScores s = Classify(fd, paper);
  ExpectAllInUnitInterval(s);
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s.ids[i] == off) {
      EXPECT_EQ(s.plane[i], 1.0f);     // off the (point) hull of coincident neighbours
      EXPECT_EQ(s.miniball[i], 1.0f);  // r = 0, d > 0
    } else {
      EXPECT_EQ(s.plane[i], 0.0f);  // 0/0
      EXPECT_EQ(s.miniball[i], 0.0f);
    }
  }
  // Points on a line, and one beside it (eq. 3's rule; the consensus scale judges p by its
  // neighbours' hulls, which here are planes through the line and p: see the next block).
  PointSet line;
  for (int i = 0; i < 30; ++i) line.Add({0.1f * i, 0.2f * i, -0.1f * i});
  const PointId beside = line.Add({1.5f, 3.0f, 0.0f});
  ViewFixture fl(std::move(line));
  for (OutlierPlaneScale scale : {OutlierPlaneScale::kLocal, OutlierPlaneScale::kNeighbourhood}) {
    OutlierOptions o = paper;
    o.plane_scale = scale;
    s = Classify(fl, o);
    ExpectAllInUnitInterval(s);
    const std::size_t rb = RowOf(s, beside);
    EXPECT_EQ(s.plane[rb], 1.0f);
    for (std::size_t i = 0; i < s.size(); ++i) {
      if (i != rb && s.plane[i] != 0.0f) {
        // Line points whose neighbourhood contains the side point are not degenerate.
        const auto pos = fl.points.positions();
        const bool near_beside = (pos[s.slots[i]] - pos[s.slots[rb]]).norm() < 3.0f;
        EXPECT_TRUE(near_beside) << i;
      }
    }
  }
  // Consensus: the side point is in most of its neighbours' rows, whose hulls (a line and one
  // point span a plane exactly) contain it, so the median distance is 0.
  s = Classify(fl, paper);
  ExpectAllInUnitInterval(s);
  EXPECT_EQ(s.plane[RowOf(s, beside)], 0.0f);
  // A non-finite position is an outlier on every criterion; the others stay finite.
  PointSet bad = testing::RandomCube(50, 3, Eigen::Vector3d::Zero());
  const PointId nan_id = bad.Add({std::nanf(""), 0.0f, 0.0f});
  ViewFixture fb(std::move(bad));
  s = Classify(fb, paper);
  ExpectAllInUnitInterval(s);
  const std::size_t rn = RowOf(s, nan_id);
  EXPECT_EQ(s.plane[rn], 1.0f);
  EXPECT_EQ(s.statistical[rn], 1.0f);
  OutlierOptions cut = paper;
  cut.threshold = 0.99;
  absl::StatusOr<Edit> edit = RemoveOutliers(fb.view(), AllSlots(fb), cut);
  ASSERT_TRUE(edit.ok());
  EXPECT_NE(std::find(edit->removed.begin(), edit->removed.end(), nan_id), edit->removed.end());
}

// --- 4. Invalid options -------------------------------------------------------------------

TEST(OutliersTest, InvalidOptionsAreRejectedNamingTheField) {
  ViewFixture f(testing::RandomCube(30, 1, Eigen::Vector3d::Zero()));
  auto expect_invalid = [&](OutlierOptions o, const char* field) {
    absl::StatusOr<OutlierScores> s = ClassifyOutliers(f.view(), AllSlots(f), o);
    ASSERT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(std::string(s.status().message()).find(field), std::string::npos)
        << s.status().message();
    EXPECT_EQ(RemoveOutliers(f.view(), AllSlots(f), o).status().code(),
              absl::StatusCode::kInvalidArgument);
  };
  OutlierOptions o;
  o.k = 2;
  expect_invalid(o, "k");
  o = {};
  o.k = 257;
  expect_invalid(o, "k");
  o = {};
  o.skip = -2;  // unset (auto) is the default
  expect_invalid(o, "skip");
  o = {};
  o.threads = -2;
  expect_invalid(o, "threads");
  o = {};
  o.combination.w_plane = -1;
  expect_invalid(o, "w_plane");
  o = {};
  o.combination.w_miniball = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(o, "w_miniball");
  o = {};
  o.combination.w_reciprocity = std::numeric_limits<double>::infinity();
  expect_invalid(o, "w_reciprocity");
  o = {};
  o.combination.w_statistical = -0.5;
  expect_invalid(o, "w_statistical");
  o = {};
  o.combination = {0, 0, 0, 0, OutlierCombineMode::kLinear};
  expect_invalid(o, "all 0");
  o = {};
  o.threshold = 1.5;
  expect_invalid(o, "threshold");
  o = {};
  o.percent = -1;
  expect_invalid(o, "percent");
  o = {};
  o.percent = 5;
  o.threshold = 0.5;
  expect_invalid(o, "exclusive");
  o = {};
  o.plane_scale = static_cast<OutlierPlaneScale>(7);
  expect_invalid(o, "plane_scale");
  OutlierPlaneScale scale;
  EXPECT_TRUE(ParseOutlierPlaneScale("local", &scale));
  EXPECT_EQ(scale, OutlierPlaneScale::kLocal);
  EXPECT_TRUE(ParseOutlierPlaneScale("neighbourhood", &scale));
  EXPECT_EQ(scale, OutlierPlaneScale::kNeighbourhood);
  EXPECT_EQ(OutlierPlaneScaleName(scale), "neighbourhood");
  EXPECT_TRUE(ParseOutlierPlaneScale("consensus", &scale));
  EXPECT_EQ(scale, OutlierPlaneScale::kConsensus);
  EXPECT_EQ(OutlierPlaneScaleName(scale), "consensus");
  EXPECT_FALSE(ParseOutlierPlaneScale("pooled", &scale));
  OutlierCombineMode mode;
  EXPECT_TRUE(ParseOutlierCombineMode("linear", &mode));
  EXPECT_EQ(mode, OutlierCombineMode::kLinear);
  EXPECT_TRUE(ParseOutlierCombineMode("max", &mode));
  EXPECT_EQ(mode, OutlierCombineMode::kMax);
  EXPECT_FALSE(ParseOutlierCombineMode("sum", &mode));
}

// --- 5. Determinism -----------------------------------------------------------------------

TEST(OutliersTest, OneAndManyThreadsAgreeBitForBit) {
  ViewFixture f(NoisySphere(6000, 300, 0.01, 5));
  OutlierOptions options;
  options.skip = 2;
  options.threads = 1;
  const OutlierScores a = Classify(f, options);
  options.threads = 2;
  const OutlierScores b = Classify(f, options);
  const OutlierScores c = Classify(f, options);
  EXPECT_EQ(a.ids, b.ids);
  EXPECT_EQ(a.plane, b.plane);
  EXPECT_EQ(a.miniball, b.miniball);
  EXPECT_EQ(a.reciprocity, b.reciprocity);
  EXPECT_EQ(a.statistical, b.statistical);
  EXPECT_EQ(b.plane, c.plane);
  EXPECT_EQ(b.miniball, c.miniball);
}

// --- 6. Cancellation ----------------------------------------------------------------------

TEST(OutliersTest, PreCancelledInterrupterYieldsCancelled) {
  ViewFixture f(NoisySphere(2000, 50, 0.01, 6));
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(ClassifyOutliers(f.view(), AllSlots(f), OutlierOptions{}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_EQ(RemoveOutliers(f.view(), AllSlots(f), OutlierOptions{}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
  // Cancelling from the progress sink (mid-run) also ends in CANCELLED.
  Interrupter* self = nullptr;
  Interrupter mid([&](std::string_view, double fraction) {
    if (fraction > 0.3 && self != nullptr) self->Cancel();
  });
  self = &mid;
  EXPECT_EQ(ClassifyOutliers(f.view(), AllSlots(f), OutlierOptions{}, &mid).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_EQ(f.points.size(), 2050u);
}

// --- 7. Invariants ------------------------------------------------------------------------

TEST(OutliersTest, BrushScopeRemovesOnlyScopePointsAndKeepsNeighbourDefinitions) {
  ViewFixture f(NoisySphere(5000, 250, 0.005, 8));
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush.shape = BrushShape::kBox;
  scope.brush.center = Eigen::Vector3d(0.6, 0.6, 0.0);
  scope.brush.half_extents = Eigen::Vector3d(0.6, 0.6, 0.9);
  const std::vector<Slot> slots = ResolveScope(f.view(), scope);
  ASSERT_GT(slots.size(), 200u);
  ASSERT_LT(slots.size(), f.points.size() / 2);
  for (OutlierPlaneScale scale : {OutlierPlaneScale::kConsensus, OutlierPlaneScale::kNeighbourhood,
                                  OutlierPlaneScale::kLocal}) {
    OutlierOptions o;
    o.plane_scale = scale;
    // A skip chosen from the data is the scope's own (a region's groups), so the comparison
    // takes one skip for both.
    o.skip = 4;
    absl::StatusOr<OutlierScores> part = ClassifyOutliers(f.view(), slots, o);
    ASSERT_TRUE(part.ok());
    const OutlierScores all = Classify(f, o);
    // Neighbourhoods come from the whole set, so the local criteria agree with a full run
    // (reciprocity and the neighbourhood plane scale included: the rows of neighbours outside
    // the scope are computed too).
    for (std::size_t i = 0; i < part->size(); ++i) {
      const std::size_t r = RowOf(all, part->ids[i]);
      EXPECT_EQ(part->plane[i], all.plane[r]);
      EXPECT_EQ(part->miniball[i], all.miniball[r]);
      EXPECT_EQ(part->reciprocity[i], all.reciprocity[r]);
    }
  }
  OutlierOptions options;
  options.percent = 10;
  absl::StatusOr<Edit> edit = RemoveOutliers(f.view(), slots, options);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->removed.size(), static_cast<std::size_t>(std::llround(0.1 * slots.size())));
  EXPECT_TRUE(std::is_sorted(edit->removed.begin(), edit->removed.end()));
  std::vector<PointId> scope_ids;
  for (Slot s : slots) scope_ids.push_back(f.points.id(s));
  std::sort(scope_ids.begin(), scope_ids.end());
  for (PointId id : edit->removed) {
    EXPECT_TRUE(std::binary_search(scope_ids.begin(), scope_ids.end(), id)) << id;
  }
  EXPECT_TRUE(edit->changed.empty());
  EXPECT_TRUE(edit->added.empty());
}

TEST(OutliersTest, PercentRemovesExactlyTheRoundedCountWithDeterministicTies) {
  OutlierScores s;
  const int n = 37;
  for (int i = 0; i < n; ++i) {
    s.slots.push_back(i);
    s.ids.push_back(1000 - 7 * i);  // ids not in slot order
    s.plane.push_back(static_cast<float>(i % 4) / 4);
    s.miniball.push_back(0);
    s.reciprocity.push_back(0);
    s.statistical.push_back(0);
  }
  OutlierCombination plane_only{1, 0, 0, 0, OutlierCombineMode::kLinear};
  const std::vector<float> combined = CombineScores(s, plane_only);
  ASSERT_EQ(combined, s.plane);
  for (double p : {0.0, 1.0, 10.0, 12.5, 50.0, 99.0, 100.0}) {
    OutlierOptions options;
    options.percent = p;
    const std::vector<PointId> got = SelectOutliers(s, combined, options);
    const std::size_t want = static_cast<std::size_t>(std::llround(p / 100 * n));
    ASSERT_EQ(got.size(), want) << p;
    // Oracle: full sort by (score desc, id asc).
    std::vector<int> order(n);
    for (int i = 0; i < n; ++i) order[i] = i;
    std::sort(order.begin(), order.end(), [&](int a, int b) {
      return combined[a] != combined[b] ? combined[a] > combined[b] : s.ids[a] < s.ids[b];
    });
    std::vector<PointId> expect;
    for (std::size_t i = 0; i < want; ++i) expect.push_back(s.ids[order[i]]);
    std::sort(expect.begin(), expect.end());
    EXPECT_EQ(got, expect) << p;
  }
  OutlierOptions t;
  t.threshold = 0.5;
  for (PointId id : SelectOutliers(s, combined, t)) {
    EXPECT_GT(combined[RowOf(s, id)], 0.5f);
  }
  EXPECT_EQ(SelectOutliers(s, combined, t).size(), static_cast<std::size_t>(9));  // i % 4 == 3
}

TEST(OutliersTest, CombinationFollowsEquation6AndTheMaxMode) {
  ViewFixture f(NoisySphere(1500, 60, 0.01, 9));
  const OutlierScores s = Classify(f, OutlierOptions{});
  ASSERT_EQ(s.calibration.factor, (std::array<float, 4>{1, 1, 1, 1}));  // too small to judge
  OutlierCombination c{2, 1, 1, 0, OutlierCombineMode::kLinear};
  const std::vector<float> lin = CombineScores(s, c);
  OutlierCombination scaled{20, 10, 10, 0, OutlierCombineMode::kLinear};
  EXPECT_EQ(lin, CombineScores(s, scaled));
  c.mode = OutlierCombineMode::kMax;
  const std::vector<float> mx = CombineScores(s, c);
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_NEAR(lin[i], 0.5f * s.plane[i] + 0.25f * s.miniball[i] + 0.25f * s.reciprocity[i],
                1e-6f);
    EXPECT_NEAR(mx[i], std::max({s.plane[i], 0.5f * s.miniball[i], 0.5f * s.reciprocity[i]}),
                1e-6f);
  }
  OutlierCombination invalid{0, 0, 0, 0, OutlierCombineMode::kMax};
  for (float v : CombineScores(s, invalid)) EXPECT_EQ(v, 0.0f);
  // The calibration factors multiply the weights (both modes).
  OutlierScores calibrated = s;
  calibrated.calibration.factor = {0.5f, 1.0f, 0.0f, 1.0f};
  c.mode = OutlierCombineMode::kLinear;
  const std::vector<float> lin_c = CombineScores(calibrated, c);
  c.mode = OutlierCombineMode::kMax;
  const std::vector<float> mx_c = CombineScores(calibrated, c);
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_NEAR(lin_c[i], 0.25f * s.plane[i] + 0.25f * s.miniball[i], 1e-6f);
    EXPECT_NEAR(mx_c[i], std::max(0.5f * s.plane[i], 0.5f * s.miniball[i]), 1e-6f);
  }
}

TEST(OutliersTest, QuantizeScores) {
  const std::vector<float> v = {0.0f, 1.0f, 0.5f, -1.0f, 2.0f, std::nanf(""), 0.25f};
  const std::vector<std::uint16_t> q = QuantizeScores(v);
  EXPECT_EQ(q, (std::vector<std::uint16_t>{0, 65535, 32768, 0, 65535, 0, 16384}));
  EXPECT_EQ(DequantizeScore(65535), 1.0f);
  EXPECT_NEAR(DequantizeScore(q[6]), 0.25f, 1.0f / 65535);
}

}  // namespace
}  // namespace scanclean
