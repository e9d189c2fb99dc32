#include "server/core/sample_scan.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
#include <memory>
#include <numbers>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/random.h"

namespace scanclean {
namespace {

constexpr double kPi = std::numbers::pi;

struct SurfaceSample {
  Eigen::Vector3d position;
  Eigen::Vector3d normal;  // unit, outward
};

// A surface that can be sampled uniformly by area.
class Surface {
 public:
  virtual ~Surface() = default;
  virtual SurfaceSample Sample(Rng& rng) const = 0;
  virtual double Area() const = 0;
  virtual Eigen::AlignedBox3d Bounds() const = 0;
};

class SphereSurface : public Surface {
 public:
  SphereSurface(const Eigen::Vector3d& center, double radius) : center_(center), radius_(radius) {}
  SurfaceSample Sample(Rng& rng) const override {
    const Eigen::Vector3d n = rng.UnitVector();
    return {center_ + radius_ * n, n};
  }
  double Area() const override { return 4.0 * kPi * radius_ * radius_; }
  Eigen::AlignedBox3d Bounds() const override {
    const Eigen::Vector3d r = Eigen::Vector3d::Constant(radius_);
    return Eigen::AlignedBox3d(center_ - r, center_ + r);
  }

 private:
  Eigen::Vector3d center_;
  double radius_;
};

class TorusSurface : public Surface {
 public:
  TorusSurface(double major, double minor) : major_(major), minor_(minor) {}
  SurfaceSample Sample(Rng& rng) const override {
    // The area element is proportional to (R + r cos(theta)); rejection on theta.
    double theta = 0.0;
    do {
      theta = rng.Uniform(0.0, 2.0 * kPi);
    } while (rng.Uniform() * (major_ + minor_) > major_ + minor_ * std::cos(theta));
    const double phi = rng.Uniform(0.0, 2.0 * kPi);
    const Eigen::Vector3d n(std::cos(theta) * std::cos(phi), std::cos(theta) * std::sin(phi),
                            std::sin(theta));
    const Eigen::Vector3d axis_point(major_ * std::cos(phi), major_ * std::sin(phi), 0.0);
    return {axis_point + minor_ * n, n};
  }
  double Area() const override { return 4.0 * kPi * kPi * major_ * minor_; }
  Eigen::AlignedBox3d Bounds() const override {
    const double xy = major_ + minor_;
    return Eigen::AlignedBox3d(Eigen::Vector3d(-xy, -xy, -minor_), Eigen::Vector3d(xy, xy, minor_));
  }

 private:
  double major_;
  double minor_;
};

// z = h(x, y) over [-s, s]^2: a wave pattern plus one Gaussian hill.
class HeightFieldSurface : public Surface {
 public:
  explicit HeightFieldSurface(double s) : s_(s) {
    // Area and z range by a fixed quadrature (deterministic).
    constexpr int kSteps = 256;
    const double d = 2.0 * s_ / kSteps;
    double area = 0.0;
    zmin_ = INFINITY;
    zmax_ = -INFINITY;
    for (int i = 0; i < kSteps; ++i) {
      for (int j = 0; j < kSteps; ++j) {
        const double x = -s_ + (i + 0.5) * d;
        const double y = -s_ + (j + 0.5) * d;
        area += std::sqrt(1.0 + Gradient(x, y).squaredNorm()) * d * d;
        zmin_ = std::min(zmin_, Height(x, y));
        zmax_ = std::max(zmax_, Height(x, y));
      }
    }
    area_ = area;
    const double pad = 0.02 * s_;
    zmin_ -= pad;
    zmax_ += pad;
  }

  SurfaceSample Sample(Rng& rng) const override {
    // Bound on |grad h|: wave terms <= 0.12 * hypot(3, 2), hill <= 0.2 * sqrt(2 / 0.15) / e^0.5.
    constexpr double kMaxSlope = 0.44 + 0.45;
    const double max_weight = std::sqrt(1.0 + kMaxSlope * kMaxSlope);
    for (;;) {
      const double x = rng.Uniform(-s_, s_);
      const double y = rng.Uniform(-s_, s_);
      const Eigen::Vector2d g = Gradient(x, y);
      if (rng.Uniform() * max_weight > std::sqrt(1.0 + g.squaredNorm())) continue;
      const Eigen::Vector3d n = Eigen::Vector3d(-g.x(), -g.y(), 1.0).normalized();
      return {Eigen::Vector3d(x, y, Height(x, y)), n};
    }
  }
  double Area() const override { return area_; }
  Eigen::AlignedBox3d Bounds() const override {
    return Eigen::AlignedBox3d(Eigen::Vector3d(-s_, -s_, zmin_), Eigen::Vector3d(s_, s_, zmax_));
  }

