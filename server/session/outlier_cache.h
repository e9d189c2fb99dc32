// OutlierCache: the raw outlier criteria of a session's recent classifications, so that moving
// a weight or the threshold (paper §5.3.4, "interactively defined by the user") and then
// applying the removal need no new neighbour search.
#ifndef SCANCLEAN_SERVER_SESSION_OUTLIER_CACHE_H_
#define SCANCLEAN_SERVER_SESSION_OUTLIER_CACHE_H_

#include <cstddef>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/point_view.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/registry.h"
#include "server/tools/scope.h"

namespace scanclean {

// What a cached classification is for: who asked (the selection owner), where, and the
// neighbourhood. Weights, mode and the cut are not part of it: they only recombine the scores.
struct OutlierCacheKey {
  std::string client;
  ToolScope scope;
  // Unset: chosen from the data (the same choice for the same points).
  std::optional<int> k;
  std::optional<int> skip;
  OutlierPlaneScale plane_scale = OutlierPlaneScale::kNeighbourhood;
};

bool SameOutlierCacheKey(const OutlierCacheKey& a, const OutlierCacheKey& b);

struct OutlierCacheStats {
  std::uint64_t hits = 0;         // lookups answered from the cache
  std::uint64_t misses = 0;       // classifications inserted after a failed lookup
  std::uint64_t carried = 0;      // entries kept valid across an edit elsewhere
  std::uint64_t invalidated = 0;  // entries dropped because an edit touched them
  std::uint64_t evicted = 0;      // entries dropped for the entry or byte bound
  std::size_t entries = 0;
  std::size_t bytes = 0;
};

// A bounded, least-recently-used set of OutlierScores, at most `max_entries` and
// `budget_bytes` (a classification larger than the budget is not kept).
//
// Validity. Each entry is valid for the session state it was computed on. After each
// committed edit the session calls OnDelta: an entry is dropped when the edit touches it and
// carried to the new version otherwise. An edit touches an entry when a removed, added or
// moved point has a position (old or new) inside the entry's region: the bounds of the scope's
// points (and of the brush volume, for brush scopes) grown by OutlierScores::reach. Outside
// that region no N_p of a scope point, no N_q of its neighbours and no scope membership can
// change, so every score stays as it was. Changes that keep positions (normals, colours,
// radii, attributes) touch nothing: the criteria read positions only. Whole-session scopes,
// and classifications whose reach is infinite (fewer than l + k + 1 points), are touched by
// every edit that adds, removes or moves a point.
//
// Thread-safe. Insert must run where no edit can commit (under the session's read lock, or in
// a Session::ApplyTool tool function, which holds the writer) and OnDelta inside the commit,
// so that no edit commits between a classification and its insertion: every entry present is
// then valid for the session's current state.
class OutlierCache {
 public:
  struct Options {
    std::size_t max_entries = 4;
    std::size_t budget_bytes = 256u << 20;
  };

  OutlierCache() : OutlierCache(Options{}) {}
  explicit OutlierCache(const Options& options) : options_(options) {}
  OutlierCache(const OutlierCache&) = delete;
  OutlierCache& operator=(const OutlierCache&) = delete;

  // The entry for `key` (now the most recently used), or null. Not counted: the caller checks
  // that the entry still covers its scope and then calls CountHit, or classifies and Inserts
  // (counted as a miss).
  std::shared_ptr<const OutlierScores> Find(const OutlierCacheKey& key);
  void CountHit();
  // Keeps `scores` for `key`, replacing an entry with the same key. `scope_bounds` covers the
  // region the scope itself can occupy (the local bounds of the brush volume for brush
  // scopes; ignored for whole-session scopes); the scope points' own bounds are added here.
  void Insert(const OutlierCacheKey& key, std::shared_ptr<const OutlierScores> scores,
              const PointSet& points, const Eigen::AlignedBox3f& scope_bounds);
  // Replaces the scores of `key`'s entry (same ids, refreshed slots after a compaction).
  void Refresh(const OutlierCacheKey& key, std::shared_ptr<const OutlierScores> scores);
  // Carries every entry over `delta` or drops it (see the class comment).
  void OnDelta(const Delta& delta);
  void Clear();

  OutlierCacheStats stats() const;
  std::size_t MemoryBytes() const;

 private:
  struct Entry {
    OutlierCacheKey key;
    std::shared_ptr<const OutlierScores> scores;
    bool whole_session = false;  // touched by any edit that moves, adds or removes a point
    Eigen::AlignedBox3f region;  // local frame, already grown by the reach
    std::size_t bytes = 0;
  };

  void EvictLocked();

  const Options options_;
  mutable std::mutex mu_;
  std::list<Entry> entries_;  // front = most recently used
  std::size_t bytes_ = 0;
  OutlierCacheStats stats_;
};

// Bytes held by one set of scores.
std::size_t OutlierScoresBytes(const OutlierScores& scores);

// The scores of one classification through the cache.
struct CachedOutlierScores {
  std::shared_ptr<const OutlierScores> scores;
  bool cached = false;  // true: taken from the cache, no neighbour search
};

// The raw criteria of `scope` over `view` for `options.k` and `options.skip`: the cached entry
// of (client, scope, k, skip) when it covers exactly the points the scope resolves to now
// (same ids in the same order; slots are refreshed after a compaction), otherwise a new
// ClassifyOutliers whose result is cached. Call under the session's lock, e.g. inside
// Session::ReadAt or a Session::ApplyTool tool function. Invalid options and cancellation
// as ClassifyOutliers; nothing is cached then.
absl::StatusOr<CachedOutlierScores> ClassifyOutliersCached(
    OutlierCache& cache, const PointView& view, std::string_view client, const ToolScope& scope,
    const OutlierOptions& options, const Interrupter* interrupter = nullptr);

// The session's cache as the OutlierScoreCache of one client (ClassifyOutliersCached), for
// the tools that score points. Lives as long as one call under the session's lock.
class ClientOutlierScores final : public OutlierScoreCache {
 public:
  ClientOutlierScores(OutlierCache& cache, std::string_view client)
      : cache_(cache), client_(client) {}
  absl::StatusOr<std::shared_ptr<const OutlierScores>> Classify(const PointView& view,
                                                                const ToolScope& scope,
                                                                const OutlierOptions& options,
                                                                const Interrupter* interrupter,
                                                                bool* cached) override;

 private:
  OutlierCache& cache_;
  std::string client_;
};

// RunTool with the session's cache of outlier criteria offered to the tools (paper §5.3.4: the
// removal the user settled on after a preview needs no new neighbour search); `info` (if
// given) tells whether scores were used and came from the cache. No tool is named here: what
// a tool does with the cache is its registry entry's business. For a Session::ApplyTool tool
// function.
absl::StatusOr<Edit> RunToolWithCache(const ToolRequest& request, const PointView& view,
                                      OutlierCache& cache, std::string_view client,
                                      const Interrupter* interrupter = nullptr,
                                      ToolRunInfo* info = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_OUTLIER_CACHE_H_
