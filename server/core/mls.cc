// The MLS projection's public API (server/core/mls.h) beside the surface: its options and
// their validation, the outcome counts, ProjectAll over many points, the support margin and
// the scale statistics. The surface, its scale choice and the projection itself are in
// mls_surface.cc, mls_scales.cc and mls_project.cc (internals in mls_internal.h).
#include "server/core/mls.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <mutex>

#include "absl/strings/str_format.h"
#include "server/core/memory.h"
#include "server/core/mls_internal.h"
#include "server/core/parallel.h"
#include "server/core/radix_sort.h"

namespace scanclean {
using namespace mls_internal;  // NOLINT(build/namespaces): the MLS sources' own internals

const OptionList<MlsOptions>& MlsOptionList() {
  static const auto* const list = new OptionList<MlsOptions>(
      OptionList<MlsOptions>()
          .Int("degree", &MlsOptions::degree, OptionRange::Closed(1, 2),
               "MLS polynomial degree: 1 (the reference plane) or 2")
          .Bool("shrink", &MlsOptions::shrink,
                "1 = degree 2 blended towards the plane fit where noise hides the curvature")
          .Real("h", &MlsOptions::h, OptionRange::AtLeast(0),
                "MLS Gaussian scale; auto (or 0): per point, as h_scale says")
          .Unit("world units")
          .AutoAt(0)
          .Real("h_scale", &MlsOptions::h_scale, OptionRange::Closed(0, 100),
                "with h auto: the paper's adaptive h as this multiple of the k-neighbour "
                "spacing; auto (or 0): h chosen per region from the data (least "
                "cross-validated prediction error)")
          .Unit("spacings")
          .AutoAt(0)
          .Int("k", &MlsOptions::k, OptionRange::Closed(MlsOptions::kMinK, MlsOptions::kMaxK),
               "neighbours of the adaptive h estimate")
          .Unit("points")
          .Real("cutoff", &MlsOptions::cutoff, OptionRange::Closed(1, 6),
                "support radius: samples beyond cutoff x h (weights below exp(-cutoff^2)) are "
                "dropped")
          .Unit("multiples of h")
          .Int("max_iterations", &MlsOptions::max_iterations, OptionRange::Closed(1, 1000),
               "reference-plane iterations at most")
          .Real("tolerance", &MlsOptions::tolerance, OptionRange::Open(0, 1),
                "reference-plane convergence: moves below tolerance x h")
          .Unit("multiples of h"));
  return *list;
}

absl::Status Validate(const MlsOptions& options) {
  return MlsOptionList().Validate(options, "mls.");
}

void MlsStats::Add(MlsOutcome outcome) {
  switch (outcome) {
    case MlsOutcome::kProjected:
      ++projected;
      break;
    case MlsOutcome::kNotConverged:
      ++not_converged;
      break;
    case MlsOutcome::kPlaneFallback:
      ++plane_fallback;
      break;
    case MlsOutcome::kUnchanged:
      ++unchanged;
      break;
  }
}

void MlsStats::Merge(const MlsStats& other) {
  projected += other.projected;
  not_converged += other.not_converged;
  plane_fallback += other.plane_fallback;
  unchanged += other.unchanged;
}

absl::StatusOr<std::vector<MlsProjection>> ProjectAll(const MlsSurface& surface,
                                                      std::span<const Eigen::Vector3f> xs,
                                                      std::span<const Eigen::Vector3f> hints,
                                                      int threads, const Interrupter* interrupter,
                                                      MlsStats* stats) {
  if (!hints.empty() && hints.size() != xs.size()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("ProjectAll: %d hints for %d points (give none or one per point)",
                        hints.size(), xs.size()));
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("mls projection cancelled");
  std::vector<MlsProjection> out;
  out.reserve(xs.size());
  AdviseHugePages(out.data(), xs.size() * sizeof(MlsProjection));
  out.resize(xs.size());
  // Cell by cell, so that the queries of a cell share its candidate block.
  const std::vector<std::uint32_t> order = surface.SpatialOrder(xs, threads);
  std::mutex stats_mutex;
  MlsStats total;
  std::atomic<std::size_t> done{0};
  constexpr std::size_t kGrain = 512;
  const bool ok =
      ParallelFor(xs.size(), kGrain, threads, interrupter, [&](std::size_t begin, std::size_t end) {
        MlsStats local;
        // The points are visited out of storage order: read the
        // chunk's points (and hints) first and write its results
        // last, in loops whose memory accesses overlap.
        thread_local std::vector<Eigen::Vector3f> chunk_xs;
        thread_local std::vector<Eigen::Vector3f> chunk_hints;
        thread_local std::vector<MlsProjection> chunk_out;
        const std::size_t m = end - begin;
        chunk_xs.resize(m);
        chunk_out.resize(m);
        for (std::size_t j = 0; j < m; ++j) {
          chunk_xs[j] = xs[order[begin + j]];
        }
        if (!hints.empty()) {
          chunk_hints.resize(m);
          for (std::size_t j = 0; j < m; ++j) {
            chunk_hints[j] = hints[order[begin + j]];
          }
        }
        for (std::size_t j = 0; j < m; ++j) {
          std::optional<Eigen::Vector3f> hint;
          if (!hints.empty()) hint = chunk_hints[j];
          chunk_out[j] = surface.Project(chunk_xs[j], hint);
          local.Add(chunk_out[j].outcome);
        }
        for (std::size_t j = 0; j < m; ++j) {
          out[order[begin + j]] = chunk_out[j];
        }
        {
          std::lock_guard<std::mutex> lock(stats_mutex);
          total.Merge(local);
        }
        const std::size_t finished = done.fetch_add(end - begin) + (end - begin);
        ReportProgress(interrupter, "mls",
                       static_cast<double>(finished) / static_cast<double>(xs.size()));
      });
  if (!ok) return absl::CancelledError("mls projection cancelled");
  if (stats != nullptr) stats->Merge(total);
  return out;
}

std::vector<Slot> SlotsNear(const PointSet& points, const HashGrid& grid,
                            const Eigen::AlignedBox3f& box, float margin) {
  std::vector<Slot> slots;
  if (box.isEmpty()) return slots;
  const float m = std::isfinite(margin) ? std::max(margin, 0.0f) : 0.0f;
  const Eigen::AlignedBox3f grown(box.min() - Eigen::Vector3f::Constant(m),
                                  box.max() + Eigen::Vector3f::Constant(m));
  grid.ForEachInBox(points, grown, [&](Slot slot) {
    if (points.is_live(slot)) slots.push_back(slot);
  });
  SortSlots(&slots);
  return slots;
}

float MlsSupportMargin(const MlsOptions& options, float spacing) {
  if (options.h > 0.0) return static_cast<float>(options.cutoff * options.h);
  const double kth =
      std::sqrt(static_cast<double>(options.k) / 3.14159265358979323846) * std::max(0.0f, spacing);
  const double factor = options.h_scale > 0.0 ? options.h_scale : MlsLargestScaleFactor();
  return static_cast<float>(options.cutoff * factor * kth);
}

std::vector<double> ScaleQuantiles(std::span<const MlsProjection> projections) {
  std::vector<float> hs;
  hs.reserve(projections.size());
  for (const MlsProjection& p : projections) {
    if (p.h > 0.0f) hs.push_back(p.h);
  }
  if (hs.empty()) return {};
  std::sort(hs.begin(), hs.end());
  auto at = [&](double q) {
    const auto i = static_cast<std::size_t>(q * static_cast<double>(hs.size()));
    return static_cast<double>(hs[std::min(hs.size() - 1, i)]);
  };
  return {hs.front(), at(0.1), at(0.5), at(0.9), hs.back()};
}

void AddScaleStats(const MlsScaleReport& report, std::span<const double> quantiles,
                   std::map<std::string, double>* stats) {
  static constexpr const char* kKeys[] = {"h_min", "h_p10", "h_p50", "h_p90", "h_max"};
  for (std::size_t q = 0; q < quantiles.size() && q < 5; ++q) (*stats)[kKeys[q]] = quantiles[q];
  // To four significant digits: its last bits follow the samples' storage order (the fits'
  // float sums), which the choice of h does not (ChooseScales).
  double noise = report.noise;
  if (noise > 0.0 && std::isfinite(noise)) {
    const double unit = std::pow(10.0, std::floor(std::log10(noise)) - 3.0);
    noise = std::round(noise / unit) * unit;
  }
  (*stats)["noise"] = noise;
  (*stats)["scale_probes"] = static_cast<double>(report.probes);
  (*stats)["scale_regions"] = static_cast<double>(report.regions);
  // Every level, so that the keys do not depend on the data.
  for (std::size_t j = 0; j < report.levels.size(); ++j) {
    (*stats)[absl::StrFormat("share_h%.2f", report.levels[j])] =
        j < report.share.size() ? report.share[j] : 0.0;
  }
}

double MlsLargestScaleFactor() { return kFirstScale * std::pow(kScaleStep, kScaleLevels - 1); }

int MlsPassLanes() { return kWidestLanes ? 16 : kWideLanes ? 8 : 4; }

}  // namespace scanclean
