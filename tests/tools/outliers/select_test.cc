// The removal cut of outlier removal (paper §5.3.4) and the preview quantisation, against
// straightforward oracles: a full sort by (score desc, id asc) for the percent cut, a filter
// and a sort for the threshold, std::lround for the 16-bit scores; large inputs on arenas of
// one and of several threads.
#include "server/tools/outliers/select.h"

#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <random>
#include <vector>

#include "server/tools/outliers/outliers.h"

namespace scanclean {
namespace {

float RankKey(float x) { return std::isnan(x) ? -1.0f : x; }

std::vector<PointId> OraclePercent(const OutlierScores& s, const std::vector<float>& c,
                                   double percent) {
  const std::size_t n = s.size();
  const double want = std::round(percent / 100.0 * static_cast<double>(n));
  const std::size_t count = want <= 0.0 ? 0 : std::min(n, static_cast<std::size_t>(want));
  std::vector<std::size_t> order(n);
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    const float ka = RankKey(c[a]), kb = RankKey(c[b]);
    return ka != kb ? ka > kb : s.ids[a] < s.ids[b];
  });
  std::vector<PointId> out;
  for (std::size_t i = 0; i < count; ++i) out.push_back(s.ids[order[i]]);
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<PointId> OracleThreshold(const OutlierScores& s, const std::vector<float>& c,
                                     double threshold) {
  std::vector<PointId> out;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (c[i] > static_cast<float>(threshold)) out.push_back(s.ids[i]);
  }
  std::sort(out.begin(), out.end());
  return out;
}

// `n` entries with distinct ids drawn from [base, base + spread * n) in random order.
OutlierScores Entries(std::size_t n, PointId base, std::uint64_t spread, std::mt19937_64& rng) {
  OutlierScores s;
  std::vector<std::uint64_t> pool(n * spread);
  std::iota(pool.begin(), pool.end(), std::uint64_t{0});
  std::shuffle(pool.begin(), pool.end(), rng);
  for (std::size_t i = 0; i < n; ++i) {
    s.slots.push_back(static_cast<Slot>(i));
    s.ids.push_back(base + static_cast<PointId>(pool[i]));
  }
  return s;
}

// Scores with many exact ties (a few levels), a continuous part, NaN, signed zeros and values
// outside [0, 1].
std::vector<float> Scores(std::size_t n, std::mt19937_64& rng) {
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::uniform_int_distribution<int> kind(0, 9);
  std::vector<float> c(n);
  for (float& x : c) {
    switch (kind(rng)) {
      case 0:
        x = std::numeric_limits<float>::quiet_NaN();
        break;
      case 1:
        x = -0.0f;
        break;
      case 2:
        x = 0.0f;
        break;
      case 3:
        x = -0.25f;
        break;
      case 4:
        x = 1.5f;
        break;
      case 5:
      case 6:
        x = static_cast<float>(static_cast<int>(u(rng) * 4.0f)) / 16.0f;
        break;
      default:
        x = u(rng);
        break;
    }
  }
  return c;
}

TEST(OutlierSelectTest, PercentAndThresholdMatchTheSortingOracle) {
  std::mt19937_64 rng(7);
  struct Layout {
    std::size_t n;
    PointId base;
    std::uint64_t spread;  // 1: dense ids (bitmap); 64: sparse ids (sort)
  };
  for (const Layout& layout :
       {Layout{1, 5, 1}, Layout{2, 0, 1}, Layout{1000, 0, 1}, Layout{1000, 4000000000u, 2},
        Layout{3000, 17, 64}, Layout{20000, 100, 3}}) {
    const OutlierScores s = Entries(layout.n, layout.base, layout.spread, rng);
    const std::vector<float> c = Scores(layout.n, rng);
    for (double p : {0.0, 0.01, 1.0, 5.0, 12.5, 33.3, 50.0, 87.5, 99.9, 100.0}) {
      OutlierOptions o;
      o.percent = p;
      const std::vector<PointId> got = SelectOutliers(s, c, o);
      EXPECT_EQ(got, OraclePercent(s, c, p)) << "n " << layout.n << " percent " << p;
      EXPECT_EQ(CountOutliers(s, c, o), got.size());
    }
    for (double t : {0.0, 0.0625, 0.125, 0.3, 0.5, 0.9, 1.0}) {
      OutlierOptions o;
      o.threshold = t;
      const std::vector<PointId> got = SelectOutliers(s, c, o);
      EXPECT_EQ(got, OracleThreshold(s, c, t)) << "n " << layout.n << " threshold " << t;
      EXPECT_EQ(CountOutliers(s, c, o), got.size());
    }
    OutlierOptions neither;
    EXPECT_EQ(SelectOutliers(s, c, neither),
              OracleThreshold(s, c, OutlierOptions::kDefaultThreshold));
  }
}

