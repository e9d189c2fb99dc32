// The MLS scale chosen from the data (MlsOptions::h_scale = 0): probes, regions and their
// pools, the leave-one-out error of each region at the candidate scales (generalised
// cross-validation) and the choice per region (MlsSurface::Impl::ChooseScales), and the
// spacing at a probe.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <numeric>
#include <optional>
#include <utility>
#include <vector>

#include "server/core/mix.h"
#include "server/core/mls_internal.h"
#include "server/core/parallel.h"

namespace scanclean {
using namespace mls_internal;  // NOLINT(build/namespaces): the MLS sources' own internals

double MlsSurface::Impl::SpacingAt(const Eigen::Vector3f& x, Scratch* scratch) const {
  const float covered = BlockFor(x, scratch);
  Block& block = scratch->block;
  const std::size_t n = block.index.size();
  block.d2.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    block.d2[i] = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
  }
  return MeanKnnDistance(x, covered, scratch);
}

// One function, longer than the house limit: its steps (probes, regions, pools, the rounds of
// evaluation, the choice per region) share the per-probe and per-region tables and the
// lambdas over them (evaluate, pooled, least), which separate functions would pass around as
// a dozen arguments. The steps are marked by the comments below.
void MlsSurface::Impl::ChooseScales(int threads) {
  scale_report = MlsScaleReport{};
  scale_report.from_data = true;
  field = ScaleField{};
  for (int j = 0; j < kScaleLevels; ++j) {
    scale_report.levels.push_back(kFirstScale * std::pow(kScaleStep, j));
  }
  const std::size_t n = positions.size();
  if (n < kMinScaleSamples) return;
  // Probes: about one sample in `stride`, picked by a hash of its position and put in the
  // order of their positions, so that the choice does not depend on the order of the samples.
  const std::size_t wanted =
      std::clamp(n / kScaleProbeShare, std::min(n, kMinScaleProbes), kMaxScaleProbes);
  const std::size_t stride = std::max<std::size_t>(1, n / wanted);
  auto bits = [](float v) {
    std::uint32_t b;
    std::memcpy(&b, &v, sizeof b);
    return static_cast<std::uint64_t>(b);
  };
  std::vector<std::uint32_t> probe;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = positions[i];
    const std::uint64_t key =
        SplitMix64(SplitMix64(SplitMix64(bits(p.x())) ^ bits(p.y())) ^ bits(p.z()));
    if (key % stride == 0) probe.push_back(static_cast<std::uint32_t>(i));
  }
  std::sort(probe.begin(), probe.end(), [&](std::uint32_t a, std::uint32_t b) {
    const Eigen::Vector3f& pa = positions[a];
    const Eigen::Vector3f& pb = positions[b];
    if (pa.x() != pb.x()) return pa.x() < pb.x();
    if (pa.y() != pb.y()) return pa.y() < pb.y();
    return pa.z() < pb.z();
  });
  const std::size_t count = probe.size();
  std::vector<double> spacing(count, 0.0);
  ParallelFor(count, 64, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    Scratch& scratch = ThreadScratch();
    for (std::size_t j = begin; j < end; ++j) {
      spacing[j] = SpacingAt(positions[probe[j]], &scratch);
    }
  });
  std::vector<double> positive;
  for (double v : spacing) {
    if (v > 0.0 && std::isfinite(v)) positive.push_back(v);
  }
  if (positive.size() < 16) return;
  std::nth_element(positive.begin(), positive.begin() + positive.size() / 2, positive.end());
  const double median_spacing = positive[positive.size() / 2];
  scale_report.spacing = median_spacing;
  scale_report.probes = count;

  // Regions: cells holding about kScaleProbesPerRegion probes. A first size from the spacing
  // (a sample's area is about (d / 1.5)^2 for the mean k-neighbour distance d), corrected once
  // by the occupied cells it gives (a surface's cell count goes with 1 / size^2).
  field.origin = bounds.min();
  auto occupied = [&](float cell) {
    absl::flat_hash_map<std::uint64_t, std::uint32_t> cells;
    field.cell = cell;
    for (std::size_t j = 0; j < count; ++j) {
      const std::array<std::int64_t, 3> c = field.CellOf(positions[probe[j]]);
      cells.emplace(ScaleField::Key(c[0], c[1], c[2]), 0u);
    }
    return cells.size();
  };
  float cell = static_cast<float>(std::sqrt(kScaleProbesPerRegion * static_cast<double>(stride)) *
                                  median_spacing / 1.5);
  const std::size_t first_cells = occupied(cell);
  cell *= static_cast<float>(std::sqrt(kScaleProbesPerRegion * static_cast<double>(first_cells) /
                                       static_cast<double>(count)));
  field.cell = cell;
  std::vector<std::uint32_t> region_of_probe(count);
  std::vector<std::vector<std::uint32_t>> members;
  for (std::size_t j = 0; j < count; ++j) {
    const std::array<std::int64_t, 3> c = field.CellOf(positions[probe[j]]);
    const auto [it, added] = field.region_of.emplace(ScaleField::Key(c[0], c[1], c[2]),
                                                     static_cast<std::uint32_t>(members.size()));
    if (added) members.emplace_back();
    region_of_probe[j] = it->second;
    members[it->second].push_back(static_cast<std::uint32_t>(j));
  }
  const std::size_t regions = members.size();
  std::vector<double> region_spacing(regions, median_spacing);
  field.centre.assign(regions, Eigen::Vector3f::Zero());
  for (std::size_t r = 0; r < regions; ++r) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    std::vector<double> own;
    for (std::uint32_t j : members[r]) {
      sum += positions[probe[j]].cast<double>();
      if (spacing[j] > 0.0 && std::isfinite(spacing[j])) own.push_back(spacing[j]);
    }
    field.centre[r] = (sum / static_cast<double>(members[r].size())).cast<float>();
    if (!own.empty()) {
      std::nth_element(own.begin(), own.begin() + own.size() / 2, own.end());
      region_spacing[r] = own[own.size() / 2];
    }
  }
  // Each region's pool: itself and the occupied cells around it, weighted by the distance of
  // their centroids.
  std::vector<std::vector<std::pair<std::uint32_t, double>>> pool(regions);
  for (std::size_t r = 0; r < regions; ++r) {
    const std::array<std::int64_t, 3> c = field.CellOf(field.centre[r]);
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = field.region_of.find(ScaleField::Key(c[0] + dx, c[1] + dy, c[2] + dz));
          if (it == field.region_of.end()) continue;
          const double d2 = (field.centre[it->second] - field.centre[r]).squaredNorm();
          pool[r].push_back({it->second, std::exp(-d2 / (static_cast<double>(cell) * cell))});
        }
      }
    }
    // The cell of the centroid may differ from the region's own (a centroid near a face).
    bool has_self = false;
    for (const auto& [q, w] : pool[r]) has_self = has_self || q == r;
    if (!has_self) pool[r].push_back({static_cast<std::uint32_t>(r), 1.0});
  }

  // The leave-one-out error of each probe at the candidate levels, a level at a time.
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> error(count * kScaleLevels, nan);
  std::vector<double> divergence(count * kScaleLevels, nan);
  std::vector<double> noise2(count, -1.0);
  std::vector<int> done(regions, 0);  // levels evaluated per region
  std::vector<double> sum(regions * kScaleLevels, 0.0);
  std::vector<double> sum_divergence(regions * kScaleLevels, 0.0);
  std::vector<double> valid(regions * kScaleLevels, 0.0);
  auto evaluate = [&](const std::vector<std::uint32_t>& which) {
    // Each listed region's probes at its next level.
    std::vector<std::uint32_t> work;
    for (std::uint32_t r : which) {
      for (std::uint32_t j : members[r]) work.push_back(j);
    }
    std::sort(work.begin(), work.end());
    ParallelFor(work.size(), 16, threads, nullptr, [&](std::size_t begin, std::size_t end) {
      for (std::size_t t = begin; t < end; ++t) {
        const std::uint32_t j = work[t];
        const std::uint32_t r = region_of_probe[j];
        const int level = done[r];
        const double h = scale_report.levels[level] * region_spacing[r];
        // The smoother's residual at the probe, and its divergence: how far the result moves
        // along the normal when the probe's sample (and the point projected) moves by delta.
        const Eigen::Vector3f& x = positions[probe[j]];
        ProbeControl control{.h = h, .tolerance = kProbeTolerance};
        ProbeFit fit;
        const MlsProjection p = ProjectWith(x, std::nullopt, &control, &fit);
        if (p.outcome == MlsOutcome::kUnchanged || !std::isfinite(fit.residual)) continue;
        const double delta = kDivergenceStep * h;
        const Eigen::Vector3f moved = x + static_cast<float>(delta) * p.normal;
        ProbeControl shifted{.h = h,
                             .tolerance = kProbeTolerance,
                             .sample = static_cast<std::int64_t>(probe[j]),
                             .sample_at = moved};
        const MlsProjection q = ProjectWith(moved, std::nullopt, &shifted, nullptr);
        const double d =
            q.outcome == MlsOutcome::kUnchanged
                ? 1.0
                : (q.position - p.position).cast<double>().dot(p.normal.cast<double>()) / delta;
        // The residual across the fitted surface (along its normal at the result; the height
        // along the reference plane's normal grows with the slope of the fit over it).
        const double residual = (x - p.position).cast<double>().dot(p.normal.cast<double>());
        error[j * kScaleLevels + level] = residual * residual;
        divergence[j * kScaleLevels + level] = std::isfinite(d) ? d : 1.0;
        if (level == 0) noise2[j] = fit.noise2;
      }
    });
    scale_report.projections += work.size();
    for (std::uint32_t r : which) {
      const int level = done[r];
      for (std::uint32_t j : members[r]) {
        const double e = error[j * kScaleLevels + level];
        if (std::isnan(e)) continue;
        sum[r * kScaleLevels + level] += e;
        sum_divergence[r * kScaleLevels + level] += divergence[j * kScaleLevels + level];
        valid[r * kScaleLevels + level] += 1.0;
      }
      ++done[r];
    }
  };
  std::vector<std::uint32_t> all(regions);
  std::iota(all.begin(), all.end(), 0u);
  for (int level = 0; level < kInitialScaleLevels; ++level) evaluate(all);
  // The pooled error of region r at each level its whole pool has: (levels, values).
  auto pooled = [&](std::size_t r, std::vector<double>* out) {
    int complete = kScaleLevels;
    for (const auto& [q, w] : pool[r]) complete = std::min(complete, done[q]);
    out->assign(complete, nan);
    // Generalised cross-validation: the mean squared residual over (1 - mean divergence)^2
    // estimates the noise variance plus the smoother's mean squared error.
    for (int j = 0; j < complete; ++j) {
      double s = 0.0, d = 0.0, c = 0.0;
      for (const auto& [q, w] : pool[r]) {
        s += w * sum[q * kScaleLevels + j];
        d += w * sum_divergence[q * kScaleLevels + j];
        c += w * valid[q * kScaleLevels + j];
      }
      if (!(c > 0.0)) continue;
      const double free = 1.0 - std::clamp(d / c, 0.0, kMaxDivergence);
      (*out)[j] = s / c / (free * free);
    }
  };
  auto least = [](const std::vector<double>& v) {
    int best = -1;
    for (int j = 0; j < static_cast<int>(v.size()); ++j) {
      if (!std::isnan(v[j]) && (best < 0 || v[j] < v[best])) best = j;
    }
    return best;
  };
  // Further levels where a region's pooled error still falls at its largest level: that
  // region and its pool evaluate their next level.
  std::vector<double> values;
  for (int round = 0; round < 4 * kScaleLevels; ++round) {
    std::vector<char> next(regions, 0);
    bool any = false;
    for (std::size_t r = 0; r < regions; ++r) {
      pooled(r, &values);
      const int best = least(values);
      const int top = static_cast<int>(values.size()) - 1;
      if (best < 0 || best != top || top + 1 >= kScaleLevels) continue;
      for (const auto& [q, w] : pool[r]) {
        if (done[q] <= top + 1 && done[q] < kScaleLevels) next[q] = 1;
      }
      any = true;
    }
    if (!any) break;
    std::vector<std::uint32_t> which;
    for (std::size_t r = 0; r < regions; ++r) {
      if (next[r]) which.push_back(static_cast<std::uint32_t>(r));
    }
    if (which.empty()) break;
    evaluate(which);
  }

  // The choice per region: the least pooled error, refined by the parabola through it and its
  // two neighbouring levels (in log h, where the levels are evenly spaced).
  field.log_h.assign(regions, 0.0f);
  std::vector<double> region_noise;
  std::vector<double> share(kScaleLevels, 0.0);
  for (std::size_t r = 0; r < regions; ++r) {
    pooled(r, &values);
    const int best = least(values);
    double level = best < 0 ? 3.0 : static_cast<double>(best);
    if (best > 0 && best + 1 < static_cast<int>(values.size()) && !std::isnan(values[best - 1]) &&
        !std::isnan(values[best + 1])) {
      const double lo = values[best - 1], mid = values[best], hi = values[best + 1];
      const double curvature = lo - 2.0 * mid + hi;
      if (curvature > 0.0) level += std::clamp(0.5 * (lo - hi) / curvature, -0.5, 0.5);
    }
    // In steps of 1/16 level (2 % of h): the errors' last bits, which follow the samples'
    // storage order, do not reach h.
    level = std::round(level * 16.0) / 16.0;
    const double h = kFirstScale * std::pow(kScaleStep, level) * region_spacing[r];
    field.log_h[r] = static_cast<float>(std::log(h));
    share[static_cast<std::size_t>(std::clamp(std::lround(level), 0L, kScaleLevels - 1L))] += 1.0;
    std::vector<double> own;
    for (std::uint32_t j : members[r]) {
      if (noise2[j] >= 0.0) own.push_back(noise2[j]);
    }
    if (!own.empty()) {
      std::nth_element(own.begin(), own.begin() + own.size() / 2, own.end());
      region_noise.push_back(std::sqrt(own[own.size() / 2]));
    }
  }
  std::vector<float> sorted = field.log_h;
  std::sort(sorted.begin(), sorted.end());
  field.fallback_log_h = sorted[sorted.size() / 2];
  scale_report.regions = regions;
  scale_report.region_size = cell;
  scale_report.h_min = std::exp(static_cast<double>(sorted.front()));
  scale_report.h_median = std::exp(static_cast<double>(field.fallback_log_h));
  scale_report.h_max = std::exp(static_cast<double>(sorted.back()));
  for (double& v : share) v /= static_cast<double>(regions);
  scale_report.share = share;
  if (!region_noise.empty()) {
    std::nth_element(region_noise.begin(), region_noise.begin() + region_noise.size() / 2,
                     region_noise.end());
    scale_report.noise = region_noise[region_noise.size() / 2];
  }
}

}  // namespace scanclean
