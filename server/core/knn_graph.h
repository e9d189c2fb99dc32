// KnnGraph: cached k-nearest-neighbour rows (paper §4.1) with the cluster skip l of §5.3.4.
#ifndef SCANCLEAN_SERVER_CORE_KNN_GRAPH_H_
#define SCANCLEAN_SERVER_CORE_KNN_GRAPH_H_

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/hash_grid.h"
#include "server/core/interrupter.h"
#include "server/core/parallel.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

struct KnnGraphOptions {
  int k = 16;       // neighbours per row, 1..1024
  int skip = 0;     // cluster skip l: the l nearest neighbours are discarded, 0..1024
  int threads = 0;  // worker threads; 0 = all cores
};

// InvalidArgument naming the field and its bound.
absl::Status Validate(const KnnGraphOptions& options);

// One row per query slot: the (l+1)-th to (l+k)-th nearest live points, sorted by squared
// distance (ties by slot). Rows hold fewer than k entries when the set has fewer than
// l + k + 1 usable points, or when the query position is not finite: see Count(i).
class KnnGraph {
 public:
  KnnGraph() = default;
  // `rows` empty rows of up to k neighbours after skipping l, to be filled by SetRow/CopyRow
  // (callers that find the neighbour lists themselves, e.g. the brush-scoped outlier path).
  KnnGraph(int k, int skip, std::size_t rows);

  // Row `row` of the point at slot `self` from its l+k+1 nearest (ordered by distance, then
  // slot, as KdIndex::Knn gives them): the query point itself is dropped (when more
  // duplicates than l+k+1 hide it, the last one instead), then the l nearest are skipped and
  // the next k kept. Erases from `found`, reorders nothing. BuildKnnGraph fills its rows so.
  void SetRow(std::size_t row, Slot self, std::vector<Neighbor>* found);
  // Row `row` becomes a copy of row `from_row` of `from` (same k).
  void CopyRow(std::size_t row, const KnnGraph& from, std::size_t from_row);

  // Rows (= query slots).
  std::size_t size() const { return query_slots_.size(); }
  int k() const { return k_; }
  int skip() const { return skip_; }

  Slot query_slot(std::size_t row) const { return query_slots_[row]; }
  int Count(std::size_t row) const { return counts_[row]; }
  std::span<const Slot> Neighbors(std::size_t row) const {
    return {neighbors_.data() + row * static_cast<std::size_t>(k_),
            static_cast<std::size_t>(counts_[row])};
  }
  std::span<const float> Dist2(std::size_t row) const {
    return {dist2_.data() + row * static_cast<std::size_t>(k_),
            static_cast<std::size_t>(counts_[row])};
  }

  std::size_t MemoryBytes() const {
    return query_slots_.capacity() * sizeof(Slot) + neighbors_.capacity() * sizeof(Slot) +
           dist2_.capacity() * sizeof(float) + counts_.capacity() * sizeof(std::uint16_t);
  }

 private:
  friend absl::StatusOr<KnnGraph> BuildKnnGraph(const PointSet&, std::span<const Slot>,
                                                const KnnGraphOptions&, const Interrupter*);
  int k_ = 0;
  int skip_ = 0;
  std::vector<Slot> query_slots_;
  std::vector<Slot> neighbors_;  // size() * k, row-major
  std::vector<float> dist2_;     // size() * k, row-major
  std::vector<std::uint16_t> counts_;
};

// Builds the graph for `query_slots` (each must be a live slot of `set`, else
// InvalidArgument) with neighbours drawn from all live points of `set` whose positions are
// finite. The query point itself is excluded by slot; other points at exactly the same
// position (duplicates) are neighbours at distance 0.
//
// One k-d tree is built over the live points, then the queries run in parallel in the tree's
// leaf order (spatially coherent). Deterministic: the result does not depend on `threads`.
// Cancellation is polled between blocks of queries and returns kCancelled.
absl::StatusOr<KnnGraph> BuildKnnGraph(const PointSet& set, std::span<const Slot> query_slots,
                                       const KnnGraphOptions& options,
                                       const Interrupter* interrupter = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_KNN_GRAPH_H_
