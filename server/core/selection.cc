#include "server/core/selection.h"

#include <algorithm>
#include <iterator>

namespace scanclean {
namespace {

std::vector<PointId> SortedUnique(std::span<const PointId> ids) {
  std::vector<PointId> v(ids.begin(), ids.end());
  std::sort(v.begin(), v.end());
  v.erase(std::unique(v.begin(), v.end()), v.end());
  return v;
}

}  // namespace

Selection::Selection(std::vector<PointId> ids) : ids_(SortedUnique(ids)) {}

bool Selection::Contains(PointId id) const {
  return std::binary_search(ids_.begin(), ids_.end(), id);
}

void Selection::Add(std::span<const PointId> ids) {
  const std::vector<PointId> other = SortedUnique(ids);
  std::vector<PointId> merged;
  merged.reserve(ids_.size() + other.size());
  std::set_union(ids_.begin(), ids_.end(), other.begin(), other.end(), std::back_inserter(merged));
  ids_ = std::move(merged);
}

void Selection::Subtract(std::span<const PointId> ids) {
  const std::vector<PointId> other = SortedUnique(ids);
  std::vector<PointId> rest;
  rest.reserve(ids_.size());
  std::set_difference(ids_.begin(), ids_.end(), other.begin(), other.end(),
                      std::back_inserter(rest));
  ids_ = std::move(rest);
}

void Selection::Invert(const PointSet& set) {
  std::vector<PointId> live = set.LiveIds();
  std::sort(live.begin(), live.end());
  std::vector<PointId> rest;
  rest.reserve(live.size() >= ids_.size() ? live.size() - ids_.size() : 0);
  std::set_difference(live.begin(), live.end(), ids_.begin(), ids_.end(), std::back_inserter(rest));
  ids_ = std::move(rest);
}

void Selection::Prune(const PointSet& set) {
  ids_.erase(
      std::remove_if(ids_.begin(), ids_.end(), [&](PointId id) { return !set.Contains(id); }),
      ids_.end());
}

}  // namespace scanclean