 private:
  double Height(double x, double y) const { return HeightFieldHeight(s_, x, y); }
  Eigen::Vector2d Gradient(double x, double y) const { return HeightFieldGradient(s_, x, y); }

  double s_;
  double area_ = 0.0;
  double zmin_ = 0.0;
  double zmax_ = 0.0;
};

// A closed polyhedron given as triangles with outward normals.
class TriangleSurface : public Surface {
 public:
  void AddTriangle(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
    const Eigen::Vector3d cross = (b - a).cross(c - a);
    const double area = 0.5 * cross.norm();
    if (area <= 0.0) return;
    triangles_.push_back({a, b, c, cross.normalized()});
    total_ += area;
    cumulative_.push_back(total_);
    bounds_.extend(a);
    bounds_.extend(b);
    bounds_.extend(c);
  }
  // A planar convex polygon, vertices counter-clockwise seen from outside.
  void AddConvexPolygon(const std::vector<Eigen::Vector3d>& v) {
    for (std::size_t i = 1; i + 1 < v.size(); ++i) AddTriangle(v[0], v[i], v[i + 1]);
  }

  SurfaceSample Sample(Rng& rng) const override {
    const double pick = rng.Uniform() * total_;
    const std::size_t i = std::min<std::size_t>(
        triangles_.size() - 1,
        std::upper_bound(cumulative_.begin(), cumulative_.end(), pick) - cumulative_.begin());
    const Triangle& t = triangles_[i];
    const double r1 = std::sqrt(rng.Uniform());
    const double r2 = rng.Uniform();
    const Eigen::Vector3d p = (1.0 - r1) * t.a + r1 * (1.0 - r2) * t.b + r1 * r2 * t.c;
    return {p, t.normal};
  }
  double Area() const override { return total_; }
  Eigen::AlignedBox3d Bounds() const override { return bounds_; }

