// The session's outlier score cache: hits across slider moves, exact invalidation by edits
// near the scope (and carrying across edits elsewhere), bounds, and the `outliers` tool run
// from cached scores. Every cached answer is compared with a fresh ClassifyOutliers.
#include "server/session/outlier_cache.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <initializer_list>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "server/core/edit.h"
#include "server/core/hash_grid.h"
#include "server/core/knn_graph.h"
#include "server/session/session.h"
#include "server/tools/registry.h"
#include "server/tools/scope.h"

namespace scanclean {
namespace {

// `n` points on the unit sphere with radial noise (sigma 0.003) plus `outliers` scattered
// points in [-1.5, 1.5]^3, fixed seed.
PointSet NoisySphere(int n, int outliers, std::uint64_t seed = 7) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> gauss;
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  PointSet set;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    set.Add(d * (1.0f + 0.003f * gauss(rng)));
  }
  for (int i = 0; i < outliers; ++i) set.Add(Eigen::Vector3f(u(rng), u(rng), u(rng)));
  return set;
}

ToolScope BrushScope(const Eigen::Vector3d& center, double half) {
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush.shape = BrushShape::kBox;
  scope.brush.center = center;
  scope.brush.half_extents = Eigen::Vector3d::Constant(half);
  return scope;
}

ToolScope AllScope() { return ToolScope{}; }

OutlierOptions Options(int k = 16, int skip = 0) {
  OutlierOptions o;
  o.k = k;
  o.skip = skip;
  o.threads = 2;
  return o;
}

CachedOutlierScores Classify(const Session& session, const ToolScope& scope,
                             const OutlierOptions& options, const std::string& client = "a") {
  CachedOutlierScores out;
  session.ReadAt(client, [&](const SessionView& view, std::uint64_t) {
    absl::StatusOr<CachedOutlierScores> r =
        ClassifyOutliersCached(session.outlier_cache(), view, client, scope, options);
    ASSERT_TRUE(r.ok()) << r.status();
    out = *std::move(r);
  });
  return out;
}

// A classification of the session's current state that bypasses the cache, with neighbours
// searched over the whole set (a view without a grid: no classification over nearby points).
OutlierScores Fresh(const Session& session, const ToolScope& scope, const OutlierOptions& options,
                    const std::string& client = "a") {
  OutlierScores out;
  session.Read(client, [&](const SessionView& view) {
    const HashGrid no_grid;
    const PointView whole{view.points, no_grid, view.selection};
    absl::StatusOr<OutlierScores> r = ClassifyOutliers(whole, ResolveScope(view, scope), options);
    ASSERT_TRUE(r.ok()) << r.status();
    out = *std::move(r);
  });
  return out;
}

bool SameScores(const OutlierScores& a, const OutlierScores& b) {
  return a.ids == b.ids && a.plane == b.plane && a.miniball == b.miniball &&
         a.reciprocity == b.reciprocity && a.statistical == b.statistical;
}

// The session's brush-scoped classification (its near-scope path) must give exactly the
// whole-set search's scores, slots and reach. Returns the whole-set result.
OutlierScores ExpectNearEqualsWhole(const Session& session, const ToolScope& scope,
                                    const OutlierOptions& o, const std::string& label) {
  OutlierScores near;
  session.Read("a", [&](const SessionView& view) {
    absl::StatusOr<OutlierScores> r = ClassifyOutliers(view, ResolveScope(view, scope), o);
    ASSERT_TRUE(r.ok()) << r.status();
    near = *std::move(r);
  });
  OutlierScores whole = Fresh(session, scope, o);
  // An empty scope needs no search at all.
  EXPECT_TRUE(near.near_scope || near.empty()) << label << ": the whole-set search answered";
  EXPECT_TRUE(SameScores(near, whole)) << label << ", " << whole.size() << " points";
  EXPECT_EQ(near.slots, whole.slots) << label;
  EXPECT_EQ(near.reach, whole.reach) << label;
  return whole;
}

Edit AddAt(const std::vector<Eigen::Vector3f>& positions) {
  Edit edit;
  for (const Eigen::Vector3f& p : positions) edit.added.positions.push_back(p);
  return edit;
}

