#include "server/core/interpolate.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace scanclean {
namespace {

bool IsFloatingPoint(ScalarType type) {
  return type == ScalarType::kFloat32 || type == ScalarType::kFloat64;
}

std::uint8_t RoundChannel(double value) {
  return static_cast<std::uint8_t>(std::lround(std::clamp(value, 0.0, 255.0)));
}

}  // namespace

void AppendInterpolated(const PointSet& set, std::span<const Neighbor> neighbors,
                        const Eigen::Vector3f& position, const Eigen::Vector3f& normal,
                        PointBatch* batch) {
  // The usable neighbours: live slots with a finite distance.
  struct Source {
    Slot slot;
    double dist;
  };
  std::vector<Source> sources;
  sources.reserve(neighbors.size());
  double max_dist = 0.0;
  for (const Neighbor& n : neighbors) {
    if (n.slot >= set.slot_count() || !set.is_live(n.slot)) continue;
    if (!std::isfinite(n.dist2) || n.dist2 < 0.0f) continue;
    const double d = std::sqrt(static_cast<double>(n.dist2));
    sources.push_back({n.slot, d});
    max_dist = std::max(max_dist, d);
  }
  // eps = 1e-6 * the largest distance; when every neighbour is coincident with the position
  // the weights are all equal (any positive eps gives that).
  const double eps = max_dist > 0.0 ? 1e-6 * max_dist : 1.0;
  std::vector<double> weights(sources.size());
  double weight_sum = 0.0;
  std::size_t nearest = 0;
  for (std::size_t i = 0; i < sources.size(); ++i) {
    weights[i] = 1.0 / (sources[i].dist + eps);
    weight_sum += weights[i];
    const Source& best = sources[nearest];
    if (sources[i].dist < best.dist ||
        (sources[i].dist == best.dist && sources[i].slot < best.slot)) {
      nearest = i;
    }
  }
  const bool have = !sources.empty();

  batch->ids.push_back(kInvalidPointId);
  batch->positions.push_back(position);
  if (set.has_normals()) batch->normals.push_back(normal);
  if (set.has_colors()) {
    Rgba c;  // white without neighbours
    if (have) {
      double r = 0.0, g = 0.0, b = 0.0, a = 0.0;
      const auto colors = set.colors();
      for (std::size_t i = 0; i < sources.size(); ++i) {
        const Rgba& s = colors[sources[i].slot];
        r += weights[i] * s.r;
        g += weights[i] * s.g;
        b += weights[i] * s.b;
        a += weights[i] * s.a;
      }
      c = Rgba{RoundChannel(r / weight_sum), RoundChannel(g / weight_sum),
               RoundChannel(b / weight_sum), RoundChannel(a / weight_sum)};
    }
    batch->colors.push_back(c);
  }
  if (set.has_radii()) {
    double radius = 0.0;
    if (have) {
      const auto radii = set.radii();
      for (std::size_t i = 0; i < sources.size(); ++i) {
        radius += weights[i] * static_cast<double>(radii[sources[i].slot]);
      }
      radius /= weight_sum;
    }
    batch->radii.push_back(static_cast<float>(radius));
  }
  const auto& specs = set.attributes();
  for (std::size_t a = 0; a < batch->attributes.size() && a < specs.size(); ++a) {
    double value = 0.0;
    if (have) {
      const auto column = set.attribute(static_cast<int>(a));
      if (IsFloatingPoint(specs[a].type)) {
        for (std::size_t i = 0; i < sources.size(); ++i) {
          value += weights[i] * column[sources[i].slot];
        }
        value /= weight_sum;
      } else {
        value = column[sources[nearest].slot];
      }
    }
    batch->attributes[a].push_back(value);
  }
}

}  // namespace scanclean
