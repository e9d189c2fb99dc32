// Synthetic scans with known defects, for tests, benchmarks and the demo.
//
// Each generator samples a surface uniformly by area (optionally with a density gradient),
// displaces the samples along the surface normal by Gaussian "depth" noise, cuts disc holes,
// and adds two kinds of outliers the paper (§5.3) distinguishes: points scattered uniformly in
// the bounding box and small clusters hovering a few spacings above the surface. Every point
// carries a uint8 attribute "label" (SampleLabel) so that tests and benchmarks can score a
// cleaning step against the truth; the file writers keep it like any other scalar.
//
// Determinism: only std::mt19937_64 is used (its output sequence is fixed by the standard);
// uniform and Gaussian variates are derived from it here rather than through the
// implementation-defined std:: distributions, so a seed gives the same scan on every platform
// (up to the last bit of libm's log/sin/cos).
#ifndef SCANCLEAN_SERVER_CORE_SAMPLE_SCAN_H_
#define SCANCLEAN_SERVER_CORE_SAMPLE_SCAN_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/brush.h"
#include "server/core/point_set.h"

namespace scanclean {

enum class SampleShape {
  kSphere,       // radius `size`, centred at the origin
  kTorus,        // major radius `size`, minor radius 0.35 * size, in the xy plane
  kHeightField,  // bumpy terrain over [-size, size]^2, z up
  kBlock,        // a stepped block with a chamfered edge (sharp features), base on z = 0
};

// "sphere", "torus", "heightfield" (or "height"), "block" (or "part"); false when unknown.
bool ParseSampleShape(std::string_view name, SampleShape* shape);
std::string_view SampleShapeName(SampleShape shape);

// Values of the "label" attribute.
enum SampleLabel : std::uint8_t {
  kLabelSurface = 0,
  kLabelScatteredOutlier = 1,
  kLabelClusteredOutlier = 2,
};

inline constexpr std::string_view kSampleLabelAttribute = "label";

struct SampleScanOptions {
  SampleShape shape = SampleShape::kSphere;
  std::size_t points = 20000;  // surface points (outliers come on top)
  double size = 1.0;           // characteristic size of the shape, world units
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // translation applied to the shape, world
  double noise = 0.0;               // Gaussian sigma along the normal, fraction of the
                                    // bounding-box diagonal of the clean shape
  double density_variation = 1.0;   // >= 1: sampling density falls linearly from 1 at -x to
                                    // 1/density_variation at +x (1 = uniform)
  double uniform_outliers = 0.0;    // scattered outliers, fraction of `points`, in the
                                    // shape's bounding box padded by 5 %
  double clustered_outliers = 0.0;  // clustered outliers, fraction of `points`
  int cluster_min = 5;              // points per cluster, inclusive range
  int cluster_max = 25;
  double hover_min = 3.0;  // cluster centre height above the surface, in spacings
  double hover_max = 8.0;
  double cluster_spread = 0.7;  // Gaussian sigma of a cluster, in spacings
  int holes = 0;                // disc holes cut into the surface
  double hole_radius = 0.15;    // hole radius, fraction of `size`
  bool colors = true;           // colour ramp over height
  bool normals = false;         // exact normals (outliers get random unit normals)
  std::uint64_t seed = 1;
};

// Bounds of SampleScanOptions::size and ::center (scan units).
inline constexpr double kMaxSampleSize = 1e9;
inline constexpr double kMaxSampleCenter = 1e15;

// InvalidArgument naming the field and bound.
absl::Status Validate(const SampleScanOptions& options);

// The height field of SampleShape::kHeightField with characteristic size `size` (before the
// `center` translation): z = HeightFieldHeight(size, x, y) over [-size, size]^2, and its
// gradient (dz/dx, dz/dy). Exposed so that evaluations can measure distances to the true
// surface.
double HeightFieldHeight(double size, double x, double y);
Eigen::Vector2d HeightFieldGradient(double size, double x, double y);

// What a generator produced (all counts are of points in the returned set).
struct SampleScanReport {
  std::size_t surface = 0;
  std::size_t scattered_outliers = 0;
  std::size_t clustered_outliers = 0;
  std::size_t clusters = 0;
  double spacing = 0.0;      // mean surface sample spacing sqrt(area / points), world units
  double noise_sigma = 0.0;  // absolute noise sigma, world units
};

// Surface points first, then scattered outliers, then clustered outliers; ids 0..n-1 in that
// order. World frame: the set's origin is `options.center`.
absl::StatusOr<PointSet> MakeSampleScan(const SampleScanOptions& options,
                                        SampleScanReport* report = nullptr);

// The demo scene: a unit sphere resting on a square ground plate (z up), sampled with noise
// and a density falloff, some scattered outliers, a few small clusters floating near the
// sphere, and a dense clump of junk (a stray piece of scanner fixture) that lies entirely
// inside DemoJunkBox(). The clump is labelled kLabelClusteredOutlier like the small clusters.
PointSet MakeDemoScan(std::uint64_t seed = 1, SampleScanReport* report = nullptr);
// The box (world coordinates) holding the demo's junk clump and, apart from the odd
// scattered outlier, nothing else.
Brush DemoJunkBox();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SAMPLE_SCAN_H_