Edit Remove(std::vector<PointId> ids) {
  Edit edit;
  edit.removed = std::move(ids);
  return edit;
}

// The scope-external point nearest to the brush that is a neighbour of some scope point.
PointId OutsideNeighbour(const Session& session, const ToolScope& scope, const OutlierOptions& o) {
  PointId found = kInvalidPointId;
  session.Read("a", [&](const SessionView& view) {
    const std::vector<Slot> slots = ResolveScope(view, scope);
    KnnGraphOptions g;
    g.k = o.k.value();
    g.skip = o.skip.value();
    absl::StatusOr<KnnGraph> graph = BuildKnnGraph(view.points, slots, g);
    ASSERT_TRUE(graph.ok());
    for (std::size_t i = 0; i < graph->size() && found == kInvalidPointId; ++i) {
      for (Slot q : graph->Neighbors(i)) {
        if (!std::binary_search(slots.begin(), slots.end(), q)) {
          found = view.points.id(q);
          break;
        }
      }
    }
  });
  return found;
}

class OutlierCacheTest : public ::testing::Test {
 protected:
  void SetUp() override { session_ = Session::Create("s", "s", NoisySphere(40000, 200)); }
  std::unique_ptr<Session> session_;
  const ToolScope brush_ = BrushScope({0.0, 0.0, 1.0}, 0.2);
};

TEST_F(OutlierCacheTest, SecondClassificationWithOtherWeightsIsCachedAndIdentical) {
  OutlierOptions o = Options();
  const CachedOutlierScores first = Classify(*session_, brush_, o);
  EXPECT_FALSE(first.cached);
  ASSERT_GT(first.scores->size(), 100u);
  EXPECT_TRUE(std::isfinite(first.scores->reach));
  EXPECT_GT(first.scores->reach, 0.0f);

  o.combination.w_miniball = 2.0;
  o.combination.mode = OutlierCombineMode::kLinear;
  o.percent = 5.0;
  const CachedOutlierScores second = Classify(*session_, brush_, o);
  EXPECT_TRUE(second.cached);
  EXPECT_EQ(second.scores.get(), first.scores.get());
  EXPECT_TRUE(SameScores(*second.scores, Fresh(*session_, brush_, o)));

  const OutlierCacheStats stats = session_->outlier_cache().stats();
  EXPECT_EQ(stats.hits, 1u);
  EXPECT_EQ(stats.misses, 1u);
  EXPECT_EQ(stats.entries, 1u);
  EXPECT_EQ(stats.bytes, OutlierScoresBytes(*first.scores));
}

TEST_F(OutlierCacheTest, KeyIncludesClientScopeKAndSkip) {
  Classify(*session_, brush_, Options());
  EXPECT_FALSE(Classify(*session_, brush_, Options(12)).cached);
  EXPECT_FALSE(Classify(*session_, brush_, Options(16, 2)).cached);
  EXPECT_FALSE(Classify(*session_, brush_, Options(), "b").cached);
  EXPECT_TRUE(Classify(*session_, brush_, Options()).cached);  // four entries so far
  EXPECT_FALSE(Classify(*session_, BrushScope({0.0, 0.0, 1.0}, 0.21), Options()).cached);
  EXPECT_TRUE(Classify(*session_, brush_, Options()).cached);  // the k = 12 entry went
  EXPECT_EQ(session_->outlier_cache().stats().evicted, 1u);
  EXPECT_FALSE(Classify(*session_, brush_, Options(12)).cached);
}

TEST_F(OutlierCacheTest, EditFarAwayKeepsTheScoresAndTheyStayExact) {
  const CachedOutlierScores first = Classify(*session_, brush_, Options());
  // Points added and removed at the opposite pole.
  ASSERT_TRUE(session_->Apply(AddAt({{0.0f, 0.0f, -1.0f}, {0.01f, 0.0f, -1.0f}})).ok());
  std::vector<PointId> far;
  session_->Read("a", [&](const SessionView& view) {
    for (Slot s = 0; s < view.points.slot_count() && far.size() < 20; ++s) {
      if (view.points.is_live(s) && view.points.positions()[s].z() < -0.9f) {
        far.push_back(view.points.id(s));
      }
    }
  });
  ASSERT_EQ(far.size(), 20u);
  ASSERT_TRUE(session_->Apply(Remove(far)).ok());
  const CachedOutlierScores second = Classify(*session_, brush_, Options());
  EXPECT_TRUE(second.cached);
  EXPECT_TRUE(SameScores(*second.scores, Fresh(*session_, brush_, Options())));
  EXPECT_EQ(session_->outlier_cache().stats().carried, 2u);
  EXPECT_EQ(session_->outlier_cache().stats().invalidated, 0u);
}

