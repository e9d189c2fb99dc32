#include "client/cli/scored_points.h"

#include <algorithm>
#include <numeric>
#include <vector>

#include "absl/strings/str_cat.h"

namespace scanclean::cli {

absl::StatusOr<PointSet> ScoredPoints(const PointSet& points, std::span<const Slot> slots,
                                      const std::array<std::span<const float>, 5>& columns) {
  for (std::size_t c = 0; c < columns.size(); ++c) {
    if (columns[c].size() != slots.size()) {
      return absl::InternalError(absl::StrCat(kOutlierAttributes[c], ": ", columns[c].size(),
                                              " scores for ", slots.size(), " points"));
    }
  }
  PointSet out(points.origin());
  out.metadata() = points.metadata();
  if (points.has_normals()) out.EnableNormals();
  if (points.has_colors()) out.EnableColors();
  if (points.has_radii()) out.EnableRadii();
  for (const AttributeSpec& spec : points.attributes()) {
    if (auto s = out.AddAttribute(spec); !s.ok()) return s;
  }
  std::array<int, 5> score_index{};
  for (std::size_t c = 0; c < columns.size(); ++c) {
    if (auto s = out.AddAttribute({kOutlierAttributes[c], ScalarType::kFloat32}, &score_index[c]);
        !s.ok()) {
      return s;
    }
  }
  out.Reserve(slots.size());
  const std::size_t kept = points.attributes().size();
  std::vector<int> kept_index(kept);
  for (std::size_t a = 0; a < kept; ++a)
    kept_index[a] = out.FindAttribute(points.attributes()[a].name);
  // Rows in ascending id order, as `export` writes a session (the scores come in scope order).
  std::vector<std::size_t> order(slots.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return points.id(slots[a]) < points.id(slots[b]);
  });
  for (std::size_t i : order) {
    const Slot from = slots[i];
    const Slot to = out.Add(points.positions()[from]);
    if (points.has_normals()) out.mutable_normals()[to] = points.normals()[from];
    if (points.has_colors()) out.mutable_colors()[to] = points.colors()[from];
    if (points.has_radii()) out.mutable_radii()[to] = points.radii()[from];
    for (std::size_t a = 0; a < kept; ++a) {
      out.mutable_attribute(kept_index[a])[to] = points.attribute(static_cast<int>(a))[from];
    }
    for (std::size_t c = 0; c < columns.size(); ++c) {
      out.mutable_attribute(score_index[c])[to] = columns[c][i];
    }
  }
  return out;
}

}  // namespace scanclean::cli
