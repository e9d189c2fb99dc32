#include "server/core/kd_index.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <nanoflann.hpp>
#include <new>
#include <utility>

#include "absl/strings/str_format.h"

namespace scanclean {
namespace {

// Leaf size of the tree (nanoflann's default; 12 measured no faster for k = 16).
constexpr std::size_t kLeafSize = 10;

// nanoflann's view of a contiguous array of positions.
struct Dataset {
  const Eigen::Vector3f* points = nullptr;
  std::size_t count = 0;

  std::size_t kdtree_get_point_count() const { return count; }
  float kdtree_get_pt(std::uint32_t index, std::size_t dim) const { return points[index][dim]; }
  template <class Box>
  bool kdtree_get_bbox(Box&) const {
    return false;
  }
};

using Tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, Dataset>,
                                                 Dataset, 3, std::uint32_t>;

// k nearest, written straight into a Neighbor array kept sorted by squared distance.
class KnnResult {
 public:
  using DistanceType = float;
  using IndexType = std::uint32_t;

  // `ids` maps tree indices to slots (nullptr: the index is the slot). Candidates are ranked
  // by (squared distance, slot), so that of several points tied at the k-th distance the
  // lowest slots are kept, whatever the tree's shape: a subset's index and the whole set's
  // then agree on every row whose members the subset holds.
  KnnResult(Neighbor* out, std::size_t capacity, const Slot* ids)
      : out_(out), capacity_(capacity), ids_(ids) {}

  std::size_t size() const { return count_; }
  bool full() const { return count_ == capacity_; }
  // The tree offers only candidates strictly below worstDist(): one ulp above the k-th
  // distance, so that points tied with it are offered too and ranked by slot.
  float worstDist() const { return bound_; }
  bool addPoint(float dist2, std::uint32_t index) {
    std::size_t i = count_ < capacity_ ? count_ : capacity_ - 1;
    if (count_ == capacity_ && !Before(dist2, index, out_[i])) return true;
    while (i > 0 && Before(dist2, index, out_[i - 1])) {
      out_[i] = out_[i - 1];
      --i;
    }
    out_[i] = Neighbor{index, dist2};
    if (count_ < capacity_) ++count_;
    if (count_ == capacity_) bound_ = NextUp(out_[capacity_ - 1].dist2);
    return true;
  }

 private:
  // The next float above x >= 0 (a squared distance; an overflowed +inf stays).
  static float NextUp(float x) {
    return x < std::numeric_limits<float>::max()
               ? std::bit_cast<float>(std::bit_cast<std::uint32_t>(x) + 1u)
               : x;
  }
  Slot SlotOf(std::uint32_t index) const { return ids_ == nullptr ? index : ids_[index]; }
  bool Before(float dist2, std::uint32_t index, const Neighbor& other) const {
    return dist2 < other.dist2 || (dist2 == other.dist2 && SlotOf(index) < SlotOf(other.slot));
  }

  Neighbor* out_;
  std::size_t capacity_;
  const Slot* ids_;
  std::size_t count_ = 0;
  float bound_ = std::numeric_limits<float>::max();
};

// Everything within a squared radius (inclusive), unsorted.
class RadiusResult {
 public:
  using DistanceType = float;
  using IndexType = std::uint32_t;

  RadiusResult(float radius2, std::vector<Neighbor>* out)
      : radius2_(radius2),
        // The tree only offers candidates strictly below worstDist(): nudge it up one ulp so
        // that points exactly at the radius are offered too.
        bound_(std::nextafter(radius2, std::numeric_limits<float>::infinity())),
        out_(out) {}

  std::size_t size() const { return out_->size(); }
  bool full() const { return true; }
  float worstDist() const { return bound_; }
  bool addPoint(float dist2, std::uint32_t index) {
    if (dist2 <= radius2_) out_->push_back(Neighbor{index, dist2});
    return true;
  }

 private:
  float radius2_;
  float bound_;
  std::vector<Neighbor>* out_;
};

bool IsFinite(const Eigen::Vector3f& p) { return p.allFinite(); }

bool ByDistanceThenSlot(const Neighbor& a, const Neighbor& b) {
  return a.dist2 < b.dist2 || (a.dist2 == b.dist2 && a.slot < b.slot);
}

}  // namespace

struct KdIndex::Impl {
  Dataset dataset;
  std::unique_ptr<Tree> tree;
  // Positions owned by the index (PointSet builds, or spans with non-finite entries).
  std::vector<Eigen::Vector3f> copy;
  // Reported id of each dataset entry; empty means the identity.
  std::vector<Slot> ids;
  bool from_point_set = false;

  // Builds the tree over `dataset`; when the positions are our own copy, reorders them (and
  // `ids`) into leaf order so that a leaf is one contiguous run.
  absl::Status BuildTree(bool reorder) {
    tree.reset();
    if (dataset.count == 0) return absl::OkStatus();
    try {
      tree =
          std::make_unique<Tree>(3, dataset, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize));
    } catch (const std::bad_alloc&) {
      tree.reset();
      return absl::ResourceExhaustedError("out of memory building the k-d tree");
    } catch (const std::exception& e) {
      tree.reset();
      return absl::InternalError(std::string("k-d tree build failed: ") + e.what());
    }
    if (reorder) {
      std::vector<std::uint32_t>& order = tree->vAcc;
      std::vector<Eigen::Vector3f> sorted(order.size());
      std::vector<Slot> sorted_ids(order.size());
      for (std::size_t i = 0; i < order.size(); ++i) {
        sorted[i] = copy[order[i]];
        sorted_ids[i] = ids[order[i]];
        order[i] = static_cast<std::uint32_t>(i);
      }
      copy.swap(sorted);
      ids.swap(sorted_ids);
      dataset.points = copy.data();
    }
    return absl::OkStatus();
  }