TEST_F(OutlierCacheTest, RemovingANeighbourOutsideTheBrushInvalidates) {
  const OutlierOptions o = Options();
  const CachedOutlierScores first = Classify(*session_, brush_, o);
  const PointId neighbour = OutsideNeighbour(*session_, brush_, o);
  ASSERT_NE(neighbour, kInvalidPointId);
  ASSERT_TRUE(session_->Apply(Remove({neighbour})).ok());
  EXPECT_EQ(session_->outlier_cache().stats().invalidated, 1u);
  const CachedOutlierScores second = Classify(*session_, brush_, o);
  EXPECT_FALSE(second.cached);
  // The scope is the same, the scores are not: keeping the entry would have been wrong.
  EXPECT_EQ(second.scores->ids, first.scores->ids);
  EXPECT_FALSE(SameScores(*second.scores, *first.scores));
  EXPECT_TRUE(SameScores(*second.scores, Fresh(*session_, brush_, o)));
}

TEST_F(OutlierCacheTest, AddingInsideTheBrushInvalidates) {
  Classify(*session_, brush_, Options());
  ASSERT_TRUE(session_->Apply(AddAt({{0.0f, 0.0f, 1.05f}})).ok());
  const CachedOutlierScores second = Classify(*session_, brush_, Options());
  EXPECT_FALSE(second.cached);
  EXPECT_TRUE(SameScores(*second.scores, Fresh(*session_, brush_, Options())));
}

TEST_F(OutlierCacheTest, UndoIsAnEditToo) {
  // An edit far away and its undo: both carried.
  Classify(*session_, brush_, Options());
  ASSERT_TRUE(session_->Apply(AddAt({{0.0f, 0.0f, -1.0f}})).ok());
  ASSERT_TRUE(session_->Undo().ok());
  EXPECT_TRUE(Classify(*session_, brush_, Options()).cached);
  // An erase inside the brush, a fresh classification of the erased state, then the undo that
  // brings the points back: dropped.
  std::vector<PointId> inside;
  session_->Read("a", [&](const SessionView& view) {
    for (Slot s : ResolveScope(view, brush_)) {
      if (inside.size() < 5) inside.push_back(view.points.id(s));
    }
  });
  ASSERT_TRUE(session_->Apply(Remove(inside)).ok());
  EXPECT_FALSE(Classify(*session_, brush_, Options()).cached);
  ASSERT_TRUE(session_->Undo().ok());
  const CachedOutlierScores after_undo = Classify(*session_, brush_, Options());
  EXPECT_FALSE(after_undo.cached);
  EXPECT_TRUE(SameScores(*after_undo.scores, Fresh(*session_, brush_, Options())));
}

TEST_F(OutlierCacheTest, WholeSessionScopeIsDroppedByAnyEdit) {
  Classify(*session_, AllScope(), Options());
  EXPECT_TRUE(Classify(*session_, AllScope(), Options()).cached);
  ASSERT_TRUE(session_->Apply(AddAt({{5.0f, 5.0f, 5.0f}})).ok());
  EXPECT_FALSE(Classify(*session_, AllScope(), Options()).cached);
}

TEST_F(OutlierCacheTest, ChangesThatKeepPositionsKeepTheScores) {
  Classify(*session_, brush_, Options());
  std::vector<PointId> inside;
  session_->Read("a", [&](const SessionView& view) {
    for (Slot s : ResolveScope(view, brush_)) inside.push_back(view.points.id(s));
  });
  Edit edit;
  session_->Read(
      "a", [&](const SessionView& view) { edit.changed = GatherPoints(view.points, inside); });
  edit.add_columns = kNormalColumn;
  edit.changed.normals.assign(inside.size(), Eigen::Vector3f(0, 0, 1));
  ASSERT_TRUE(session_->Apply(edit).ok());
  EXPECT_TRUE(Classify(*session_, brush_, Options()).cached);
}

