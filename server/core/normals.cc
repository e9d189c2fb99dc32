#include "server/core/normals.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <queue>

#include "absl/strings/str_cat.h"
#include "server/core/knn_graph.h"
#include "server/core/plane_fit.h"

namespace scanclean {
namespace {

constexpr int kMaxK = 1024;
constexpr std::uint32_t kNoRow = std::numeric_limits<std::uint32_t>::max();

// The normal used when the neighbourhood does not define one.
Eigen::Vector3d FallbackNormal(const PointSet& set, Slot slot) {
  if (set.has_normals()) {
    const Eigen::Vector3d n = set.normals()[slot].cast<double>();
    const double len = n.norm();
    if (std::isfinite(len) && len > 0.0) return n / len;
  }
  return Eigen::Vector3d::UnitZ();
}

// PCA normal of `self` and its neighbours (unoriented).
Eigen::Vector3f PcaNormal(const PointSet& set, Slot self, std::span<const Slot> neighbors) {
  const auto positions = set.positions();
  const Eigen::Vector3d fallback = FallbackNormal(set, self);
  const Eigen::Vector3f p0f = positions[self];
  if (!p0f.allFinite() || neighbors.size() < 2) return fallback.cast<float>();
  // Coordinates relative to the query point keep the covariance well
  // conditioned.
  const Eigen::Vector3d p0 = p0f.cast<double>();
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
  for (Slot s : neighbors) {
    const Eigen::Vector3d d = positions[s].cast<double>() - p0;
    sum += d;
    outer.noalias() += d * d.transpose();
  }
  const double count = static_cast<double>(neighbors.size() + 1);  // + the point itself (d = 0)
  const Eigen::Vector3d mean = sum / count;
  const Eigen::Matrix3d cov = outer / count - mean * mean.transpose();
  const double scale = cov.cwiseAbs().maxCoeff();
  if (!(scale > 0.0) || !std::isfinite(scale)) return fallback.cast<float>();
  const PlaneFit fit = PlaneOfScaledCovariance(p0 + mean, cov / scale, scale);
  Eigen::Vector3d n;
  if (fit.dimension < 2) {
    // A line: any perpendicular is a normal; take the one closest to the
    // fallback.
    const Eigen::Vector3d& dir = fit.major_axis;
    n = fallback - fallback.dot(dir) * dir;
    if (n.norm() < 1e-6) {
      Eigen::Index axis;
      dir.cwiseAbs().minCoeff(&axis);
      const Eigen::Vector3d e = Eigen::Vector3d::Unit(axis);
      n = e - e.dot(dir) * dir;
    }
  } else {
    n = fit.normal;
  }
  const double len = n.norm();
  if (!std::isfinite(len) || len == 0.0) return fallback.cast<float>();
  return (n / len).cast<float>();
}

// Hoppe-style propagation over the symmetrised graph; flips `normals` in place.
absl::Status PropagateOrientation(const PointSet& set, std::span<const Slot> slots,
                                  const KnnGraph& graph, const Interrupter* interrupter,
                                  std::vector<Eigen::Vector3f>* normals) {
  const std::size_t rows = slots.size();
  std::vector<std::uint32_t> row_of_slot(set.slot_count(), kNoRow);
  for (std::size_t r = 0; r < rows; ++r) {
    if (row_of_slot[slots[r]] == kNoRow) row_of_slot[slots[r]] = static_cast<std::uint32_t>(r);
  }
  // Reverse edges in CSR form (the forward ones are the graph rows).
  std::vector<std::uint32_t> in_start(rows + 1, 0);
  for (std::size_t r = 0; r < rows; ++r) {
    for (Slot s : graph.Neighbors(r)) {
      const std::uint32_t v = row_of_slot[s];
      if (v != kNoRow) ++in_start[v + 1];
    }
  }
  for (std::size_t r = 1; r <= rows; ++r) in_start[r] += in_start[r - 1];
  std::vector<std::uint32_t> in_edges(in_start[rows]);
  {
    std::vector<std::uint32_t> fill(in_start.begin(), in_start.end() - 1);
    for (std::size_t r = 0; r < rows; ++r) {
      for (Slot s : graph.Neighbors(r)) {
        const std::uint32_t v = row_of_slot[s];
        if (v != kNoRow) in_edges[fill[v]++] = static_cast<std::uint32_t>(r);
      }
    }
  }

  // Seeds: by decreasing z (ties by row), the first unvisited row is the top of
  // its component.
  const auto positions = set.positions();
  std::vector<std::uint32_t> by_height(rows);
  std::iota(by_height.begin(), by_height.end(), 0u);
  auto height = [&](std::uint32_t r) {
    const float z = positions[slots[r]].z();
    return std::isnan(z) ? -std::numeric_limits<float>::infinity() : z;
  };
  std::stable_sort(by_height.begin(), by_height.end(),
                   [&](std::uint32_t a, std::uint32_t b) { return height(a) > height(b); });

  struct Item {
    float cost;
    std::uint32_t row;
    std::uint32_t parent;
    bool operator>(const Item& o) const {
      if (cost != o.cost) return cost > o.cost;
      if (row != o.row) return row > o.row;
      return parent > o.parent;
    }
  };
  std::priority_queue<Item, std::vector<Item>, std::greater<Item>> heap;
  std::vector<float> best(rows, std::numeric_limits<float>::infinity());
  std::vector<bool> visited(rows, false);
  std::vector<Eigen::Vector3f>& n = *normals;
  std::size_t pops = 0;

  auto relax = [&](std::uint32_t from, std::uint32_t to) {
    if (to == from || visited[to]) return;
    const float cost = 1.0f - std::abs(n[from].dot(n[to]));
    if (cost < best[to]) {
      best[to] = cost;
      heap.push(Item{cost, to, from});
    }
  };
  for (std::uint32_t seed : by_height) {
    if (visited[seed] || row_of_slot[slots[seed]] != seed) continue;
    if (n[seed].z() < 0.0f) n[seed] = -n[seed];
    heap.push(Item{0.0f, seed, kNoRow});
    while (!heap.empty()) {
      const Item item = heap.top();
      heap.pop();
      if (visited[item.row]) continue;
      if ((++pops & 0xffff) == 0 && WasCancelled(interrupter)) {
        return absl::CancelledError("normal estimation cancelled");
      }
      visited[item.row] = true;
      if (item.parent != kNoRow && n[item.parent].dot(n[item.row]) < 0.0f) {
        n[item.row] = -n[item.row];
      }
      const std::uint32_t u = item.row;
      for (Slot s : graph.Neighbors(u)) {
        const std::uint32_t v = row_of_slot[s];
        if (v != kNoRow) relax(u, v);
      }
      for (std::uint32_t i = in_start[u]; i < in_start[u + 1]; ++i) relax(u, in_edges[i]);
    }
  }
  // Repeated slots take the normal of their first row.
  for (std::size_t r = 0; r < rows; ++r) {
    const std::uint32_t first = row_of_slot[slots[r]];
    if (first != r) n[r] = n[first];
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status Validate(const NormalOptions& options) {
  if (options.k < 2 || options.k > kMaxK) {
    return absl::InvalidArgumentError(
        absl::StrCat("k must be in [2, ", kMaxK, "], got ", options.k));
  }
  if (options.viewpoint.has_value() && !options.viewpoint->allFinite()) {
    return absl::InvalidArgumentError("viewpoint must be finite");
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<Eigen::Vector3f>> EstimateNormals(const PointSet& set,
                                                             std::span<const Slot> slots,
                                                             const NormalOptions& options,
                                                             const Interrupter* interrupter) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  KnnGraphOptions graph_options;
  graph_options.k = options.k;
  graph_options.threads = options.threads;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, slots, graph_options, interrupter);
  if (!graph.ok()) return graph.status();

  std::vector<Eigen::Vector3f> normals(slots.size());
  const bool finished = ParallelFor(slots.size(), 1024, options.threads, interrupter,
                                    [&](std::size_t b, std::size_t e) {
                                      for (std::size_t r = b; r != e; ++r)
                                        normals[r] = PcaNormal(set, slots[r], graph->Neighbors(r));
                                    });
  if (!finished) {
    return absl::CancelledError("normal estimation cancelled");
  }

  if (options.viewpoint.has_value()) {
    const Eigen::Vector3f eye = set.ToLocal(*options.viewpoint);
    const auto positions = set.positions();
    for (std::size_t r = 0; r < slots.size(); ++r) {
      if (normals[r].dot(eye - positions[slots[r]]) < 0.0f) normals[r] = -normals[r];
    }
  } else if (absl::Status status = PropagateOrientation(set, slots, *graph, interrupter, &normals);
             !status.ok()) {
    return status;
  }
  return normals;
}

}  // namespace scanclean