  Slot IdOf(std::uint32_t index) const { return ids.empty() ? index : ids[index]; }
};

KdIndex::KdIndex() : impl_(std::make_unique<Impl>()) {}
KdIndex::~KdIndex() = default;
KdIndex::KdIndex(KdIndex&&) noexcept = default;
KdIndex& KdIndex::operator=(KdIndex&&) noexcept = default;

void KdIndex::Clear() { impl_ = std::make_unique<Impl>(); }

absl::Status KdIndex::Build(std::span<const Eigen::Vector3f> points) {
  Clear();
  const bool all_finite = std::all_of(points.begin(), points.end(), IsFinite);
  if (all_finite) {
    impl_->dataset = Dataset{points.data(), points.size()};
    return impl_->BuildTree(/*reorder=*/false);
  }
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!IsFinite(points[i])) continue;
    impl_->copy.push_back(points[i]);
    impl_->ids.push_back(static_cast<Slot>(i));
  }
  impl_->dataset = Dataset{impl_->copy.data(), impl_->copy.size()};
  return impl_->BuildTree(/*reorder=*/true);
}

absl::Status KdIndex::Build(const PointSet& set) {
  Clear();
  const auto positions = set.positions();
  impl_->from_point_set = true;
  impl_->copy.reserve(set.size());
  impl_->ids.reserve(set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || !IsFinite(positions[s])) continue;
    impl_->copy.push_back(positions[s]);
    impl_->ids.push_back(s);
  }
  impl_->dataset = Dataset{impl_->copy.data(), impl_->copy.size()};
  return impl_->BuildTree(/*reorder=*/true);
}

absl::Status KdIndex::Build(const PointSet& set, std::span<const Slot> slots) {
  Clear();
  const auto positions = set.positions();
  impl_->from_point_set = true;
  impl_->copy.reserve(slots.size());
  impl_->ids.reserve(slots.size());
  for (Slot s : slots) {
    if (s >= set.slot_count() || !set.is_live(s) || !IsFinite(positions[s])) continue;
    impl_->copy.push_back(positions[s]);
    impl_->ids.push_back(s);
  }
  impl_->dataset = Dataset{impl_->copy.data(), impl_->copy.size()};
  return impl_->BuildTree(/*reorder=*/true);
}

absl::Status KdIndex::Build(std::span<const Eigen::Vector3f> points, std::span<const Slot> ids) {
  Clear();
  if (points.size() != ids.size()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("KdIndex::Build: %d points but %d ids", points.size(), ids.size()));
  }
  impl_->copy.reserve(points.size());
  impl_->ids.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!IsFinite(points[i])) continue;
    impl_->copy.push_back(points[i]);
    impl_->ids.push_back(ids[i]);
  }
  impl_->dataset = Dataset{impl_->copy.data(), impl_->copy.size()};
  return impl_->BuildTree(/*reorder=*/true);
}

std::size_t KdIndex::size() const { return impl_->dataset.count; }

void KdIndex::Knn(const Eigen::Vector3f& query, int k, std::vector<Neighbor>* out) const {
  out->clear();
  if (k <= 0 || !impl_->tree || !IsFinite(query)) return;
  const std::size_t capacity = std::min<std::size_t>(static_cast<std::size_t>(k), size());
  out->resize(capacity);
  KnnResult result(out->data(), capacity, impl_->ids.empty() ? nullptr : impl_->ids.data());
  impl_->tree->findNeighbors(result, query.data(), nanoflann::SearchParams());
  out->resize(result.size());
  // Already ordered by (distance, slot).
  for (Neighbor& n : *out) n.slot = impl_->IdOf(n.slot);
}

void KdIndex::Radius(const Eigen::Vector3f& query, float radius, std::vector<Neighbor>* out) const {
  out->clear();
  if (!(radius >= 0.0f) || !impl_->tree || !IsFinite(query)) return;
  RadiusResult result(radius * radius, out);
  nanoflann::SearchParams params;
  params.sorted = false;
  impl_->tree->findNeighbors(result, query.data(), params);
  for (Neighbor& n : *out) n.slot = impl_->IdOf(n.slot);
  std::sort(out->begin(), out->end(), ByDistanceThenSlot);
}

std::span<const Slot> KdIndex::SlotsInTreeOrder() const {
  if (!impl_->from_point_set) return {};
  return impl_->ids;
}

std::size_t KdIndex::MemoryBytes() const {
  std::size_t bytes = sizeof(Impl) + impl_->copy.capacity() * sizeof(Eigen::Vector3f) +
                      impl_->ids.capacity() * sizeof(Slot);
  if (impl_->tree) {
    bytes += sizeof(Tree) + impl_->tree->vAcc.capacity() * sizeof(std::uint32_t) +
             impl_->tree->pool.usedMemory + impl_->tree->pool.wastedMemory;
  }
  return bytes;
}

}  // namespace scanclean