TEST_F(OutlierCacheTest, CompactionRefreshesSlotsAndKeepsTheScores) {
  const CachedOutlierScores first = Classify(*session_, brush_, Options());
  // Erase more than a quarter of the points, all far from the brush: the session compacts.
  std::vector<PointId> far;
  session_->Read("a", [&](const SessionView& view) {
    for (Slot s = 0; s < view.points.slot_count(); ++s) {
      if (view.points.is_live(s) && view.points.positions()[s].z() < 0.0f) {
        far.push_back(view.points.id(s));
      }
    }
  });
  ASSERT_GT(far.size(), 40200u / 4);
  ASSERT_TRUE(session_->Apply(Remove(far)).ok());
  const CachedOutlierScores second = Classify(*session_, brush_, Options());
  EXPECT_TRUE(second.cached);
  EXPECT_EQ(second.scores->ids, first.scores->ids);
  EXPECT_NE(second.scores->slots, first.scores->slots);
  session_->Read("a", [&](const SessionView& view) {
    EXPECT_EQ(second.scores->slots, ResolveScope(view, brush_));
  });
  EXPECT_TRUE(SameScores(*second.scores, Fresh(*session_, brush_, Options())));
}

TEST_F(OutlierCacheTest, ChangedSelectionIsClassifiedAfresh) {
  ToolScope selection;
  selection.kind = ToolScope::Kind::kSelection;
  Brush b = brush_.brush;
  ASSERT_TRUE(session_->SelectBrush("a", b, SelectOp::kAdd).ok());
  EXPECT_FALSE(Classify(*session_, selection, Options()).cached);
  EXPECT_TRUE(Classify(*session_, selection, Options()).cached);
  b.center = {0.0, 1.0, 0.0};
  ASSERT_TRUE(session_->SelectBrush("a", b, SelectOp::kAdd).ok());
  const CachedOutlierScores grown = Classify(*session_, selection, Options());
  EXPECT_FALSE(grown.cached);
  EXPECT_TRUE(SameScores(*grown.scores, Fresh(*session_, selection, Options())));
}

TEST_F(OutlierCacheTest, RandomEditsNeverLeaveStaleScores) {
  // Edits at random places, some near the brush and some far: whenever the cache answers, its
  // scores equal a fresh classification; both outcomes occur.
  std::mt19937_64 rng(99);
  std::normal_distribution<float> gauss;
  std::uniform_real_distribution<float> unit(0.0f, 1.0f);
  const OutlierOptions o = Options(8, 1);
  int hits = 0, misses = 0;
  for (int round = 0; round < 30; ++round) {
    const CachedOutlierScores r = Classify(*session_, brush_, o);
    (r.cached ? hits : misses) += 1;
    ASSERT_TRUE(SameScores(*r.scores, Fresh(*session_, brush_, o))) << "round " << round;
    // A point on the sphere near the brush's pole (within ~0.4) or anywhere.
    Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
    if (unit(rng) < 0.5f) d = Eigen::Vector3f(0.4f * gauss(rng), 0.4f * gauss(rng), 1.0f);
    d.normalize();
    if (unit(rng) < 0.5f) {
      ASSERT_TRUE(session_->Apply(AddAt({d})).ok());
    } else {
      PointId nearest = kInvalidPointId;
      float best = 1e9f;
      session_->Read("a", [&](const SessionView& view) {
        for (Slot s = 0; s < view.points.slot_count(); ++s) {
          if (!view.points.is_live(s)) continue;
          const float dist = (view.points.positions()[s] - d).squaredNorm();
          if (dist < best) {
            best = dist;
            nearest = view.points.id(s);
          }
        }
      });
      ASSERT_TRUE(session_->Apply(Remove({nearest})).ok());
    }
  }
  EXPECT_GT(hits, 3);
  EXPECT_GT(misses, 3);
}