TEST(OutlierSelectTest, TiesAtTheCutGoByLowerIdAndNeighbouringFloatsAreNotTies) {
  std::mt19937_64 rng(11);
  const std::size_t n = 5000;
  OutlierScores s = Entries(n, 1, 1, rng);
  // Scores one float ulp apart share the radix buckets down to the last bits.
  std::vector<float> c(n);
  for (std::size_t i = 0; i < n; ++i) {
    float x = 0.5f;
    for (std::size_t j = 0; j < i % 3; ++j) x = std::nextafter(x, 1.0f);
    c[i] = x;
  }
  for (double p : {10.0, 33.0, 34.0, 66.0, 67.0, 90.0}) {
    OutlierOptions o;
    o.percent = p;
    EXPECT_EQ(SelectOutliers(s, c, o), OraclePercent(s, c, p)) << p;
  }
  // All equal: the lowest ids go.
  std::fill(c.begin(), c.end(), 0.75f);
  OutlierOptions o;
  o.percent = 10.0;
  const std::vector<PointId> got = SelectOutliers(s, c, o);
  ASSERT_EQ(got.size(), n / 10);
  for (std::size_t i = 0; i < got.size(); ++i) EXPECT_EQ(got[i], static_cast<PointId>(1 + i));
}

TEST(OutlierSelectTest, EmptyAndShortScoreSpans) {
  OutlierScores s;
  OutlierOptions o;
  o.percent = 50.0;
  EXPECT_TRUE(SelectOutliers(s, {}, o).empty());
  EXPECT_EQ(CountOutliers(s, {}, o), 0u);
  std::mt19937_64 rng(3);
  s = Entries(10, 0, 1, rng);
  const std::vector<float> c = {0.9f, 0.8f, 0.95f, 0.1f};  // fewer scores than entries
  OutlierOptions t;
  t.threshold = 0.85;
  const std::vector<PointId> got = SelectOutliers(s, c, t);
  std::vector<PointId> expect = {s.ids[0], s.ids[2]};
  std::sort(expect.begin(), expect.end());
  EXPECT_EQ(got, expect);
  EXPECT_EQ(SelectOutliers(s, c, o).size(), 2u);  // round(50 % of 4)
}

TEST(OutlierSelectTest, QuantizationIsTheRoundedProduct) {
  std::vector<float> v = {0.0f,
                          -0.0f,
                          1.0f,
                          -1.0f,
                          2.0f,
                          std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity(),
                          std::numeric_limits<float>::quiet_NaN(),
                          1e-30f,
                          7.6e-6f};
  // Values whose product with 65535 lies next to a half-integer, where float addition of
  // 0.5 would round the wrong way.
  for (int m = 0; m < 65535; m += 97) {
    const float c = static_cast<float>((m + 0.5) / 65535.0);
    v.push_back(c);
    v.push_back(std::nextafter(c, 0.0f));
    v.push_back(std::nextafter(c, 1.0f));
  }
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int i = 0; i < 10000; ++i) v.push_back(u(rng));
  const std::vector<std::uint16_t> q = QuantizeScores(v);
  ASSERT_EQ(q.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    const float c = std::isnan(v[i]) ? 0.0f : std::clamp(v[i], 0.0f, 1.0f);
    EXPECT_EQ(q[i], static_cast<std::uint16_t>(std::lround(c * 65535.0f))) << v[i];
  }
}

// Runs `fn` on an arena of `threads` threads and returns its result.
template <typename Fn>
auto OnThreads(int threads, Fn fn) {
  tbb::task_arena arena(threads);
  return arena.execute(fn);
}

