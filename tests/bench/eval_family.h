// An evaluation family: surfaces with known geometry drawn from a seed, for judging the
// tools' defaults on data nobody tuned them to (tests/bench/mls_eval, tests/bench/outlier_eval).
//
// A member is drawn from (family seed, index): its shape class, the random geometry of that
// class, the noise (0.05-1 x the local spacing, isotropic or along the normal), the density
// ratio (1-10, varying smoothly over the surface in random directions), the outlier mix
// (uniform in the box, clustered, clusters hovering 1.5-5 spacings off the surface, sparse
// regions of the surface) and its point count, scale, pose. Every point carries a label, and
// every member an exact distance to its true surface (analytic, or exact point-to-triangle
// distances to the triangle mesh its points were sampled from) and, where it has creases,
// the distance to the nearest crease.
//
// Seeds: family seeds below kTuningSeedLimit are the tuning range (choose defaults and
// constants there); the reporting range is kTuningSeedLimit and above, drawn fresh per run
// (FreshReportingSeed) unless one is given, and printed. A reporting run never uses a tuning
// seed.
//
// Determinism: std::mt19937_64 with our own uniform and Gaussian conversions, so a member is
// the same on every platform (up to the last bits of libm).
#ifndef SCANCLEAN_TESTS_BENCH_EVAL_FAMILY_H_
#define SCANCLEAN_TESTS_BENCH_EVAL_FAMILY_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/kd_index.h"
#include "server/core/point_set.h"
#include "server/core/sample_scan.h"

namespace scanclean::bench {

// ---------------------------------------------------------------------------------------------
// True surfaces.

// A surface with an exact distance. Coordinates are those of the points it judges (for a
// family member: the PointSet's local frame).
class TrueSurface {
 public:
  virtual ~TrueSurface() = default;
  // The closest point of the surface to `p`.
  virtual Eigen::Vector3d Foot(const Eigen::Vector3d& p) const = 0;
  // The unit normal at a surface point (outward where the shape is closed).
  virtual Eigen::Vector3d Normal(const Eigen::Vector3d& on_surface) const = 0;
  // Distance of a surface point to the nearest crease; infinite on smooth shapes.
  virtual double CreaseDistance(const Eigen::Vector3d& on_surface) const {
    return std::numeric_limits<double>::infinity();
  }
  virtual bool HasCreases() const { return false; }
  virtual double Distance(const Eigen::Vector3d& p) const { return (p - Foot(p)).norm(); }
};

class TrueSphere : public TrueSurface {
 public:
  explicit TrueSphere(double radius) : radius_(radius) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override { return q.normalized(); }

 private:
  double radius_;
};

// x^2/a^2 + y^2/b^2 + z^2/c^2 = 1. The foot point solves the Lagrange condition
// q_i = e_i^2 p_i / (e_i^2 + t) for the root t of sum (e_i p_i / (e_i^2 + t))^2 = 1 on
// t > -min e_i^2 (bisection to the last bit), which is the closest point for every point
// outside and for points inside less deep than the smallest radius of curvature.
class TrueEllipsoid : public TrueSurface {
 public:
  explicit TrueEllipsoid(const Eigen::Vector3d& radii) : radii_(radii) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override;

 private:
  Eigen::Vector3d radii_;
};

// A torus around z: major radius R, minor radius r.
class TrueTorus : public TrueSurface {
 public:
  TrueTorus(double major, double minor) : major_(major), minor_(minor) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override;

 private:
  double major_, minor_;
};

// A smooth height field z = f(x, y) over the square [-half, half]^2; the foot point by the
// fixed-point iteration u <- xy(p - ((p - q(u)) . n(u)) n(u)), which has exactly the foot
// points as fixed points and contracts while the distance is small against the radius of
// curvature (always so for the noise of a scan).
class TrueHeightField : public TrueSurface {
 public:
  struct Field {
    virtual ~Field() = default;
    virtual double Height(double x, double y) const = 0;
    virtual Eigen::Vector2d Gradient(double x, double y) const = 0;
  };
  TrueHeightField(std::shared_ptr<const Field> field, double half)
      : field_(std::move(field)), half_(half) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override;
  Eigen::Vector3d At(const Eigen::Vector2d& u) const;
  const Field& field() const { return *field_; }