TEST_F(OutlierCacheTest, OutliersToolReusesTheScoresAndRemovesTheSame) {
  // The neighbourhood of Options() (k 16, skip 0): the cache key is the options as given.
  ToolParams params = {{"w_miniball", "1"}, {"percent", "3"}, {"k", "16"}, {"skip", "0"}};
  params["brush"] = "box:0,0,1,0.2,0.2,0.2";
  absl::StatusOr<ToolRequest> request = MakeToolRequest("outliers", params);
  ASSERT_TRUE(request.ok()) << request.status();
  OutlierOptions o = Options();
  Classify(*session_, request->scope, o);
  Edit expected;
  session_->Read("a", [&](const SessionView& view) {
    absl::StatusOr<Edit> e = RunTool(*request, view);
    ASSERT_TRUE(e.ok());
    expected = *std::move(e);
  });
  ASSERT_FALSE(expected.removed.empty());
  ToolRunInfo info;
  std::vector<PointId> removed;
  absl::StatusOr<ApplyResult> r =
      session_->ApplyTool("outliers", "a", [&](const SessionView& view) -> absl::StatusOr<Edit> {
        absl::StatusOr<Edit> e =
            RunToolWithCache(*request, view, session_->outlier_cache(), "a", nullptr, &info);
        if (e.ok()) removed = e->removed;
        return e;
      });
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_TRUE(info.scored);
  EXPECT_TRUE(info.scores_cached);
  EXPECT_EQ(removed, expected.removed);
  EXPECT_EQ(r->removed, expected.removed.size());
  // The removal lies inside the scope: the entry is gone.
  EXPECT_EQ(session_->outlier_cache().stats().entries, 0u);
}

// The cache is offered to every tool; only those that score points use it and say so.
TEST_F(OutlierCacheTest, OtherToolsIgnoreTheCache) {
  absl::StatusOr<ToolRequest> request = ParseToolStep("normals k=8");
  ASSERT_TRUE(request.ok()) << request.status();
  ToolRunInfo info;
  info.scored = info.scores_cached = true;  // reset by the run
  session_->Read("a", [&](const SessionView& view) {
    ASSERT_TRUE(
        RunToolWithCache(*request, view, session_->outlier_cache(), "a", nullptr, &info).ok());
  });
  EXPECT_FALSE(info.scored);
  EXPECT_FALSE(info.scores_cached);
  EXPECT_EQ(session_->outlier_cache().stats().misses, 0u);
}

TEST_F(OutlierCacheTest, OutliersToolWithBadOptionsFailsLikeRunTool) {
  ToolRequest request;
  request.tool = "outliers";
  request.params = {{"k", "2"}};
  absl::StatusOr<Edit> e = absl::UnknownError("not run");
  session_->Read("a", [&](const SessionView& view) {
    e = RunToolWithCache(request, view, session_->outlier_cache(), "a");
  });
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(e.status().message().find("k"), std::string::npos);
}

TEST_F(OutlierCacheTest, CancelledClassificationIsNotCached) {
  Interrupter cancelled;
  cancelled.Cancel();
  session_->Read("a", [&](const SessionView& view) {
    absl::StatusOr<CachedOutlierScores> r =
        ClassifyOutliersCached(session_->outlier_cache(), view, "a", brush_, Options(), &cancelled);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kCancelled);
  });
  EXPECT_EQ(session_->outlier_cache().stats().entries, 0u);
}