TEST(OutlierSelectTest, LargeInputsMatchTheOracleOnOneAndOnSeveralThreads) {
  // A few hundred thousand entries, as a slider move sees them, with ascending ids, shuffled
  // dense ids (the bitmap) and shuffled sparse ids (the sort), on one and on four threads.
  std::mt19937_64 rng(17);
  const std::size_t n = 300000;
  for (int layout = 0; layout < 3; ++layout) {
    OutlierScores s;
    for (std::size_t i = 0; i < n; ++i) {
      s.slots.push_back(static_cast<Slot>(i));
      s.ids.push_back(static_cast<PointId>(layout == 2 ? 7 + 97 * i : 3 + 2 * i));
    }
    if (layout > 0) std::shuffle(s.ids.begin(), s.ids.end(), rng);
    const std::vector<float> c = Scores(n, rng);
    for (double p : {0.5, 12.5, 60.0}) {
      OutlierOptions o;
      o.percent = p;
      const std::vector<PointId> expect = OraclePercent(s, c, p);
      EXPECT_EQ(OnThreads(1, [&] { return SelectOutliers(s, c, o); }), expect)
          << "layout " << layout << " percent " << p;
      EXPECT_EQ(OnThreads(4, [&] { return SelectOutliers(s, c, o); }), expect)
          << "layout " << layout << " percent " << p;
    }
    for (double t : {0.0625, 0.5, 0.99}) {
      OutlierOptions o;
      o.threshold = t;
      const std::vector<PointId> expect = OracleThreshold(s, c, t);
      EXPECT_EQ(OnThreads(1, [&] { return SelectOutliers(s, c, o); }), expect)
          << "layout " << layout << " threshold " << t;
      EXPECT_EQ(OnThreads(4, [&] { return SelectOutliers(s, c, o); }), expect)
          << "layout " << layout << " threshold " << t;
      EXPECT_EQ(OnThreads(4, [&] { return CountOutliers(s, c, o); }), expect.size());
    }
  }
}

TEST(OutlierSelectTest, CombinationAndQuantizationDoNotDependOnTheThreadCount) {
  std::mt19937_64 rng(23);
  const std::size_t n = 250000;
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  OutlierScores s;
  for (std::size_t i = 0; i < n; ++i) {
    s.slots.push_back(static_cast<Slot>(i));
    s.ids.push_back(static_cast<PointId>(i));
    s.plane.push_back(u(rng));
    s.miniball.push_back(u(rng));
    s.reciprocity.push_back(u(rng));
    s.statistical.push_back(u(rng));
  }
  for (OutlierCombineMode mode : {OutlierCombineMode::kLinear, OutlierCombineMode::kMax}) {
    OutlierCombination w;
    w.w_plane = 0.7;
    w.w_miniball = 0.2;
    w.w_reciprocity = 1.3;
    w.w_statistical = 0.4;
    w.mode = mode;
    const std::vector<float> one = OnThreads(1, [&] { return CombineScores(s, w); });
    const std::vector<float> four = OnThreads(4, [&] { return CombineScores(s, w); });
    ASSERT_EQ(one.size(), n);
    EXPECT_EQ(one, four);
    // Each entry is the formula of the header.
    const double sum = w.w_plane + w.w_miniball + w.w_reciprocity + w.w_statistical;
    const double top = std::max({w.w_plane, w.w_miniball, w.w_reciprocity, w.w_statistical});
    const double norm = mode == OutlierCombineMode::kLinear ? sum : top;
    const float a = static_cast<float>(w.w_plane / norm);
    const float b = static_cast<float>(w.w_miniball / norm);
    const float c = static_cast<float>(w.w_reciprocity / norm);
    const float d = static_cast<float>(w.w_statistical / norm);
    for (std::size_t i = 0; i < n; i += 997) {
      const float expect = mode == OutlierCombineMode::kLinear
                               ? std::min(1.0f, a * s.plane[i] + b * s.miniball[i] +
                                                    c * s.reciprocity[i] + d * s.statistical[i])
                               : std::max(std::max(a * s.plane[i], b * s.miniball[i]),
                                          std::max(c * s.reciprocity[i], d * s.statistical[i]));
      EXPECT_EQ(one[i], expect) << i;
    }
    EXPECT_EQ(OnThreads(1, [&] { return QuantizeScores(one); }),
              OnThreads(4, [&] { return QuantizeScores(one); }));
  }
}

}  // namespace
}  // namespace scanclean