 private:
  struct Triangle {
    Eigen::Vector3d a, b, c, normal;
  };
  std::vector<Triangle> triangles_;
  std::vector<double> cumulative_;
  double total_ = 0.0;
  Eigen::AlignedBox3d bounds_;
};

// A stepped block extruded along y: an L-shaped profile in xz with a chamfer on the upper
// left edge. Base on z = 0.
std::unique_ptr<Surface> MakeBlock(double s) {
  const double h1 = 0.8 * s;  // tall part
  const double h2 = 0.4 * s;  // step
  const double c = 0.2 * s;   // chamfer leg
  const double d = 0.6 * s;   // half depth along y
  // Profile, counter-clockwise in the xz plane seen from -y.
  const std::vector<Eigen::Vector2d> profile = {{-s, 0.0}, {s, 0.0},     {s, h2},     {0.0, h2},
                                                {0.0, h1}, {-s + c, h1}, {-s, h1 - c}};
  auto at = [](const Eigen::Vector2d& q, double y) { return Eigen::Vector3d(q.x(), y, q.y()); };
  auto surface = std::make_unique<TriangleSurface>();
  // Side faces: each profile edge swept from y = -d to y = +d.
  for (std::size_t i = 0; i < profile.size(); ++i) {
    const Eigen::Vector2d& p = profile[i];
    const Eigen::Vector2d& q = profile[(i + 1) % profile.size()];
    surface->AddConvexPolygon({at(p, -d), at(p, d), at(q, d), at(q, -d)});
  }
  // End caps: the profile splits into two convex pieces.
  const std::vector<Eigen::Vector2d> lower = {{-s, 0.0}, {s, 0.0}, {s, h2}, {-s, h2}};
  const std::vector<Eigen::Vector2d> upper = {
      {-s, h2}, {0.0, h2}, {0.0, h1}, {-s + c, h1}, {-s, h1 - c}};
  for (const auto* piece : {&lower, &upper}) {
    std::vector<Eigen::Vector3d> front;  // y = -d, outward normal -y: ccw seen from -y
    std::vector<Eigen::Vector3d> back;   // y = +d, reversed
    for (const auto& q : *piece) front.push_back(at(q, -d));
    for (auto it = piece->rbegin(); it != piece->rend(); ++it) back.push_back(at(*it, d));
    surface->AddConvexPolygon(front);
    surface->AddConvexPolygon(back);
  }
  return surface;
}

std::unique_ptr<Surface> MakeSurface(SampleShape shape, double size) {
  switch (shape) {
    case SampleShape::kSphere:
      return std::make_unique<SphereSurface>(Eigen::Vector3d::Zero(), size);
    case SampleShape::kTorus:
      return std::make_unique<TorusSurface>(size, 0.35 * size);
    case SampleShape::kHeightField:
      return std::make_unique<HeightFieldSurface>(size);
    case SampleShape::kBlock:
      return MakeBlock(size);
  }
  return nullptr;
}

// A smooth ramp from deep blue through teal and green to warm orange and cream, t in [0, 1].
Rgba Ramp(double t) {
  static constexpr std::array<std::array<double, 3>, 5> kStops = {
      {{40, 62, 140}, {32, 146, 160}, {120, 190, 90}, {236, 160, 60}, {250, 232, 200}}};
  t = std::clamp(t, 0.0, 1.0) * (kStops.size() - 1);
  const std::size_t i = std::min<std::size_t>(kStops.size() - 2, static_cast<std::size_t>(t));
  const double f = t - i;
  Rgba c;
  c.r =
      static_cast<std::uint8_t>(std::lround(kStops[i][0] + f * (kStops[i + 1][0] - kStops[i][0])));
  c.g =
      static_cast<std::uint8_t>(std::lround(kStops[i][1] + f * (kStops[i + 1][1] - kStops[i][1])));
  c.b =
      static_cast<std::uint8_t>(std::lround(kStops[i][2] + f * (kStops[i + 1][2] - kStops[i][2])));
  return c;
}

// Collects generated points, then fills a PointSet.
struct PointSink {
  std::vector<Eigen::Vector3d> positions;  // relative to the set origin
  std::vector<Eigen::Vector3d> normals;
  std::vector<Rgba> colors;
  std::vector<std::uint8_t> labels;

  void Add(const Eigen::Vector3d& p, const Eigen::Vector3d& n, Rgba c, std::uint8_t label) {
    positions.push_back(p);
    normals.push_back(n);
    colors.push_back(c);
    labels.push_back(label);
  }