TEST(OutlierCacheBoundsTest, KeepsAtMostMaxEntriesAndTheByteBudget) {
  std::unique_ptr<Session> session = Session::Create("s", "s", NoisySphere(5000, 0));
  OutlierCache::Options options;
  options.max_entries = 2;
  OutlierCache cache(options);
  auto classify = [&](const ToolScope& scope) {
    session->Read("a", [&](const SessionView& view) {
      ASSERT_TRUE(ClassifyOutliersCached(cache, view, "a", scope, Options()).ok());
    });
  };
  classify(BrushScope({0, 0, 1}, 0.3));
  classify(BrushScope({0, 0, -1}, 0.3));
  classify(BrushScope({0, 1, 0}, 0.3));
  EXPECT_EQ(cache.stats().entries, 2u);
  EXPECT_EQ(cache.stats().evicted, 1u);
  // The least recently used (the first) went.
  session->Read("a", [&](const SessionView& view) {
    EXPECT_TRUE(
        ClassifyOutliersCached(cache, view, "a", BrushScope({0, 1, 0}, 0.3), Options())->cached);
    EXPECT_FALSE(
        ClassifyOutliersCached(cache, view, "a", BrushScope({0, 0, 1}, 0.3), Options())->cached);
  });

  OutlierCache::Options tiny;
  tiny.budget_bytes = 1024;
  OutlierCache small(tiny);
  session->Read("a", [&](const SessionView& view) {
    ASSERT_TRUE(ClassifyOutliersCached(small, view, "a", AllScope(), Options()).ok());
  });
  EXPECT_EQ(small.stats().entries, 0u);
  EXPECT_EQ(small.stats().bytes, 0u);
}

TEST(ClassifyNearScopeTest, BrushScopesScoreAsOverTheWholeSet) {
  // ClassifyOutliers classifies small scopes over the points near them; the scores must be
  // those of a search over the whole set, for any brush, k and skip (with scattered outliers,
  // whose neighbourhoods reach far).
  std::unique_ptr<Session> session = Session::Create("s", "s", NoisySphere(40000, 400, 3));
  std::mt19937_64 rng(5);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int round = 0; round < 12; ++round) {
    const Eigen::Vector3d centre =
        Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)).normalized() *
        (round % 3 == 0 ? 1.3 : 1.0);
    const ToolScope scope = BrushScope(centre, 0.05 + 0.25 * unit(rng));
    const OutlierOptions o = Options(3 + round * 7, round % 4 == 0 ? 0 : round);
    ExpectNearEqualsWhole(*session, scope, o, "round " + std::to_string(round));
  }
}

TEST(ClassifyNearScopeTest, FarReachingRowsOfScatteredOutliersScoreAsOverTheWholeSet) {
  // Sparse outliers far off the surface have rows reaching much farther than the brush; so do
  // their neighbours outside the brush. Brushes centred on outliers, on the surface beneath
  // them and across a whole cap, thin and wide, for several k, skip and plane scales: the
  // scores, slots and reach must be those of the whole-set search.
  PointSet set = NoisySphere(30000, 300, 11);
  std::mt19937_64 rng(13);
  std::uniform_real_distribution<float> wide(-3.0f, 3.0f);
  std::vector<Eigen::Vector3f> far;
  for (int i = 0; i < 60; ++i) {
    far.emplace_back(wide(rng), wide(rng), wide(rng));
    set.Add(far.back());
  }
  // A tight pair off the surface: each is the other's nearest, the rest of the row is far.
  set.Add(Eigen::Vector3f(0.0f, 0.0f, 1.25f));
  set.Add(Eigen::Vector3f(0.0f, 0.001f, 1.25f));
  std::unique_ptr<Session> session = Session::Create("s", "s", std::move(set));
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const OutlierPlaneScale scales[] = {OutlierPlaneScale::kLocal, OutlierPlaneScale::kNeighbourhood,
                                      OutlierPlaneScale::kConsensus};
  for (int round = 0; round < 14; ++round) {
    Eigen::Vector3d centre;
    if (round == 0) {
      centre = Eigen::Vector3d(0.0, 0.0, 1.0);  // the cap below the pair, and the pair
    } else if (round % 2 == 1) {
      centre = far[static_cast<std::size_t>(round) % far.size()].cast<double>();
      if (round % 4 == 1) centre = centre.normalized();  // the surface beneath it
    } else {
      centre = Eigen::Vector3d(unit(rng) - 0.5, unit(rng) - 0.5, unit(rng) - 0.5).normalized();
    }
    const double half = round == 0 ? 0.3 : (round % 3 == 0 ? 0.02 : 0.05 + 0.3 * unit(rng));
    const ToolScope scope = BrushScope(centre, half);
    OutlierOptions o = Options(round % 5 == 0 ? 40 : 8 + round, round % 3 == 1 ? 5 : 0);
    o.plane_scale = scales[round % 3];
    ExpectNearEqualsWhole(*session, scope, o, "round " + std::to_string(round));
  }
}

