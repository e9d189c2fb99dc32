#include "server/session/outlier_cache.h"

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <utility>
#include <vector>

namespace scanclean {
namespace {

bool SameBrush(const Brush& a, const Brush& b) {
  return a.shape == b.shape && a.center == b.center && a.half_extents == b.half_extents &&
         a.rotation.coeffs() == b.rotation.coeffs();
}

bool SameScope(const ToolScope& a, const ToolScope& b) {
  if (a.kind != b.kind) return false;
  return a.kind != ToolScope::Kind::kBrush || SameBrush(a.brush, b.brush);
}

// True when `scores` covers exactly the points at `slots` (same ids, same order); `*same_slots`
// tells whether the slots are unchanged too (they move when the session compacts).
bool CoversExactly(const OutlierScores& scores, const PointSet& points,
                   const std::vector<Slot>& slots, bool* same_slots) {
  if (scores.size() != slots.size()) return false;
  bool same = true;
  for (std::size_t i = 0; i < slots.size(); ++i) {
    if (scores.ids[i] != points.id(slots[i])) return false;
    same &= scores.slots[i] == slots[i];
  }
  *same_slots = same;
  return true;
}

// True when `scores` covers every live point of `points`, in ascending slot order with the
// current slots: the whole-session scope needs no resolution into a slot list then.
bool CoversAllLive(const OutlierScores& scores, const PointSet& points) {
  const std::size_t n = scores.size();
  if (n != points.size() || scores.ids.size() != n) return false;
  const std::size_t slot_count = points.slot_count();
  bool same = true;
  for (std::size_t i = 0; i < n; ++i) {
    const Slot slot = scores.slots[i];
    if (slot >= slot_count || (i > 0 && slot <= scores.slots[i - 1])) return false;
    same &= points.id(slot) == scores.ids[i] && scores.ids[i] != kInvalidPointId;  // live
  }
  return same;
}

// Grows `box` by `margin` plus the rounding of float coordinates of its magnitude, so that a
// point at exactly the reach (a tie in the neighbour order) counts as inside.
Eigen::AlignedBox3f Grown(const Eigen::AlignedBox3f& box, float margin) {
  if (box.isEmpty()) return box;
  const float magnitude =
      std::max(box.min().cwiseAbs().maxCoeff(), box.max().cwiseAbs().maxCoeff());
  const float pad = margin * (1.0f + 1e-4f) + 8.0f * FLT_EPSILON * (magnitude + margin);
  return Eigen::AlignedBox3f((box.min().array() - pad).matrix(),
                             (box.max().array() + pad).matrix());
}

}  // namespace

bool SameOutlierCacheKey(const OutlierCacheKey& a, const OutlierCacheKey& b) {
  return a.client == b.client && a.k == b.k && a.skip == b.skip && a.plane_scale == b.plane_scale &&
         SameScope(a.scope, b.scope);
}

std::size_t OutlierScoresBytes(const OutlierScores& s) {
  return sizeof(OutlierScores) + s.slots.capacity() * sizeof(Slot) +
         s.ids.capacity() * sizeof(PointId) +
         (s.plane.capacity() + s.miniball.capacity() + s.reciprocity.capacity() +
          s.statistical.capacity()) *
             sizeof(float);
}

std::shared_ptr<const OutlierScores> OutlierCache::Find(const OutlierCacheKey& key) {
  std::lock_guard<std::mutex> lock(mu_);
  for (auto it = entries_.begin(); it != entries_.end(); ++it) {
    if (!SameOutlierCacheKey(it->key, key)) continue;
    entries_.splice(entries_.begin(), entries_, it);  // most recently used
    return entries_.front().scores;
  }
  return nullptr;
}

void OutlierCache::CountHit() {
  std::lock_guard<std::mutex> lock(mu_);
  ++stats_.hits;
}

void OutlierCache::Insert(const OutlierCacheKey& key, std::shared_ptr<const OutlierScores> scores,
                          const PointSet& points, const Eigen::AlignedBox3f& scope_bounds) {
  Entry entry;
  entry.key = key;
  entry.bytes = OutlierScoresBytes(*scores);
  entry.whole_session = key.scope.kind == ToolScope::Kind::kAll || !std::isfinite(scores->reach);
  if (!entry.whole_session) {
    Eigen::AlignedBox3f box =
        key.scope.kind == ToolScope::Kind::kBrush ? scope_bounds : Eigen::AlignedBox3f();
    const auto positions = points.positions();
    for (Slot s : scores->slots) {
      if (positions[s].allFinite()) box.extend(positions[s]);
    }
    entry.region = Grown(box, scores->reach);
  }
  entry.scores = std::move(scores);
  std::lock_guard<std::mutex> lock(mu_);
  ++stats_.misses;
  for (auto it = entries_.begin(); it != entries_.end(); ++it) {
    if (SameOutlierCacheKey(it->key, key)) {
      bytes_ -= it->bytes;
      entries_.erase(it);
      break;
    }
  }
  if (entry.bytes > options_.budget_bytes || options_.max_entries == 0) {
    ++stats_.evicted;
    return;
  }
  bytes_ += entry.bytes;
  entries_.push_front(std::move(entry));
  EvictLocked();
}

void OutlierCache::Refresh(const OutlierCacheKey& key,
                           std::shared_ptr<const OutlierScores> scores) {
  std::lock_guard<std::mutex> lock(mu_);
  for (Entry& e : entries_) {
    if (SameOutlierCacheKey(e.key, key)) {
      e.scores = std::move(scores);
      return;
    }
  }
}

void OutlierCache::EvictLocked() {
  while (!entries_.empty() &&
         (entries_.size() > options_.max_entries || bytes_ > options_.budget_bytes)) {
    bytes_ -= entries_.back().bytes;
    entries_.pop_back();
    ++stats_.evicted;
  }
}

void OutlierCache::OnDelta(const Delta& delta) {
  // The positions the edit touched: removed points where they were, added points where they
  // are, moved points at both ends. Other column changes leave every criterion as it was.
  std::vector<Eigen::Vector3f> touched;
  touched.reserve(delta.removed.size() + delta.added.size());
  touched.insert(touched.end(), delta.removed.positions.begin(), delta.removed.positions.end());
  touched.insert(touched.end(), delta.added.positions.begin(), delta.added.positions.end());
  for (std::size_t i = 0; i < delta.changed_after.size(); ++i) {
    const Eigen::Vector3f& before = delta.changed_before.positions[i];
    const Eigen::Vector3f& after = delta.changed_after.positions[i];
    if (before == after) continue;
    touched.push_back(before);
    touched.push_back(after);
  }
  std::lock_guard<std::mutex> lock(mu_);
  for (auto it = entries_.begin(); it != entries_.end();) {
    bool hit = false;
    if (it->whole_session) {
      hit = !touched.empty();
    } else if (!it->region.isEmpty()) {
      for (const Eigen::Vector3f& p : touched) {
        if (it->region.contains(p)) {
          hit = true;
          break;
        }
      }
    }
    if (hit) {
      bytes_ -= it->bytes;
      it = entries_.erase(it);
      ++stats_.invalidated;
    } else {
      ++it;
      ++stats_.carried;
    }
  }
}

void OutlierCache::Clear() {
  std::lock_guard<std::mutex> lock(mu_);
  entries_.clear();
  bytes_ = 0;
}

OutlierCacheStats OutlierCache::stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  OutlierCacheStats s = stats_;
  s.entries = entries_.size();
  s.bytes = bytes_;
  return s;
}