  PointSet Build(const Eigen::Vector3d& origin, bool with_colors, bool with_normals) const {
    PointSet set(origin);
    set.Reserve(positions.size());
    if (with_colors) set.EnableColors();
    if (with_normals) set.EnableNormals();
    int label_index = -1;
    (void)set.AddAttribute({std::string(kSampleLabelAttribute), ScalarType::kUInt8}, &label_index);
    for (std::size_t i = 0; i < positions.size(); ++i) {
      const Slot slot = set.Add(positions[i].cast<float>());
      if (with_colors) set.mutable_colors()[slot] = colors[i];
      if (with_normals) set.mutable_normals()[slot] = normals[i].cast<float>();
      set.mutable_attribute(label_index)[slot] = labels[i];
    }
    return set;
  }
};

// Samples `count` points of `surface` (density gradient along x, holes, normal noise).
void SampleSurface(const Surface& surface, std::size_t count, double density_variation,
                   const std::vector<std::pair<Eigen::Vector3d, double>>& holes, double noise_sigma,
                   Rng& rng, const std::function<void(const SurfaceSample&)>& emit) {
  const Eigen::AlignedBox3d bounds = surface.Bounds();
  const double x0 = bounds.min().x();
  const double width = std::max(1e-12, bounds.max().x() - x0);
  const std::size_t max_attempts = 1000 + 400 * count;
  std::size_t made = 0;
  for (std::size_t attempt = 0; made < count && attempt < max_attempts; ++attempt) {
    SurfaceSample s = surface.Sample(rng);
    if (density_variation > 1.0) {
      const double t = std::clamp((s.position.x() - x0) / width, 0.0, 1.0);
      const double keep = 1.0 + t * (1.0 / density_variation - 1.0);
      if (rng.Uniform() >= keep) continue;
    }
    bool in_hole = false;
    for (const auto& [c, r] : holes) {
      if ((s.position - c).squaredNorm() < r * r) {
        in_hole = true;
        break;
      }
    }
    if (in_hole) continue;
    if (noise_sigma > 0.0) s.position += s.normal * (noise_sigma * rng.Gaussian());
    emit(s);
    ++made;
  }
}

}  // namespace

bool ParseSampleShape(std::string_view name, SampleShape* shape) {
  if (name == "sphere") {
    *shape = SampleShape::kSphere;
  } else if (name == "torus") {
    *shape = SampleShape::kTorus;
  } else if (name == "heightfield" || name == "height" || name == "terrain") {
    *shape = SampleShape::kHeightField;
  } else if (name == "block" || name == "part") {
    *shape = SampleShape::kBlock;
  } else {
    return false;
  }
  return true;
}

std::string_view SampleShapeName(SampleShape shape) {
  switch (shape) {
    case SampleShape::kSphere:
      return "sphere";
    case SampleShape::kTorus:
      return "torus";
    case SampleShape::kHeightField:
      return "heightfield";
    case SampleShape::kBlock:
      return "block";
  }
  return "unknown";
}

absl::Status Validate(const SampleScanOptions& o) {
  auto bad = [](std::string_view field, std::string_view bound) {
    return absl::InvalidArgumentError(
        absl::StrCat("sample scan: ", std::string(field), " must be ", std::string(bound)));
  };
  if (o.points > 100'000'000) return bad("points", "<= 100000000");
  // Positions are float32 relative to the origin: a size near float's range (3.4e38) would make
  // them infinite.
  if (!(o.size > 0.0 && o.size <= kMaxSampleSize)) return bad("size", "in (0, 1e9]");
  if (!(o.center.array().abs() <= kMaxSampleCenter).all()) {
    return bad("center", "finite, each |coordinate| <= 1e15");
  }
  if (!(o.noise >= 0.0 && o.noise <= 1.0)) return bad("noise", "in [0, 1]");
  if (!(o.density_variation >= 1.0 && o.density_variation <= 1000.0)) {
    return bad("density_variation", "in [1, 1000]");
  }
  if (!(o.uniform_outliers >= 0.0 && o.uniform_outliers <= 10.0)) {
    return bad("uniform_outliers", "in [0, 10]");
  }
  if (!(o.clustered_outliers >= 0.0 && o.clustered_outliers <= 10.0)) {
    return bad("clustered_outliers", "in [0, 10]");
  }
  if (o.cluster_min < 1 || o.cluster_max < o.cluster_min || o.cluster_max > 1'000'000) {
    return bad("cluster_min/cluster_max", "1 <= cluster_min <= cluster_max <= 1000000");
  }
  if (!(o.hover_min >= 0.0 && o.hover_max >= o.hover_min && o.hover_max <= 1e6)) {
    return bad("hover_min/hover_max", "0 <= hover_min <= hover_max");
  }
  if (!(o.cluster_spread >= 0.0 && o.cluster_spread <= 1e6)) return bad("cluster_spread", ">= 0");
  if (o.holes < 0 || o.holes > 10000) return bad("holes", "in [0, 10000]");
  if (!(o.hole_radius > 0.0 && o.hole_radius <= 10.0)) return bad("hole_radius", "in (0, 10]");
  return absl::OkStatus();
}

absl::StatusOr<PointSet> MakeSampleScan(const SampleScanOptions& options,
                                        SampleScanReport* report) {
  if (absl::Status s = Validate(options); !s.ok()) return s;
  Rng rng(options.seed);
  const std::unique_ptr<Surface> surface = MakeSurface(options.shape, options.size);
  const Eigen::AlignedBox3d bounds = surface->Bounds();
  const double diagonal = bounds.diagonal().norm();
  const double noise_sigma = options.noise * diagonal;
  const double spacing =
      std::sqrt(surface->Area() / static_cast<double>(std::max<std::size_t>(1, options.points)));

  std::vector<std::pair<Eigen::Vector3d, double>> holes;
  for (int i = 0; i < options.holes; ++i) {
    holes.push_back({surface->Sample(rng).position, options.hole_radius * options.size});
  }

  const double z0 = bounds.min().z();
  const double zspan = std::max(1e-12, bounds.max().z() - z0);
  auto color_of = [&](const Eigen::Vector3d& p) { return Ramp((p.z() - z0) / zspan); };

  PointSink sink;
  SampleSurface(*surface, options.points, options.density_variation, holes, noise_sigma, rng,
                [&](const SurfaceSample& s) {
                  sink.Add(s.position, s.normal, color_of(s.position), kLabelSurface);
                });
  SampleScanReport r;
  r.surface = sink.positions.size();
  r.spacing = spacing;
  r.noise_sigma = noise_sigma;

  const auto scattered = static_cast<std::size_t>(
      std::llround(options.uniform_outliers * static_cast<double>(options.points)));
  const Eigen::Vector3d pad = 0.05 * bounds.diagonal();
  const Eigen::Vector3d lo = bounds.min() - pad;
  const Eigen::Vector3d hi = bounds.max() + pad;
  for (std::size_t i = 0; i < scattered; ++i) {
    const double x = rng.Uniform(lo.x(), hi.x());
    const double y = rng.Uniform(lo.y(), hi.y());
    const double z = rng.Uniform(lo.z(), hi.z());
    const Eigen::Vector3d p(x, y, z);
    sink.Add(p, rng.UnitVector(), color_of(p), kLabelScatteredOutlier);
  }
  r.scattered_outliers = scattered;

  const auto clustered = static_cast<std::size_t>(
      std::llround(options.clustered_outliers * static_cast<double>(options.points)));
  std::size_t made = 0;
  while (made < clustered) {
    const std::size_t size = std::min<std::size_t>(
        clustered - made,
        static_cast<std::size_t>(rng.UniformInt(options.cluster_min, options.cluster_max)));
    const SurfaceSample anchor = surface->Sample(rng);
    const Eigen::Vector3d center =
        anchor.position +
        anchor.normal * (spacing * rng.Uniform(options.hover_min, options.hover_max));
    for (std::size_t i = 0; i < size; ++i) {
      const Eigen::Vector3d p = center + rng.Gaussian3() * (options.cluster_spread * spacing);
      sink.Add(p, anchor.normal, color_of(p), kLabelClusteredOutlier);
    }
    made += size;
    ++r.clusters;
  }
  r.clustered_outliers = made;
  if (report != nullptr) *report = r;
  // Positions are relative to the origin `center`.
  return sink.Build(options.center, options.colors, options.normals);
}

Brush DemoJunkBox() {
  Brush box;
  box.shape = BrushShape::kBox;
  box.center = Eigen::Vector3d(1.9, -1.9, 1.5);
  box.half_extents = Eigen::Vector3d(0.45, 0.45, 0.35);
  return box;
}

PointSet MakeDemoScan(std::uint64_t seed, SampleScanReport* report) {
  Rng rng(seed);
  constexpr double kGround = 2.5;    // half size of the ground plate
  constexpr double kNoise = 0.0015;  // depth noise sigma, world units
  const Eigen::Vector3d sphere_center(0.0, 0.0, 1.0);
  SphereSurface sphere(sphere_center, 1.0);
  TriangleSurface ground;
  ground.AddConvexPolygon({{-kGround, -kGround, 0.0},
                           {kGround, -kGround, 0.0},
                           {kGround, kGround, 0.0},
                           {-kGround, kGround, 0.0}});
  const double zmax = 2.1;
  auto ramp = [&](const Eigen::Vector3d& p) { return Ramp(p.z() / zmax); };

  PointSink sink;
  // The sphere, densest towards the scanner at -x.
  SampleSurface(sphere, 60000, 2.0, {}, kNoise, rng, [&](const SurfaceSample& s) {
    sink.Add(s.position, s.normal, ramp(s.position), kLabelSurface);
  });
  // The ground: a grey checkerboard, with the sphere's contact shadow cut out.
  SampleSurface(ground, 100000, 3.0, {{Eigen::Vector3d::Zero(), 0.45}}, kNoise, rng,
                [&](const SurfaceSample& s) {
                  const int cx = static_cast<int>(std::floor(s.position.x() / 0.5));
                  const int cy = static_cast<int>(std::floor(s.position.y() / 0.5));
                  const std::uint8_t g = ((cx + cy) & 1) != 0 ? 200 : 120;
                  sink.Add(s.position, s.normal, Rgba{g, g, static_cast<std::uint8_t>(g + 10), 255},
                           kLabelSurface);
                });
  SampleScanReport r;
  r.surface = sink.positions.size();
  r.spacing = 0.0158;
  r.noise_sigma = kNoise;

  // Scattered outliers over the scene volume.
  for (int i = 0; i < 800; ++i) {
    const double x = rng.Uniform(-kGround, kGround);
    const double y = rng.Uniform(-kGround, kGround);
    const double z = rng.Uniform(0.0, 2.4);
    const Eigen::Vector3d p(x, y, z);
    sink.Add(p, rng.UnitVector(), ramp(p), kLabelScatteredOutlier);
    ++r.scattered_outliers;
  }
  // Small clusters hovering 4-10 spacings above the sphere.
  for (int c = 0; c < 8; ++c) {
    const SurfaceSample anchor = sphere.Sample(rng);
    const Eigen::Vector3d center =
        anchor.position + anchor.normal * (0.0145 * rng.Uniform(4.0, 10.0));
    const int size = rng.UniformInt(8, 20);
    for (int i = 0; i < size; ++i) {
      const Eigen::Vector3d p = center + rng.Gaussian3() * 0.01;
      sink.Add(p, anchor.normal, ramp(p), kLabelClusteredOutlier);
      ++r.clustered_outliers;
    }
    ++r.clusters;
  }
  // The junk: a tilted plate of a scanner fixture with a spray of points around it, clipped
  // to 90 % of DemoJunkBox() so that the box holds all of it.
  const Brush box = DemoJunkBox();
  const Eigen::Matrix3d tilt = Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitX()).toRotationMatrix() *
                               Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const Eigen::Vector3d plate_normal = tilt * Eigen::Vector3d::UnitZ();
  int junk = 0;
  while (junk < 3000) {
    Eigen::Vector3d local;
    if (junk % 5 != 4) {
      local = tilt * Eigen::Vector3d(rng.Uniform(-0.25, 0.25), rng.Uniform(-0.15, 0.15),
                                     0.004 * rng.Gaussian());
    } else {
      local = rng.Gaussian3() * 0.08;
    }
    if ((local.cwiseAbs().array() > 0.9 * box.half_extents.array()).any()) continue;
    const Eigen::Vector3d p = box.center + local;
    sink.Add(p, plate_normal, Rgba{176, 120, 84, 255}, kLabelClusteredOutlier);
    ++junk;
    ++r.clustered_outliers;
  }
  ++r.clusters;
  if (report != nullptr) *report = r;
  return sink.Build(Eigen::Vector3d::Zero(), true, false);
}

double HeightFieldHeight(double size, double x, double y) {
  const double u = x / size;
  const double v = y / size;
  const double du = u - 0.3;
  const double dv = v + 0.2;
  return size * (0.12 * std::sin(3.0 * u) * std::cos(2.0 * v) +
                 0.2 * std::exp(-(du * du + dv * dv) / 0.15));
}

Eigen::Vector2d HeightFieldGradient(double size, double x, double y) {
  const double u = x / size;
  const double v = y / size;
  const double du = u - 0.3;
  const double dv = v + 0.2;
  const double hill = 0.2 * std::exp(-(du * du + dv * dv) / 0.15);
  // d/dx of s * f(x / s) is f'(u).
  const double gx = 0.36 * std::cos(3.0 * u) * std::cos(2.0 * v) - hill * 2.0 * du / 0.15;
  const double gy = -0.24 * std::sin(3.0 * u) * std::sin(2.0 * v) - hill * 2.0 * dv / 0.15;
  return {gx, gy};
}

}  // namespace scanclean