 private:
  std::shared_ptr<const Field> field_;
  double half_;
};

// The height field of server/core/sample_scan (SampleShape::kHeightField) as a TrueSurface.
std::unique_ptr<TrueHeightField> MakeSampleScanHeightField(double size);

// The union of several surfaces (two sheets): the nearest one answers.
class TrueUnion : public TrueSurface {
 public:
  explicit TrueUnion(std::vector<std::unique_ptr<TrueSurface>> parts) : parts_(std::move(parts)) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override;
  double CreaseDistance(const Eigen::Vector3d& q) const override;
  bool HasCreases() const override;

 private:
  const TrueSurface& Nearest(const Eigen::Vector3d& p) const;
  std::vector<std::unique_ptr<TrueSurface>> parts_;
};

// A triangle mesh (a soup is fine) with exact point-to-triangle distances: the nearest
// triangle by a k-d tree over triangle centroids and a radius query of (distance to the
// nearest centroid's triangle + the largest centroid-to-corner distance), then the exact
// closest point on each candidate. Long triangles are split for the search (the surface is the
// same). The normal is the nearest triangle's; crease segments are optional (the distance to
// the nearest by brute force over them).
class MeshSurface : public TrueSurface {
 public:
  using Triangle = std::array<std::uint32_t, 3>;
  using Segment = std::pair<Eigen::Vector3d, Eigen::Vector3d>;

  // `max_edge` > 0 splits triangles whose longest edge exceeds it (uniformly, into m^2).
  MeshSurface(std::vector<Eigen::Vector3d> vertices, std::vector<Triangle> triangles,
              std::vector<Segment> creases = {}, double max_edge = 0.0);

  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override;
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override;
  double CreaseDistance(const Eigen::Vector3d& q) const override;
  bool HasCreases() const override { return !creases_.empty(); }

  // The closest point and its triangle by trying every triangle (tests).
  Eigen::Vector3d FootByBruteForce(const Eigen::Vector3d& p) const;

  std::size_t triangles() const { return triangles_.size(); }
  const std::vector<Eigen::Vector3d>& vertices() const { return vertices_; }
  const std::vector<Triangle>& triangle_list() const { return triangles_; }
  const std::vector<Segment>& creases() const { return creases_; }
  double Area() const { return cumulative_area_.empty() ? 0.0 : cumulative_area_.back(); }
  // A point uniform by area from a uniform variate in [0, 1) choosing the triangle and two
  // placing it; its triangle's normal.
  std::pair<Eigen::Vector3d, Eigen::Vector3d> SampleAt(double pick, double r1, double r2) const;

 private:
  // The closest point of triangle t to p.
  Eigen::Vector3d ClosestOn(std::size_t t, const Eigen::Vector3d& p) const;
  std::size_t NearestTriangle(const Eigen::Vector3d& p) const;

