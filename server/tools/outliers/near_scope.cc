#include "server/tools/outliers/near_scope.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <iterator>
#include <limits>
#include <utility>
#include <vector>

#include "server/core/grid_knn.h"
#include "server/core/knn_graph.h"
#include "server/tools/outliers/criteria.h"
#include "server/tools/outliers/rows.h"
#include "server/tools/tool_util.h"

namespace scanclean::outliers_internal {
namespace {

// The brush path's grid over the points near the scope: cells of this fraction of the session
// grid's cell (about one 16-neighbour row's radius), scanned up to kGridKnnRings rings.
constexpr float kGridKnnCellRatio = 1.0f;
constexpr int kGridKnnRings = 2;
// The brush path's growing searches for rows with no bound stop at this radius (scan units).
constexpr float kWidestSearch = 1e30f;

// Grows a distance `r` from a point of coordinate magnitude up to `magnitude` by the rounding
// of float distance computations, so that every point whose computed distance is at most `r`
// lies within the returned radius (and within the radius of any other rounding of it).
inline float SafeRadius(float r, float magnitude) {
  return r * (1.0f + 1e-5f) + 16.0f * FLT_EPSILON * (magnitude + r);
}

bool BallInBox(const Eigen::Vector3f& c, float r, const Eigen::AlignedBox3f& box) {
  return (c.array() - r >= box.min().array()).all() && (c.array() + r <= box.max().array()).all();
}

}  // namespace

std::optional<absl::StatusOr<OutlierScores>> ClassifyNearScope(const PointView& view,
                                                               std::span<const Slot> scope_slots,
                                                               const OutlierOptions& options,
                                                               const Interrupter* interrupter) {
  const PointSet& points = view.points;
  if (view.grid.size() != points.size() || points.size() < 4096) return std::nullopt;
  const std::vector<Slot> scope = LiveSortedSlots(points, scope_slots);
  if (scope.empty() || scope.size() * 4 > points.size()) return std::nullopt;
  const auto positions = points.positions();
  Eigen::AlignedBox3f bounds;
  for (Slot s : scope) {
    if (positions[s].allFinite()) bounds.extend(positions[s]);
  }
  if (bounds.isEmpty()) return std::nullopt;
  const float magnitude =
      std::max(bounds.min().cwiseAbs().maxCoeff(), bounds.max().cwiseAbs().maxCoeff());
  // l + k neighbours plus the query point itself (when it is in C0): the last of them bounds
  // the (l+k)-th distance. A grid cell holds a few tens of surface points, so a surface row
  // of 16 neighbours spans about one cell (longer rows grow as the square root of their
  // length); a margin of two keeps the rows of the points just outside the scope inside the
  // box as well, and only far-reaching rows fetch.
  const int wanted = ChosenK(options) + ChosenSkip(options) + 1;
  const std::size_t stride = static_cast<std::size_t>(wanted);
  const float margin =
      2.0f * view.grid.cell_size() * std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f));
  const Eigen::AlignedBox3f box((bounds.min().array() - margin).matrix(),
                                (bounds.max().array() + margin).matrix());
  std::vector<Slot> near;  // C0, ascending slots
  view.grid.ForEachInBox(points, box, [&](Slot slot) { near.push_back(slot); });
  for (Slot s : scope) {
    if (!positions[s].allFinite()) near.push_back(s);  // the finite ones are in the box
  }
  SortUniqueSlots(&near);
  if (near.size() * 2 > points.size()) return std::nullopt;
  std::vector<Eigen::Vector3f> near_positions(near.size());
  for (std::size_t i = 0; i < near.size(); ++i) near_positions[i] = positions[near[i]];
  // Rows are answered by a grid over C0 (exactly the tree's lists, see GridKnn): within a
  // couple of rings for surface points, with every ring allowed for the few far-reaching rows
  // (scattered outliers) and queries off C0.
  GridKnn grid_knn;
  grid_knn.Build(near_positions, kGridKnnCellRatio * view.grid.cell_size() *
                                     std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f)));
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");

  // What each point of C0 is for the collection of the rings (both lists are sorted).
  constexpr std::uint8_t kInScope = 1, kInFirstRing = 2;
  std::vector<std::uint8_t> c0_role(near.size(), 0);
  for (std::size_t i = 0, j = 0; i < scope.size(); ++i) {
    while (near[j] != scope[i]) ++j;
    c0_role[j] = kInScope;
  }
  tbb::task_arena arena(ResolveThreads(options.threads));
  // The l+k+1 nearest over C0 of each query, `stride` per query (none for a non-finite one),
  // and the radius within which the query's row must be completed over the session (0 when
  // the C0 list is the row): when the bound's ball leaves the box, the ball holds at least
  // the l+k+1 points of the C0 list, so the nearest l+k+1 session points within it (found on
  // the session grid, nearest cells first, squared distances as the tree computes them, ties
  // by slot) are the whole set's row.
  struct Nearest {
    std::size_t stride = 0;
    std::vector<Neighbor> found;
    std::vector<std::uint16_t> count;
    std::vector<float> complete_within;
    std::vector<std::uint32_t> order;  // the queries in spatial order
    std::span<const Neighbor> Of(std::size_t i) const {
      return {found.data() + i * stride, count[i]};
    }
  };
  // `marks`, when given, gets a 1 for every C0 point of role 0 in a row that needs no
  // completion (the rows' members outside the scope and the rings found so far).
  // Queries run in Morton order of their positions, so that consecutive ones visit the same
  // cells (the order of work only, never a result).
  auto nearest_in_c0 = [&](const std::vector<Slot>& queries, Nearest* out,
                           std::vector<std::uint8_t>* marks) {
    out->stride = stride;
    out->found.assign(queries.size() * stride, Neighbor{});
    out->count.assign(queries.size(), 0);
    out->complete_within.assign(queries.size(), 0.0f);
    arena.execute([&] {
      out->order = SpatialOrder(positions, queries);
      const std::vector<std::uint32_t>& order = out->order;
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, queries.size(), 256),
          [&](const tbb::blocked_range<std::size_t>& range) {
            std::vector<Neighbor> found;
            found.reserve(stride);
            // The previous query's list bounds this one's last distance by
            // |p - previous| + its last distance (consecutive queries are close).
            Eigen::Vector3f previous = Eigen::Vector3f::Zero();
            float previous_reach = -1.0f;
            for (std::size_t o = range.begin(); o != range.end(); ++o) {
              const std::size_t i = order[o];
              const Eigen::Vector3f& p = positions[queries[i]];
              if (!p.allFinite()) continue;  // no row
              float bound = std::numeric_limits<float>::infinity();
              if (previous_reach >= 0.0f) {
                const double r =
                    (static_cast<double>(previous_reach) + (p - previous).cast<double>().norm()) *
                        (1.0 + 1e-4) +
                    1e-6 * static_cast<double>(magnitude);
                bound = static_cast<float>(r * r);
              }
              previous_reach = -1.0f;
              if (!grid_knn.Knn(p, wanted, kGridKnnRings, &found, bound)) {
                grid_knn.Knn(p, wanted, GridKnn::kAllRings, &found);
              } else if (found.size() == stride) {
                previous = p;
                previous_reach = std::sqrt(found.back().dist2);
              }
              std::copy(found.begin(), found.end(),
                        out->found.begin() + static_cast<std::ptrdiff_t>(i * stride));
              out->count[i] = static_cast<std::uint16_t>(found.size());
              if (found.empty()) continue;
              if (found.size() < stride) {
                // C0 holds fewer points than a row (a brush around a lone
                // outlier): the row is searched for over the session.
                out->complete_within[i] = std::numeric_limits<float>::infinity();
                continue;
              }
              const float safe = SafeRadius(std::sqrt(found.back().dist2),
                                            std::max(magnitude, p.cwiseAbs().maxCoeff()));
              if (!BallInBox(p, safe, box)) {
                out->complete_within[i] = safe;
              } else if (marks != nullptr) {
                for (const Neighbor& nb : found) {
                  if (c0_role[nb.slot] == 0) {
                    std::atomic_ref<std::uint8_t>((*marks)[nb.slot])
                        .store(1, std::memory_order_relaxed);
                  }
                }
              }
            }
          });
    });
  };
  // The rows whose C0 list is not known to be the whole set's (their ball leaves the box and
  // the session has points there), completed over the session: per query the index of its
  // completed row (kNoRow for none), the rows in global slots.
  struct Completed {
    std::vector<std::uint32_t> index;
    std::vector<std::vector<Neighbor>> rows;
    const std::vector<Neighbor>* Of(std::size_t i) const {
      return index[i] == kNoRow ? nullptr : &rows[index[i]];
    }
  };
  std::vector<Slot> fetched;  // members of completed rows outside the box
  // Completes the rows of `queries` (C0 lists `near_c0`) that need it, in parallel, and
  // appends their members (global slots) to `members` when given.
  auto complete_all = [&](const std::vector<Slot>& queries, const Nearest& near_c0,
                          Completed* completed, std::vector<Slot>* members) {
    completed->index.assign(queries.size(), kNoRow);
    std::vector<std::uint32_t> wanted_rows;
    for (std::size_t i = 0; i < queries.size(); ++i) {
      if (near_c0.complete_within[i] > 0.0f) wanted_rows.push_back(static_cast<std::uint32_t>(i));
    }
    completed->rows.assign(wanted_rows.size(), {});
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, wanted_rows.size(), 16),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          for (std::size_t j = range.begin(); j != range.end(); ++j) {
                            const std::uint32_t i = wanted_rows[j];
                            const Eigen::Vector3f& p = positions[queries[i]];
                            std::vector<Neighbor>& row = completed->rows[j];
                            const float within = near_c0.complete_within[i];
                            if (std::isfinite(within)) {
                              view.grid.KnnSearch(points, p, wanted, within, &row);
                              continue;
                            }
                            // No bound from C0: balls growing by 4x until one holds a row
                            // (or every point of the session).
                            for (float r = margin;; r *= 4.0f) {
                              view.grid.KnnSearch(points, p, wanted, r, &row);
                              if (row.size() >= stride || r > kWidestSearch) break;
                            }
                          }
                        });
    });
    for (std::size_t j = 0; j < wanted_rows.size(); ++j) {
      completed->index[wanted_rows[j]] = static_cast<std::uint32_t>(j);
      for (const Neighbor& nb : completed->rows[j]) {
        if (!box.contains(positions[nb.slot])) fetched.push_back(nb.slot);
        if (members != nullptr) members->push_back(nb.slot);
      }
    }
  };
  // The marked C0 points and the points of `far` (any order, repeats), ascending, without
  // repeats and without the points of `a` and `b` (both sorted).
  auto ring_of = [&](const std::vector<std::uint8_t>& marks, std::vector<Slot> far,
                     const std::vector<Slot>& a, const std::vector<Slot>& b) {
    SortUniqueSlots(&far);
    std::vector<Slot> rest, far_rest;
    std::set_difference(far.begin(), far.end(), a.begin(), a.end(), std::back_inserter(rest));
    std::set_difference(rest.begin(), rest.end(), b.begin(), b.end(), std::back_inserter(far_rest));
    std::vector<Slot> marked, ring;
    for (std::size_t c = 0; c < marks.size(); ++c) {
      if (marks[c] != 0) marked.push_back(near[c]);
    }
    ring.reserve(marked.size() + far_rest.size());
    std::set_union(marked.begin(), marked.end(), far_rest.begin(), far_rest.end(),
                   std::back_inserter(ring));
    return ring;
  };

  Nearest scope_near;
  std::vector<std::uint8_t> marks(near.size(), 0);
  nearest_in_c0(scope, &scope_near, &marks);
  Completed scope_completed;
  std::vector<Slot> far;
  complete_all(scope, scope_near, &scope_completed, &far);
  // The scope rows' members outside the scope.
  const std::vector<Slot> outside = ring_of(marks, std::move(far), scope, {});
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  // The consensus scale also reads the rows of the members of the boundary rows (the second
  // ring), found the same way.
  const bool two_rings = options.plane_scale == OutlierPlaneScale::kConsensus;
  for (std::size_t i = 0, c = 0; i < outside.size(); ++i) {
    while (c < near.size() && near[c] < outside[i]) ++c;
    if (c < near.size() && near[c] == outside[i]) c0_role[c] = kInFirstRing;
  }
  Nearest outside_near;
  std::fill(marks.begin(), marks.end(), 0);
  nearest_in_c0(outside, &outside_near, two_rings ? &marks : nullptr);
  Completed outside_completed;
  far.clear();
  complete_all(outside, outside_near, &outside_completed, two_rings ? &far : nullptr);
  std::vector<Slot> second;  // the boundary rows' members outside the scope and `outside`
  Nearest second_near;
  Completed second_completed;
  if (two_rings) {
    second = ring_of(marks, std::move(far), scope, outside);
    if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
    nearest_in_c0(second, &second_near, nullptr);
    complete_all(second, second_near, &second_completed, nullptr);
  }

  // C = C0 and the members of completed rows outside the box, ascending slots.
  SortUniqueSlots(&fetched);
  std::vector<Slot> all;
  all.reserve(near.size() + fetched.size());
  std::merge(near.begin(), near.end(), fetched.begin(), fetched.end(), std::back_inserter(all));
  if (all.size() * 2 > points.size()) return std::nullopt;
  // The indices into `all` of the ascending `slots` (each one in `all`), by one merge walk.
  auto locals_of = [&all](const std::vector<Slot>& slots) {
    std::vector<Slot> local(slots.size());
    for (std::size_t i = 0, c = 0; i < slots.size(); ++i) {
      while (all[c] != slots[i]) ++c;
      local[i] = static_cast<Slot>(c);
    }
    return local;
  };
  auto local_of = [&all](Slot slot) {
    return static_cast<Slot>(std::lower_bound(all.begin(), all.end(), slot) - all.begin());
  };
  const std::vector<Slot> near_local = locals_of(near);
  std::vector<Eigen::Vector3f> local_positions(all.size());
  for (std::size_t c = 0; c < all.size(); ++c) local_positions[c] = positions[all[c]];

  // The rows of `queries` (local ids `local`) in C's numbering.
  auto rows_of = [&](const std::vector<Slot>& local, const Nearest& near_c0,
                     const Completed& completed, KnnGraph* table) {
    *table = KnnGraph(ChosenK(options), ChosenSkip(options), local.size());
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, local.size(), 256),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          std::vector<Neighbor> found;
                          for (std::size_t i = range.begin(); i != range.end(); ++i) {
                            if (const std::vector<Neighbor>* row = completed.Of(i)) {
                              found.assign(row->begin(), row->end());
                              for (Neighbor& nb : found) nb.slot = local_of(nb.slot);
                            } else {
                              const std::span<const Neighbor> c0 = near_c0.Of(i);
                              found.assign(c0.begin(), c0.end());
                              for (Neighbor& nb : found) nb.slot = near_local[nb.slot];
                            }
                            table->SetRow(i, local[i], &found);
                          }
                        });
    });
  };
  const std::vector<Slot> scope_local = locals_of(scope);
  const std::vector<Slot> outside_local = locals_of(outside);
  const std::vector<Slot> second_local = locals_of(second);
  KnnGraph scope_rows, outside_rows, second_rows;
  rows_of(scope_local, scope_near, scope_completed, &scope_rows);
  rows_of(outside_local, outside_near, outside_completed, &outside_rows);
  if (two_rings) rows_of(second_local, second_near, second_completed, &second_rows);
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");

  // The boundary rows: those of the scope rows' members outside the scope and, for the
  // consensus scale, of their rows' members outside both, exactly as ClassifyOver collects
  // them (the reach counts only these). Per point of C: what it is (kScope, kBoundary for a
  // boundary row, marked in parallel) and where its row is.
  constexpr std::uint8_t kScope = 1, kBoundary = 2;
  std::vector<std::uint8_t> role(all.size(), 0);
  for (Slot c : scope_local) role[c] = kScope;
  std::vector<std::uint32_t> row_at(all.size(), kNoRow);  // row of outside_rows / second_rows
  constexpr std::uint32_t kSecondTable = 0x80000000u;
  for (std::size_t i = 0; i < outside_local.size(); ++i) {
    row_at[outside_local[i]] = static_cast<std::uint32_t>(i);
  }
  for (std::size_t i = 0; i < second_local.size(); ++i) {
    row_at[second_local[i]] = static_cast<std::uint32_t>(i) | kSecondTable;
  }
  // Marks the members of role 0 of `rows` (rows [0, count), or those listed in `which`).
  auto mark_members = [&](const KnnGraph& table, const std::vector<Slot>* which,
                          std::size_t count) {
    arena.execute([&] {
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, count, 512),
          [&](const tbb::blocked_range<std::size_t>& range) {
            for (std::size_t j = range.begin(); j != range.end(); ++j) {
              const std::size_t r = which == nullptr ? j : row_at[(*which)[j]];
              for (Slot q : table.Neighbors(r)) {
                if (std::atomic_ref<std::uint8_t>(role[q]).load(std::memory_order_relaxed) == 0) {
                  std::atomic_ref<std::uint8_t>(role[q]).store(kBoundary,
                                                               std::memory_order_relaxed);
                }
              }
            }
          });
    });
  };
  auto boundary_points = [&] {
    std::vector<Slot> out;
    for (std::size_t c = 0; c < role.size(); ++c) {
      if (role[c] == kBoundary) out.push_back(static_cast<Slot>(c));
    }
    return out;
  };
  mark_members(scope_rows, nullptr, scope_local.size());
  std::vector<Slot> extra = boundary_points();
  // The first ring's rows are all in outside_rows (their points are `outside`); cannot fail,
  // the whole set answers should it ever.
  if (two_rings) {
    for (Slot c : extra) {
      if (row_at[c] == kNoRow || (row_at[c] & kSecondTable) != 0) return std::nullopt;
    }
    mark_members(outside_rows, &extra, extra.size());
    extra = boundary_points();
  }
  KnnGraph extra_rows(ChosenK(options), ChosenSkip(options), extra.size());
  for (std::size_t j = 0; j < extra.size(); ++j) {
    const std::uint32_t at = row_at[extra[j]];
    if (at == kNoRow) return std::nullopt;
    if ((at & kSecondTable) != 0) {
      extra_rows.CopyRow(j, second_rows, at & ~kSecondTable);
    } else {
      extra_rows.CopyRow(j, outside_rows, at);
    }
  }

  OutlierScores scores;
  scores.k = ChosenK(options);
  scores.skip = ChosenSkip(options);
  scores.plane_scale = options.plane_scale;
  scores.slots = scope_local;
  const std::size_t n = scores.slots.size();
  scores.plane.assign(n, 0.0f);
  scores.miniball.assign(n, 0.0f);
  scores.reciprocity.assign(n, 0.0f);
  scores.statistical.assign(n, 0.0f);
  if (absl::Status status =
          ScoreRows(std::span<const Eigen::Vector3f>(local_positions), scope_rows, extra,
                    extra_rows, options, interrupter, arena, scope_near.order, &scores);
      !status.ok()) {
    return absl::StatusOr<OutlierScores>(status);
  }
  scores.near_scope = true;
  scores.ids.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    scores.slots[i] = all[scores.slots[i]];
    scores.ids[i] = points.id(scores.slots[i]);
  }
  return absl::StatusOr<OutlierScores>(std::move(scores));
}

}  // namespace scanclean::outliers_internal
