#include "server/core/knn_graph.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <limits>
#include <thread>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"

namespace scanclean {
namespace {

constexpr int kMaxK = 1024;
constexpr int kMaxSkip = 1024;
// Queries per parallel block; cancellation is polled once per block.
constexpr std::size_t kBlock = 512;
constexpr std::uint32_t kNotInTree = std::numeric_limits<std::uint32_t>::max();

}  // namespace

absl::Status Validate(const KnnGraphOptions& options) {
  if (options.k < 1 || options.k > kMaxK) {
    return absl::InvalidArgumentError(
        absl::StrCat("k must be in [1, ", kMaxK, "], got ", options.k));
  }
  if (options.skip < 0 || options.skip > kMaxSkip) {
    return absl::InvalidArgumentError(
        absl::StrCat("skip must be in [0, ", kMaxSkip, "], got ", options.skip));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  return absl::OkStatus();
}

KnnGraph::KnnGraph(int k, int skip, std::size_t rows)
    : k_(k),
      skip_(skip),
      query_slots_(rows, kNoSlot),
      neighbors_(rows * static_cast<std::size_t>(k), kNoSlot),
      dist2_(rows * static_cast<std::size_t>(k), 0.0f),
      counts_(rows, 0) {}

void KnnGraph::SetRow(std::size_t row, Slot self, std::vector<Neighbor>* found) {
  query_slots_[row] = self;
  auto it = std::find_if(found->begin(), found->end(),
                         [self](const Neighbor& n) { return n.slot == self; });
  if (it != found->end()) {
    found->erase(it);
  } else if (static_cast<int>(found->size()) == k_ + skip_ + 1) {
    found->pop_back();
  }
  const std::size_t k = static_cast<std::size_t>(k_);
  const std::size_t first = std::min<std::size_t>(static_cast<std::size_t>(skip_), found->size());
  const std::size_t count = std::min<std::size_t>(k, found->size() - first);
  Slot* out_slots = neighbors_.data() + row * k;
  float* out_dist2 = dist2_.data() + row * k;
  for (std::size_t j = 0; j < count; ++j) {
    out_slots[j] = (*found)[first + j].slot;
    out_dist2[j] = (*found)[first + j].dist2;
  }
  counts_[row] = static_cast<std::uint16_t>(count);
}

void KnnGraph::CopyRow(std::size_t row, const KnnGraph& from, std::size_t from_row) {
  query_slots_[row] = from.query_slots_[from_row];
  const std::size_t k = static_cast<std::size_t>(k_);
  std::copy_n(from.neighbors_.data() + from_row * k, k, neighbors_.data() + row * k);
  std::copy_n(from.dist2_.data() + from_row * k, k, dist2_.data() + row * k);
  counts_[row] = from.counts_[from_row];
}

absl::StatusOr<KnnGraph> BuildKnnGraph(const PointSet& set, std::span<const Slot> query_slots,
                                       const KnnGraphOptions& options,
                                       const Interrupter* interrupter) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  for (Slot s : query_slots) {
    if (s >= set.slot_count() || !set.is_live(s)) {
      return absl::InvalidArgumentError(absl::StrCat("query slot ", s, " is not a live slot"));
    }
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("kNN graph cancelled");

  const std::size_t rows = query_slots.size();
  KnnGraph graph(options.k, options.skip, rows);
  graph.query_slots_.assign(query_slots.begin(), query_slots.end());
  if (rows == 0) return graph;

  KdIndex index;
  if (absl::Status status = index.Build(set); !status.ok()) return status;
  const std::span<const Slot> tree_slots = index.SlotsInTreeOrder();

  // Visit the rows in the tree's leaf order (counting sort on the tree position of the query
  // slot); rows whose point is not in the tree (non-finite position) stay empty.
  std::vector<std::uint32_t> tree_pos(set.slot_count(), kNotInTree);
  for (std::size_t i = 0; i < tree_slots.size(); ++i) {
    tree_pos[tree_slots[i]] = static_cast<std::uint32_t>(i);
  }
  std::vector<std::uint32_t> start(tree_slots.size() + 1, 0);
  std::size_t in_tree = 0;
  for (Slot s : query_slots) {
    if (tree_pos[s] != kNotInTree) {
      ++start[tree_pos[s] + 1];
      ++in_tree;
    }
  }
  for (std::size_t i = 1; i < start.size(); ++i) start[i] += start[i - 1];
  std::vector<std::uint32_t> order(in_tree);
  for (std::size_t row = 0; row < rows; ++row) {
    const std::uint32_t pos = tree_pos[query_slots[row]];
    if (pos != kNotInTree) order[start[pos]++] = static_cast<std::uint32_t>(row);
  }
  std::vector<std::uint32_t>().swap(tree_pos);
  std::vector<std::uint32_t>().swap(start);

  const auto positions = set.positions();
  const int wanted = options.k + options.skip + 1;
  std::atomic<bool> cancelled{false};
  std::atomic<std::size_t> done{0};
  auto run_block = [&](const tbb::blocked_range<std::size_t>& range) {
    if (cancelled.load(std::memory_order_relaxed)) return;
    if (WasCancelled(interrupter)) {
      cancelled.store(true, std::memory_order_relaxed);
      return;
    }
    std::vector<Neighbor> found;
    found.reserve(static_cast<std::size_t>(wanted));
    for (std::size_t i = range.begin(); i != range.end(); ++i) {
      const std::size_t row = order[i];
      const Slot self = query_slots[row];
      index.Knn(positions[self], wanted, &found);
      graph.SetRow(row, self, &found);
    }
    const std::size_t total =
        done.fetch_add(range.size(), std::memory_order_relaxed) + range.size();
    if (interrupter != nullptr)
      ReportProgress(interrupter, "knn", static_cast<double>(total) / in_tree);
  };

  const int threads = ResolveThreads(options.threads);
  const tbb::blocked_range<std::size_t> all(0, order.size(), kBlock);
  if (threads == 1) {
    for (std::size_t b = 0; b < order.size(); b += kBlock) {
      run_block(tbb::blocked_range<std::size_t>(b, std::min(order.size(), b + kBlock)));
    }
  } else {
    tbb::task_arena arena(threads);
    arena.execute([&] { tbb::parallel_for(all, run_block, tbb::simple_partitioner()); });
  }
  if (cancelled.load() || WasCancelled(interrupter)) {
    return absl::CancelledError("kNN graph cancelled");
  }
  return graph;
}

}  // namespace scanclean