  std::vector<Eigen::Vector3d> vertices_;
  std::vector<Triangle> triangles_;
  std::vector<Eigen::Vector3d> face_normals_;
  std::vector<double> cumulative_area_;
  std::vector<Segment> creases_;
  std::vector<Eigen::Vector3f> centroids_;
  double reach_ = 0.0;  // largest centroid-to-corner distance
  KdIndex index_;
};

// The true surface of a server/core/sample_scan shape of characteristic size `size` (before
// its `center` translation): the analytic sphere, torus and height field, and the stepped
// block as its polyhedron with its crease segments.
std::unique_ptr<TrueSurface> MakeSampleScanTruth(SampleShape shape, double size);

// The triangles of an ASCII PLY mesh (`element vertex` with x y z first, `element face` with
// a vertex index list; quads are split), e.g. the bunny's zipper reconstruction.
absl::StatusOr<std::unique_ptr<MeshSurface>> ReadPlyMesh(const std::string& path);

// ---------------------------------------------------------------------------------------------
// The family.

// Per-point labels (uint8 attribute "label"); 0-2 are those of server/core/sample_scan.h.
enum FamilyLabel : std::uint8_t {
  kFamilySurface = 0,
  kFamilyUniformOutlier = 1,    // uniform in the bounding box padded by 5 %
  kFamilyClusteredOutlier = 2,  // clumps anywhere in that box, at least 5 spacings off
  kFamilyHoveringOutlier = 3,   // clumps whose centre hovers 1.5-5 local spacings off
  kFamilySparseSurface = 4,     // surface points of a sparse region (keep them)
};
constexpr int kFamilyLabels = 5;
bool IsOutlierLabel(std::uint8_t label);
bool IsSurfaceLabel(std::uint8_t label);
std::string_view FamilyLabelName(std::uint8_t label);

enum class FamilyShape {
  kClosedSmooth,  // an ellipsoid or a torus, random radii
  kClosedBumpy,   // a star-shaped closed surface with bumps and dents of random curvature
  kCad,           // an extruded stepped profile: creases, a chamfer, thin fins
  kUrban,         // a tilted ground with buildings: walls, flat and gable roofs (z up)
  kTwoSheets,     // two wavy sheets 2-6 spacings apart
};
constexpr int kFamilyShapes = 5;
std::string_view FamilyShapeName(FamilyShape shape);

// Family seeds below this are the tuning range; the reporting range starts here.
constexpr std::uint64_t kTuningSeedLimit = 1000;
inline bool IsTuningSeed(std::uint64_t family_seed) { return family_seed < kTuningSeedLimit; }
// A family seed in the reporting range from std::random_device.
std::uint64_t FreshReportingSeed();

struct FamilyOptions {
  // Surface points of a member, drawn log-uniformly in [min_points, max_points].
  std::size_t min_points = 40000;
  std::size_t max_points = 60000;
  // Noise sigma / spacing, drawn log-uniformly in [min_noise, max_noise].
  double min_noise = 0.05;
  double max_noise = 1.0;
  // Density ratio, drawn log-uniformly in [1, max_density_ratio].
  double max_density_ratio = 10.0;
  // false: members without outliers and sparse regions (their geometry, noise and density
  // are drawn as with them, so a member's surface is the same either way).
  bool outliers = true;
};

// The parameters of one member.
struct FamilyMember {
  std::uint64_t family_seed = 0;
  int index = 0;
  std::uint64_t seed = 0;  // the member's own generator seed, from (family_seed, index)
  FamilyShape shape = FamilyShape::kClosedSmooth;
  std::size_t points = 0;  // surface points
  double scale = 1.0;      // world size of the shape (about its largest half extent)
  // Noise sigma as a multiple of the spacing: the local spacing where it follows the
  // spacing (a scanner whose sparse parts are far and noisy), else the mean spacing.
  double noise = 0.0;
  bool isotropic_noise = false;  // else along the true normal
  bool noise_follows_spacing = true;
  // Largest over smallest sampling density over the surface (sparse regions aside).
  double density_ratio = 1.0;
  // Outliers as fractions of `points`.
  double uniform_outliers = 0.0;
  double clustered_outliers = 0.0;
  double hovering_outliers = 0.0;
  int sparse_regions = 0;

  // One line: "member 7 (seed ...): cad, 51234 points, noise 0.31 (isotropic, local), ...".
  std::string Describe() const;
};

// Member `index` of the family `family_seed`.
FamilyMember DrawFamilyMember(std::uint64_t family_seed, int index,
                              const FamilyOptions& options = {});

struct FamilyCloud {
  FamilyMember member;
  std::string detail;  // the drawn geometry in words ("torus R 1 r 0.31", ...)
  // Surface points first (labels 0 and 4), then outliers; attribute "label". The set's origin
  // is a random world translation; positions, `clean` and `truth` are in its local frame.
  PointSet points;
  std::vector<std::uint8_t> labels;
  // Surface points: where each was sampled on the true surface, before the noise.
  std::vector<Eigen::Vector3d> clean;
  // Per point: the expected spacing at its place (outliers: at their anchor or nearest
  // surface point), and per surface point the relative sampling density in (0, 1].
  std::vector<double> local_spacing;
  std::vector<double> density;
  double spacing = 0.0;   // mean spacing sqrt(area / surface points)
  double diagonal = 0.0;  // of the surface points' bounding box (clean positions)
  double area = 0.0;
  std::unique_ptr<TrueSurface> truth;
  std::size_t surface_points() const { return clean.size(); }
};

absl::StatusOr<FamilyCloud> MakeFamilyCloud(const FamilyMember& member);

// The surface points (labels kFamilySurface and kFamilySparseSurface) of `cloud` as a new set
// with the same origin, in order (the first surface_points() of the cloud).
PointSet SurfacePointsOf(const FamilyCloud& cloud);

}  // namespace scanclean::bench

#endif  // SCANCLEAN_TESTS_BENCH_EVAL_FAMILY_H_