TEST(ClassifyNearScopeTest, NeighboursBeyondTheCopiedBoxAreFetchedPerRow) {
  // A dense plane and, far above it, a vertical column of points 0.01 apart; the brush holds
  // the column only. The lowest column point's row reaches 0.16 up the column, and a pair of
  // points 0.14 below it belong to its true row. Whether the pair lies outside the box of the
  // scope's bounds grown by two cells depends on the grid's cell estimate (0.12 today: inside);
  // the next test lays its points out in cell units so that it always does.
  PointSet set;
  for (int i = 0; i < 200; ++i) {
    for (int j = 0; j < 200; ++j) set.Add(Eigen::Vector3f(0.01f * i, 0.01f * j, 0.0f));
  }
  for (int i = 0; i < 30; ++i) set.Add(Eigen::Vector3f(1.0f, 1.0f, 0.5f + 0.01f * i));
  set.Add(Eigen::Vector3f(1.0f, 1.0f, 0.36f));
  set.Add(Eigen::Vector3f(1.002f, 1.0f, 0.36f));
  std::unique_ptr<Session> session = Session::Create("s", "s", std::move(set));
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush.shape = BrushShape::kBox;
  scope.brush.center = Eigen::Vector3d(1.0, 1.0, 0.645);
  scope.brush.half_extents = Eigen::Vector3d(0.005, 0.005, 0.15);
  for (int k : {16, 20}) {
    const OutlierOptions o = Options(k, 0);
    const OutlierScores whole = ExpectNearEqualsWhole(*session, scope, o, "k " + std::to_string(k));
    ASSERT_EQ(whole.size(), 30u);
  }
}

// Laid out in units of the session's grid cell (cs), so that the box of the scope's bounds
// grown by two cells leaves out chosen points whatever the cell estimate: a dense plane, at
// `height` cells above it a column of 30 points cs / 2 apart (the scope, a thin box brush
// around it), and for each of `pair_depths` a pair of points (0.1 cs apart) that many cells
// below the column's lowest point.
struct ColumnAbovePlane {
  std::unique_ptr<Session> session;
  ToolScope scope;
};

ColumnAbovePlane MakeColumnAbovePlane(float height, std::initializer_list<float> pair_depths) {
  auto plane = [] {
    PointSet set;
    for (int i = 0; i < 200; ++i) {
      for (int j = 0; j < 200; ++j) set.Add(Eigen::Vector3f(0.01f * i, 0.01f * j, 0.0f));
    }
    return set;
  };
  float cs = 0.0f;
  {
    std::unique_ptr<Session> probe = Session::Create("s", "s", plane());
    probe->Read("a", [&](const SessionView& view) { cs = view.grid.cell_size(); });
  }
  EXPECT_GT(cs, 0.0f);
  PointSet set = plane();
  const float z0 = height * cs;
  for (int i = 0; i < 30; ++i) set.Add(Eigen::Vector3f(1.0f, 1.0f, z0 + 0.5f * cs * i));
  for (float depth : pair_depths) {
    set.Add(Eigen::Vector3f(1.0f, 1.0f, z0 - depth * cs));
    set.Add(Eigen::Vector3f(1.0f + 0.1f * cs, 1.0f, z0 - depth * cs));
  }
  ColumnAbovePlane out;
  out.session = Session::Create("s", "s", std::move(set));
  out.session->Read("a", [&](const SessionView& view) { EXPECT_EQ(view.grid.cell_size(), cs); });
  out.scope.kind = ToolScope::Kind::kBrush;
  out.scope.brush.shape = BrushShape::kBox;
  out.scope.brush.center = Eigen::Vector3d(1.0, 1.0, z0 + 0.25 * cs * 29);
  out.scope.brush.half_extents = Eigen::Vector3d(0.001, 0.001, 0.25 * cs * 29 + 0.1 * cs);
  return out;
}

