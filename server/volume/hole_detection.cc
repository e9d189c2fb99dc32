#include "server/volume/hole_detection.h"

#include <openvdb/openvdb.h>
#include <openvdb/tree/ValueAccessor.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/parallel.h"
#include "server/core/plane_fit.h"
#include "server/volume/openvdb_util.h"

namespace scanclean {
namespace {

using volume_internal::Guarded;
using volume_internal::InitializeOpenVdb;

constexpr std::int32_t kNone = -1;
constexpr double kTwoPi = 2.0 * std::numbers::pi;
// Voxels per block of the parallel passes.
constexpr std::size_t kGrain = 2048;
// Rim voxels this many voxels apart (Chebyshev) or closer belong to one rim, so that a rim
// stays one piece where a voxel of it missed the test.
constexpr int kLinkReach = 2;
// A neighbour counts for the angular test when its offset from the voxel's centroid is at most
// this steep against the tangent plane (sine of the angle, 64 degrees): samples of another
// sheet right above or below are left out, those of the other face at a crease stay in.
constexpr double kMaxSlope = 0.9;
// With coherent sample normals, a neighbour whose normal points against the voxel's by more
// than this (cosine) belongs to another sheet (the other side of a thin part) and is left out.
constexpr double kOtherSheet = -0.3;
// The mean of a voxel's sample normals is used as its tangent-plane normal when its length is
// at least this share of the count (the normals agree).
constexpr double kCoherentNormals = 0.5;
// The gaps of a rim's voxels must face its centre at least this much on average (mean cosine).
constexpr double kMinInwardness = 0.2;

struct VoxelMoments {
  int count = 0;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
  Eigen::Vector3d normal_sum = Eigen::Vector3d::Zero();
  Eigen::Vector3f first_normal = Eigen::Vector3f::Zero();
};

// The widest gap between the sorted angles `a` (radians, in [-pi, pi]) around the circle, and
// the angle of its middle.
std::pair<double, double> WidestGap(std::vector<double>* a) {
  std::sort(a->begin(), a->end());
  double widest = kTwoPi + a->front() - a->back();
  double middle = a->back() + 0.5 * widest;
  for (std::size_t i = 1; i < a->size(); ++i) {
    const double g = (*a)[i] - (*a)[i - 1];
    if (g > widest) {
      widest = g;
      middle = (*a)[i - 1] + 0.5 * g;
    }
  }
  return {widest, middle};
}

// An orthonormal pair spanning the plane perpendicular to the unit `n`.
std::pair<Eigen::Vector3d, Eigen::Vector3d> TangentBasis(const Eigen::Vector3d& n) {
  const Eigen::Vector3d t1 = n.unitOrthogonal();
  return {t1, n.cross(t1)};
}

std::int32_t Find(const openvdb::Int32Grid::ConstAccessor& acc, int x, int y, int z) {
  std::int32_t v = kNone;
  return acc.probeValue(openvdb::Coord(x, y, z), v) ? v : kNone;
}

int FindRoot(std::vector<std::int32_t>* parent, std::int32_t i) {
  while ((*parent)[i] != i) {
    (*parent)[i] = (*parent)[(*parent)[i]];
    i = (*parent)[i];
  }
  return i;
}

}  // namespace

absl::Status Validate(const HoleDetectionOptions& options) {
  if (!(options.voxel > 0.0f) || !std::isfinite(options.voxel)) {
    return absl::InvalidArgumentError(
        absl::StrCat("voxel must be a finite size > 0, got ", options.voxel));
  }
  if (options.reach < 1 || options.reach > 4) {
    return absl::InvalidArgumentError(absl::StrCat("reach must be in [1, 4], got ", options.reach));
  }
  if (!(options.rim_gap_deg > 0.0 && options.rim_gap_deg < 360.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("rim_gap_deg must be in (0, 360), got ", options.rim_gap_deg));
  }
  if (!(options.closure_gap_deg > 0.0 && options.closure_gap_deg < 360.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("closure_gap_deg must be in (0, 360), got ", options.closure_gap_deg));
  }
  if (options.min_rim_voxels < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("min_rim_voxels must be >= 1, got ", options.min_rim_voxels));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  return absl::OkStatus();
}

std::size_t EstimateRimDetectionBytes(std::size_t points) {
  // At most one voxel per sample: its moments (~160 bytes), coordinate, centroid, normal, gap
  // direction and flags (~60), the index tree (~8 when sparse, leaves of 8^3 int32) and the
  // per-sample voxel index (4).
  return points * (160 + 60 + 8 + 4) + (std::size_t{1} << 16);
}

absl::StatusOr<std::vector<DetectedRim>> DetectRims(std::span<const Eigen::Vector3f> positions,
                                                    std::span<const Eigen::Vector3f> normals,
                                                    const HoleDetectionOptions& options,
                                                    const Interrupter* interrupter,
                                                    HoleDetectionReport* report) {
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (!normals.empty() && normals.size() != positions.size()) {
    return absl::InvalidArgumentError("normals must be empty or one per position");
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("hole detection cancelled");
  InitializeOpenVdb();
  HoleDetectionReport local_report;
  HoleDetectionReport& rep = report != nullptr ? *report : local_report;
  rep = HoleDetectionReport{};
  std::vector<DetectedRim> rims;

  absl::Status status = Guarded("hole detection", [&]() -> absl::Status {
    const double v = options.voxel;
    // 1. Samples into voxels, in input order (voxel indices by first sample).
    openvdb::Int32Grid::Ptr index = openvdb::Int32Grid::create(kNone);
    std::vector<Eigen::Vector3i> coords;
    std::vector<VoxelMoments> moments;
    {
      openvdb::Int32Grid::Accessor acc = index->getAccessor();
      for (std::size_t i = 0; i < positions.size(); ++i) {
        const Eigen::Vector3f& p = positions[i];
        if (!p.allFinite()) continue;
        const Eigen::Vector3i c(static_cast<int>(std::floor(p.x() / v + 0.5)),
                                static_cast<int>(std::floor(p.y() / v + 0.5)),
                                static_cast<int>(std::floor(p.z() / v + 0.5)));
        std::int32_t at = kNone;
        if (!acc.probeValue(openvdb::Coord(c.x(), c.y(), c.z()), at)) {
          at = static_cast<std::int32_t>(coords.size());
          acc.setValueOn(openvdb::Coord(c.x(), c.y(), c.z()), at);
          coords.push_back(c);
          moments.emplace_back();
        }
        VoxelMoments& m = moments[at];
        // Offsets from the voxel centre keep the sums well conditioned.
        const Eigen::Vector3d d = p.cast<double>() - c.cast<double>() * v;
        ++m.count;
        m.sum += d;
        m.outer += d * d.transpose();
        if (!normals.empty() && normals[i].allFinite() && normals[i].squaredNorm() > 0.0f) {
          Eigen::Vector3f n = normals[i].normalized();
          if (m.first_normal.squaredNorm() == 0.0f) m.first_normal = n;
          if (n.dot(m.first_normal) < 0.0f) n = -n;
          m.normal_sum += n.cast<double>();
        }
        if ((i & 0xffff) == 0 && WasCancelled(interrupter)) {
          return absl::CancelledError("hole detection cancelled");
        }
      }
    }
    const std::size_t n = coords.size();
    rep.occupied_voxels = n;
    if (n == 0) return absl::OkStatus();
    ReportProgress(interrupter, "detect", 0.3);

    // 2. Centroid and tangent-plane normal of every voxel.
    std::vector<Eigen::Vector3d> centroid(n), normal(n);
    std::vector<std::uint8_t> oriented(n, 0);  // the normal is the samples' (signed)
    const int r = options.reach;
    if (!ParallelFor(
            n, kGrain, options.threads, interrupter, [&](std::size_t begin, std::size_t end) {
              openvdb::Int32Grid::ConstAccessor acc = index->getConstAccessor();
              for (std::size_t i = begin; i < end; ++i) {
                const VoxelMoments& m = moments[i];
                const Eigen::Vector3d base = coords[i].cast<double>() * v;
                centroid[i] = base + m.sum / m.count;
                if (m.normal_sum.norm() >= kCoherentNormals * m.count) {
                  normal[i] = m.normal_sum.normalized();
                  continue;
                }
                int count = 0;
                Eigen::Vector3d sum = Eigen::Vector3d::Zero();
                Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
                const Eigen::Vector3i& c = coords[i];
                for (int dx = -1; dx <= 1; ++dx) {
                  for (int dy = -1; dy <= 1; ++dy) {
                    for (int dz = -1; dz <= 1; ++dz) {
                      const std::int32_t j = Find(acc, c.x() + dx, c.y() + dy, c.z() + dz);
                      if (j == kNone) continue;
                      const VoxelMoments& o = moments[j];
                      // Re-centre the neighbour's sums on this voxel's centre.
                      const Eigen::Vector3d shift = Eigen::Vector3d(dx, dy, dz) * v;
                      count += o.count;
                      sum += o.sum + o.count * shift;
                      outer += o.outer + o.sum * shift.transpose() + shift * o.sum.transpose() +
                               o.count * shift * shift.transpose();
                    }
                  }
                }
                const Eigen::Vector3d mean = sum / count;
                const Eigen::Matrix3d cov = outer / count - mean * mean.transpose();
                const double scale = cov.cwiseAbs().maxCoeff();
                normal[i] = Eigen::Vector3d::UnitZ();
                if (count >= 3 && scale > 0.0 && std::isfinite(scale)) {
                  const PlaneFit fit = PlaneOfScaledCovariance(mean, cov / scale, scale);
                  if (fit.dimension == 2) normal[i] = fit.normal;
                }
              }
            })) {
      return absl::CancelledError("hole detection cancelled");
    }
    ReportProgress(interrupter, "detect", 0.5);

    // 3. The angular test.
    std::vector<std::uint8_t> rim(n, 0);
    std::vector<Eigen::Vector3d> gap_direction(n, Eigen::Vector3d::Zero());
    const double max_reach = (r + 0.5) * v;
    const double rim_gap = options.rim_gap_deg * std::numbers::pi / 180.0;
    if (!ParallelFor(n, kGrain, options.threads, interrupter,
                     [&](std::size_t begin, std::size_t end) {
                       openvdb::Int32Grid::ConstAccessor acc = index->getConstAccessor();
                       std::vector<double> angles;
                       for (std::size_t i = begin; i < end; ++i) {
                         const auto [t1, t2] = TangentBasis(normal[i]);
                         const Eigen::Vector3i& c = coords[i];
                         angles.clear();
                         for (int dx = -r; dx <= r; ++dx) {
                           for (int dy = -r; dy <= r; ++dy) {
                             for (int dz = -r; dz <= r; ++dz) {
                               if (dx == 0 && dy == 0 && dz == 0) continue;
                               const std::int32_t j = Find(acc, c.x() + dx, c.y() + dy, c.z() + dz);
                               if (j == kNone) continue;
                               const Eigen::Vector3d d = centroid[j] - centroid[i];
                               const double len = d.norm();
                               if (!(len > 0.0) || len > max_reach) continue;
                               if (std::abs(d.dot(normal[i])) > kMaxSlope * len) continue;
                               if (oriented[i] != 0 && oriented[j] != 0 &&
                                   normal[i].dot(normal[j]) < kOtherSheet) {
                                 continue;
                               }
                               angles.push_back(std::atan2(d.dot(t2), d.dot(t1)));
                             }
                           }
                         }
                         if (angles.size() < 2) {
                           rim[i] = 1;  // isolated: a rim of its own (filtered by size later)
                           continue;
                         }
                         const auto [widest, middle] = WidestGap(&angles);
                         if (widest >= rim_gap) {
                           rim[i] = 1;
                           gap_direction[i] = std::cos(middle) * t1 + std::sin(middle) * t2;
                         }
                       }
                     })) {
      return absl::CancelledError("hole detection cancelled");
    }
    ReportProgress(interrupter, "detect", 0.8);

    // 4. Rims: rim voxels linked within kLinkReach, union-find with the lowest index as root.
    std::vector<std::int32_t> parent(n);
    std::iota(parent.begin(), parent.end(), 0);
    {
      openvdb::Int32Grid::ConstAccessor acc = index->getConstAccessor();
      for (std::size_t i = 0; i < n; ++i) {
        if (rim[i] == 0) continue;
        ++rep.rim_voxels;
        const Eigen::Vector3i& c = coords[i];
        for (int dx = -kLinkReach; dx <= kLinkReach; ++dx) {
          for (int dy = -kLinkReach; dy <= kLinkReach; ++dy) {
            for (int dz = -kLinkReach; dz <= kLinkReach; ++dz) {
              const std::int32_t j = Find(acc, c.x() + dx, c.y() + dy, c.z() + dz);
              if (j == kNone || rim[j] == 0) continue;
              const int a = FindRoot(&parent, static_cast<std::int32_t>(i));
              const int b = FindRoot(&parent, j);
              if (a != b) parent[std::max(a, b)] = std::min(a, b);
            }
          }
        }
      }
    }
    std::vector<std::int32_t> rim_of(n, kNone);
    for (std::size_t i = 0; i < n; ++i) {
      if (rim[i] == 0) continue;
      const int root = FindRoot(&parent, static_cast<std::int32_t>(i));
      if (rim_of[root] == kNone) {
        rim_of[root] = static_cast<std::int32_t>(rims.size());
        rims.emplace_back();
      }
      rim_of[i] = rim_of[root];
      rims[rim_of[i]].points.push_back(centroid[i].cast<float>());
    }
    // Members of every rim, in voxel order.
    std::vector<std::vector<std::int32_t>> members(rims.size());
    for (std::size_t i = 0; i < n; ++i) {
      if (rim_of[i] != kNone) members[rim_of[i]].push_back(static_cast<std::int32_t>(i));
    }
    rep.rims = rims.size();
    const double closure_gap = options.closure_gap_deg * std::numbers::pi / 180.0;
    for (std::size_t k = 0; k < rims.size(); ++k) {
      DetectedRim& out = rims[k];
      const std::vector<std::int32_t>& ids = members[k];
      out.voxels = ids.size();
      Eigen::Vector3d center = Eigen::Vector3d::Zero();
      Eigen::Vector3d mean_normal = Eigen::Vector3d::Zero();
      for (std::int32_t i : ids) {
        center += centroid[i];
        const Eigen::Vector3d& ni = normal[i];
        mean_normal += mean_normal.dot(ni) < 0.0 ? Eigen::Vector3d(-ni) : ni;
      }
      center /= static_cast<double>(ids.size());
      mean_normal = mean_normal.squaredNorm() > 0.0 ? Eigen::Vector3d(mean_normal.normalized())
                                                    : Eigen::Vector3d::UnitZ();
      double radius = 0.0;
      for (std::int32_t i : ids) radius = std::max(radius, (centroid[i] - center).norm());
      out.center = center.cast<float>();
      out.normal = mean_normal.cast<float>();
      out.radius = static_cast<float>(radius);
      // Closure in the plane fitted to the rim's points (the plane of the loop: for a hole
      // wrapped around a tube it is not the mean tangent plane, in which the loop folds over).
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (std::int32_t i : ids) {
        const Eigen::Vector3d d = centroid[i] - center;
        cov += d * d.transpose();
      }
      // A loop too thin to have a plane (its middle spread below 1e-6 of the largest) falls
      // back to the mean tangent plane.
      Eigen::Vector3d loop_normal = mean_normal;
      if (const double scale = cov.cwiseAbs().maxCoeff(); scale > 0.0 && std::isfinite(scale)) {
        const PlaneFit loop = PlaneOfScaledCovariance(center, cov / scale, scale, 1e-6);
        if (loop.dimension == 2) loop_normal = loop.normal;
      }
      const auto [t1, t2] = TangentBasis(loop_normal.normalized());
      std::vector<double> angles;
      double inward = 0.0;
      int inward_count = 0;
      for (std::int32_t i : ids) {
        const Eigen::Vector3d d = centroid[i] - center;
        if (std::hypot(d.dot(t1), d.dot(t2)) > 1e-6 * v) {
          angles.push_back(std::atan2(d.dot(t2), d.dot(t1)));
        }
        if (gap_direction[i].squaredNorm() > 0.0) {
          const Eigen::Vector3d to_center = -(d - d.dot(normal[i]) * normal[i]);
          if (to_center.norm() > 1e-6 * v) {
            inward += gap_direction[i].dot(to_center.normalized());
            ++inward_count;
          }
        }
      }
      out.closure_gap_deg =
          angles.size() >= 2 ? WidestGap(&angles).first * 180.0 / std::numbers::pi : 360.0;
      out.inwardness = inward_count > 0 ? inward / inward_count : 0.0;
      out.hole = out.voxels >= static_cast<std::size_t>(options.min_rim_voxels) && radius >= v &&
                 out.closure_gap_deg * std::numbers::pi / 180.0 <= closure_gap &&
                 out.inwardness >= kMinInwardness;
    }
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  ReportProgress(interrupter, "detect", 1.0);
  return rims;
}

}  // namespace scanclean
