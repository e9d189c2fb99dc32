// Selection: a set of point ids (paper §5.1). Each client of a session has its own.
#ifndef SCANCLEAN_SERVER_CORE_SELECTION_H_
#define SCANCLEAN_SERVER_CORE_SELECTION_H_

#include <span>
#include <vector>

#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// A sorted, duplicate-free vector of ids. Ids of points erased later are dropped lazily by
// `Prune` (the session prunes before a selection-scoped tool runs).
class Selection {
 public:
  Selection() = default;
  // Takes any ids; sorts and deduplicates them.
  explicit Selection(std::vector<PointId> ids);

  std::span<const PointId> ids() const { return ids_; }
  std::size_t size() const { return ids_.size(); }
  bool empty() const { return ids_.empty(); }
  bool Contains(PointId id) const;

  // Union with `ids` (any order).
  void Add(std::span<const PointId> ids);
  // Difference: removes `ids` (any order).
  void Subtract(std::span<const PointId> ids);
  void Clear() { ids_.clear(); }
  // Replaces the selection with the live points of `set` that were not selected.
  void Invert(const PointSet& set);
  // Drops ids that are no longer live in `set`.
  void Prune(const PointSet& set);

  friend bool operator==(const Selection&, const Selection&) = default;

 private:
  std::vector<PointId> ids_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SELECTION_H_