std::size_t OutlierCache::MemoryBytes() const {
  std::lock_guard<std::mutex> lock(mu_);
  return bytes_;
}

absl::StatusOr<CachedOutlierScores> ClassifyOutliersCached(
    OutlierCache& cache, const PointView& view, std::string_view client, const ToolScope& scope,
    const OutlierOptions& options, const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  if (auto s = Validate(options); !s.ok()) return s;
  if (auto s = Validate(scope); !s.ok()) return s;
  OutlierCacheKey key;
  key.client = std::string(client);
  key.scope = scope;
  key.k = options.k;
  key.skip = options.skip;
  key.plane_scale = options.plane_scale;
  std::shared_ptr<const OutlierScores> found = cache.Find(key);
  if (found != nullptr && scope.kind == ToolScope::Kind::kAll &&
      CoversAllLive(*found, view.points)) {
    cache.CountHit();
    return CachedOutlierScores{std::move(found), true};
  }
  const std::vector<Slot> slots = ResolveScope(view, scope);
  if (found != nullptr) {
    bool same_slots = true;
    if (CoversExactly(*found, view.points, slots, &same_slots)) {
      if (!same_slots) {
        auto moved = std::make_shared<OutlierScores>(*found);
        moved->slots = slots;
        found = moved;
        cache.Refresh(key, found);
      }
      cache.CountHit();
      return CachedOutlierScores{std::move(found), true};
    }
    // The scope resolves to other points now (a changed selection): classify afresh.
  }
  absl::StatusOr<OutlierScores> scores = ClassifyOutliers(view, slots, options, interrupter);
  if (!scores.ok()) return scores.status();
  auto shared = std::make_shared<const OutlierScores>(*std::move(scores));
  Eigen::AlignedBox3f scope_bounds;
  if (scope.kind == ToolScope::Kind::kBrush) {
    scope_bounds = BrushVolume(scope.brush, view.points.origin()).local_bounds();
  }
  cache.Insert(key, shared, view.points, scope_bounds);
  return CachedOutlierScores{std::move(shared), false};
}

absl::StatusOr<std::shared_ptr<const OutlierScores>> ClientOutlierScores::Classify(
    const PointView& view, const ToolScope& scope, const OutlierOptions& options,
    const Interrupter* interrupter, bool* cached) {
  absl::StatusOr<CachedOutlierScores> scores =
      ClassifyOutliersCached(cache_, view, client_, scope, options, interrupter);
  if (!scores.ok()) return scores.status();
  if (cached != nullptr) *cached = scores->cached;
  return std::move(scores->scores);
}

absl::StatusOr<Edit> RunToolWithCache(const ToolRequest& request, const PointView& view,
                                      OutlierCache& cache, std::string_view client,
                                      const Interrupter* interrupter, ToolRunInfo* info) {
  ClientOutlierScores scores(cache, client);
  return RunTool(request, view, interrupter, &scores, info);
}

}  // namespace scanclean