TEST(ClassifyNearScopeTest, RowsReachingPastTheBoxTakeTheFetchedPointsIntoTheirRows) {
  // The column 20 cells up (its rows stay far from the plane) and a pair 3 cs below its
  // lowest point, outside the box but inside that point's row (16 neighbours up the column
  // reach 8 cs). Only the merge of the fetched points gives the whole-set rows.
  const ColumnAbovePlane f = MakeColumnAbovePlane(20.0f, {3.0f});
  for (int k : {16, 20}) {
    const OutlierScores whole =
        ExpectNearEqualsWhole(*f.session, f.scope, Options(k, 0), "k " + std::to_string(k));
    ASSERT_EQ(whole.size(), 30u);
  }
}

TEST(ClassifyNearScopeTest, SecondRingRowsPastTheBoxAreFetchedToo) {
  // The consensus scale pools the noise of the rows of the scope rows' members outside the
  // scope (first ring) and of their rows' members (second ring). With k = 8: a pair A 2.9 cs
  // below the column's lowest point (in that point's row, outside the box), and a pair B 3 cs
  // below A: in A's row, in no scope row, and with a row of its own (A, B's mate, the
  // column's lowest points) that lies wholly outside the box.
  const ColumnAbovePlane f = MakeColumnAbovePlane(30.0f, {2.9f, 5.9f});
  for (OutlierPlaneScale scale :
       {OutlierPlaneScale::kConsensus, OutlierPlaneScale::kNeighbourhood}) {
    OutlierOptions o = Options(8, 0);
    o.plane_scale = scale;
    const OutlierScores whole =
        ExpectNearEqualsWhole(*f.session, f.scope, o, std::string(OutlierPlaneScaleName(scale)));
    ASSERT_EQ(whole.size(), 30u);
  }
}

TEST(OutlierScoresReachTest, IsTheScopeReachPlusTheBoundaryReach) {
  // Ten points on a line, one unit apart; the scope is the point at x = 5, k = 3.
  PointSet line;
  for (int i = 0; i < 10; ++i) line.Add(Eigen::Vector3f(static_cast<float>(i), 0.0f, 0.0f));
  HashGrid grid(1.0f);
  grid.Build(line);
  const Selection none;
  const PointView view{line, grid, none};
  OutlierOptions o;
  o.k = 3;
  o.skip = 0;
  o.plane_scale = OutlierPlaneScale::kNeighbourhood;
  const std::vector<Slot> scope = {5};
  absl::StatusOr<OutlierScores> s = ClassifyOutliers(view, scope, o);
  ASSERT_TRUE(s.ok());
  // N_5 = {4, 6, 3} (the tie at distance 2 goes to the lower slot): reach 2. Rows of 4, 6
  // and 3 reach 2 as well.
  EXPECT_FLOAT_EQ(s->reach, 4.0f);
  // The consensus scale also reads the rows of the second ring (N_4, N_6 and N_3 hold 2, 7
  // and 1 outside the first), which reach 2 from points up to 4 away.
  o.plane_scale = OutlierPlaneScale::kConsensus;
  s = ClassifyOutliers(view, scope, o);
  ASSERT_TRUE(s.ok());
  EXPECT_FLOAT_EQ(s->reach, 6.0f);
  // A point added 6.5 away, beyond the second ring's rows, changes no score.
  {
    PointSet moved = line;
    moved.Add(Eigen::Vector3f(11.5f, 0.0f, 0.0f));
    HashGrid moved_grid(1.0f);
    moved_grid.Build(moved);
    const PointView moved_view{moved, moved_grid, none};
    absl::StatusOr<OutlierScores> t = ClassifyOutliers(moved_view, scope, o);
    ASSERT_TRUE(t.ok());
    EXPECT_EQ(t->plane, s->plane);
    EXPECT_EQ(t->miniball, s->miniball);
    EXPECT_EQ(t->reciprocity, s->reciprocity);
  }
  // Every point in the scope: no boundary rows.
  const std::vector<Slot> all = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9};
  s = ClassifyOutliers(view, all, o);
  ASSERT_TRUE(s.ok());
  EXPECT_FLOAT_EQ(s->reach, 3.0f);  // the end points' third neighbour is 3 away
  // Fewer than l + k + 1 points: every point is everyone's neighbour.
  o.skip = 7;
  s = ClassifyOutliers(view, scope, o);
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE(std::isinf(s->reach));
}

}  // namespace
}  // namespace scanclean
