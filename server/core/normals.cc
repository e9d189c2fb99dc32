#include "server/core/normals.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <optional>
#include <queue>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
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

// How well the orientations of two unit normals agree, in [-1, 1] (negative: one should be
// flipped), for points p_u, p_v on a smooth curve: n_u mirrored across the plane halfway
// between the points (normal d, the unit direction from p_u to p_v) is what n_v would be on a
// circle through both, so the score is n_v . (n_u - 2 (n_u . d) d). On a flat patch this is
// n_u . n_v; across a crease of angle theta it stays near 1 where n_u . n_v is cos(theta), and
// across a thin plate (points on its two faces, d along the normals) it keeps opposite
// normals apart instead of turning one of them (after König and Gumhold 2009).
float OrientationAgreement(const Eigen::Vector3f& pu, const Eigen::Vector3f& nu,
                           const Eigen::Vector3f& pv, const Eigen::Vector3f& nv) {
  const Eigen::Vector3f d = pv - pu;
  const float len = d.norm();
  if (!(len > 0.0f) || !std::isfinite(len)) return nu.dot(nv);
  const Eigen::Vector3f dir = d / len;
  return std::clamp(nv.dot(nu - 2.0f * nu.dot(dir) * dir), -1.0f, 1.0f);
}

// The cost of orienting across an edge: 1 - |agreement|, plus the mean |n . d| of its ends.
// The second term makes the tree follow each sheet of the surface before it steps between
// sheets along their normals, where a thin part (opposite normals agree) and a step (equal
// normals agree) look alike from two points; it crosses there only where no path along the
// surface is cheaper. On fandisk with noise of a fifth of the spacing it takes the points left
// inward from 45 to 0 at k = 16 (docs/tools/normals.md).
float EdgeCost(const Eigen::Vector3f& pu, const Eigen::Vector3f& nu, const Eigen::Vector3f& pv,
               const Eigen::Vector3f& nv) {
  const float agreement = std::abs(OrientationAgreement(pu, nu, pv, nv));
  const Eigen::Vector3f d = pv - pu;
  const float len = d.norm();
  if (!(len > 0.0f) || !std::isfinite(len)) return 1.0f - agreement;
  const Eigen::Vector3f dir = d / len;
  return 1.0f - agreement + 0.5f * (std::abs(nu.dot(dir)) + std::abs(nv.dot(dir)));
}

// The sensor position a scan file recorded, in world coordinates: the PCD VIEWPOINT of an
// organised cloud (a depth image in its camera frame), or any VIEWPOINT that is not the
// default identity. Other files carry none.
std::optional<Eigen::Vector3d> SensorViewpoint(const PointSet& set) {
  const auto& meta = set.metadata();
  auto it = meta.find("pcd.viewpoint");
  if (it == meta.end()) return std::nullopt;
  std::vector<double> v;
  for (absl::string_view word : absl::StrSplit(it->second, ' ', absl::SkipEmpty())) {
    double x = 0.0;
    if (!absl::SimpleAtod(word, &x) || !std::isfinite(x)) return std::nullopt;
    v.push_back(x);
  }
  if (v.size() != 7) return std::nullopt;
  const bool identity =
      v[0] == 0 && v[1] == 0 && v[2] == 0 && v[3] == 1 && v[4] == 0 && v[5] == 0 && v[6] == 0;
  auto height = meta.find("pcd.height");
  const bool organised = height != meta.end() && height->second != "1";
  if (identity && !organised) return std::nullopt;
  return Eigen::Vector3d(v[0], v[1], v[2]);
}

// Propagation over the symmetrised kNN graph (a minimum spanning tree grown best-first, after
// Hoppe et al. 1992) with EdgeCost; flips `normals` in place. Each connected part is seeded at a
// point whose orientation is known: with a sensor viewpoint the point facing it most squarely,
// turned towards it; otherwise the highest point, turned to +z (on a closed surface that is the
// outside).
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

  // Seeds: by decreasing preference (ties by row), the first unvisited row is its
  // component's seed.
  const auto positions = set.positions();
  std::vector<Eigen::Vector3f>& n = *normals;
  const std::optional<Eigen::Vector3d> sensor = SensorViewpoint(set);
  const Eigen::Vector3f eye = sensor.has_value() ? set.ToLocal(*sensor) : Eigen::Vector3f::Zero();
  auto preference = [&](std::uint32_t r) {
    const Eigen::Vector3f& p = positions[slots[r]];
    float score = p.z();
    if (sensor.has_value()) {
      const Eigen::Vector3f ray = eye - p;
      score = std::abs(n[r].dot(ray)) / std::max(ray.norm(), 1e-30f);
    }
    return std::isnan(score) ? -std::numeric_limits<float>::infinity() : score;
  };
  auto orient_seed = [&](std::uint32_t r) {
    const float facing = sensor.has_value() ? n[r].dot(eye - positions[slots[r]]) : n[r].z();
    if (facing < 0.0f) n[r] = -n[r];
  };
  std::vector<std::uint32_t> seeds(rows);
  std::iota(seeds.begin(), seeds.end(), 0u);
  std::vector<float> preferences(rows);
  for (std::uint32_t r = 0; r < rows; ++r) preferences[r] = preference(r);
  std::stable_sort(seeds.begin(), seeds.end(), [&](std::uint32_t a, std::uint32_t b) {
    return preferences[a] > preferences[b];
  });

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
  std::size_t pops = 0;
  auto agreement = [&](std::uint32_t u, std::uint32_t v) {
    return OrientationAgreement(positions[slots[u]], n[u], positions[slots[v]], n[v]);
  };
  auto relax = [&](std::uint32_t from, std::uint32_t to) {
    if (to == from || visited[to]) return;
    const float cost = EdgeCost(positions[slots[from]], n[from], positions[slots[to]], n[to]);
    if (cost < best[to]) {
      best[to] = cost;
      heap.push(Item{cost, to, from});
    }
  };
  for (std::uint32_t seed : seeds) {
    if (visited[seed] || row_of_slot[slots[seed]] != seed) continue;
    orient_seed(seed);
    heap.push(Item{0.0f, seed, kNoRow});
    while (!heap.empty()) {
      const Item item = heap.top();
      heap.pop();
      if (visited[item.row]) continue;
      if ((++pops & 0xffff) == 0 && WasCancelled(interrupter)) {
        return absl::CancelledError("normal estimation cancelled");
      }
      visited[item.row] = true;
      if (item.parent != kNoRow && agreement(item.parent, item.row) < 0.0f) {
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
