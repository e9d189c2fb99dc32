#include "tests/bench/eval_family.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <numbers>
#include <random>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "server/core/mix.h"
#include "server/core/random.h"
#include "server/core/sample_scan.h"

namespace scanclean::bench {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kInf = std::numeric_limits<double>::infinity();

Eigen::Vector3d ClosestOnSegment(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                 const Eigen::Vector3d& b) {
  const Eigen::Vector3d ab = b - a;
  const double len2 = ab.squaredNorm();
  if (!(len2 > 0.0)) return a;
  const double t = std::clamp((p - a).dot(ab) / len2, 0.0, 1.0);
  return a + t * ab;
}

// The closest point of triangle abc to p (the Voronoi regions of its vertices, edges and
// face, as in Ericson's Real-Time Collision Detection §5.1.5; our own code).
Eigen::Vector3d ClosestOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                  const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) return a;
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0.0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) return a + (d1 / (d1 - d3)) * ab;
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0.0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) return a + (d2 / (d2 - d6)) * ac;
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
    return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  }
  const double denom = 1.0 / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

// A surface in its own frame: a sampler uniform by area and the truth.
struct Shape {
  // A point uniform by area and its unit normal (outward where closed).
  std::function<std::pair<Eigen::Vector3d, Eigen::Vector3d>(Rng&)> sample;
  double area = 0.0;
  Eigen::AlignedBox3d bounds;
  std::shared_ptr<TrueSurface> truth;
  std::string detail;
};

// A truth in the frame x = scale R y of its shape frame y.
class Transformed : public TrueSurface {
 public:
  Transformed(std::shared_ptr<TrueSurface> inner, const Eigen::Matrix3d& rotation, double scale)
      : inner_(std::move(inner)), rotation_(rotation), scale_(scale) {}
  Eigen::Vector3d Foot(const Eigen::Vector3d& p) const override { return Out(inner_->Foot(In(p))); }
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override {
    return rotation_ * inner_->Normal(In(q));
  }
  double CreaseDistance(const Eigen::Vector3d& q) const override {
    return scale_ * inner_->CreaseDistance(In(q));
  }
  bool HasCreases() const override { return inner_->HasCreases(); }
  double Distance(const Eigen::Vector3d& p) const override {
    return scale_ * inner_->Distance(In(p));
  }

 private:
  Eigen::Vector3d In(const Eigen::Vector3d& p) const { return rotation_.transpose() * p / scale_; }
  Eigen::Vector3d Out(const Eigen::Vector3d& y) const { return scale_ * (rotation_ * y); }

  std::shared_ptr<TrueSurface> inner_;
  Eigen::Matrix3d rotation_;
  double scale_;
};

// ---------------------------------------------------------------------------------------------
// Closed smooth: an ellipsoid or a torus.

Shape MakeEllipsoidShape(Rng& rng) {
  Eigen::Vector3d radii(1.0, rng.Uniform(0.5, 1.0), rng.Uniform(0.35, 1.0));
  Shape s;
  // Area: 4 pi E[|(bc u, ac v, ab w)|] over the unit sphere, by a fixed quadrature in z and phi.
  const double a = radii.x(), b = radii.y(), c = radii.z();
  double sum = 0.0;
  constexpr int kZ = 512, kPhi = 512;
  for (int i = 0; i < kZ; ++i) {
    const double z = -1.0 + (i + 0.5) * 2.0 / kZ;
    const double r = std::sqrt(1.0 - z * z);
    for (int j = 0; j < kPhi; ++j) {
      const double phi = (j + 0.5) * 2.0 * kPi / kPhi;
      const Eigen::Vector3d u(r * std::cos(phi), r * std::sin(phi), z);
      sum += Eigen::Vector3d(b * c * u.x(), a * c * u.y(), a * b * u.z()).norm();
    }
  }
  s.area = 4.0 * kPi * sum / (kZ * kPhi);
  const double max_factor = std::max({b * c, a * c, a * b});
  s.sample = [radii, max_factor](Rng& r) {
    for (;;) {
      const Eigen::Vector3d u = r.UnitVector();
      const Eigen::Vector3d f(radii.y() * radii.z() * u.x(), radii.x() * radii.z() * u.y(),
                              radii.x() * radii.y() * u.z());
      if (r.Uniform() * max_factor > f.norm()) continue;
      const Eigen::Vector3d p = u.cwiseProduct(radii);
      const Eigen::Vector3d n = p.cwiseQuotient(radii.cwiseProduct(radii)).normalized();
      return std::pair{p, n};
    }
  };
  s.bounds = Eigen::AlignedBox3d(-radii, radii);
  s.truth = std::make_shared<TrueEllipsoid>(radii);
  s.detail = absl::StrFormat("ellipsoid %.3f x %.3f x %.3f", a, b, c);
  return s;
}

Shape MakeTorusShape(Rng& rng) {
  const double major = 1.0;
  const double minor = rng.Uniform(0.2, 0.5);
  Shape s;
  s.area = 4.0 * kPi * kPi * major * minor;
  s.sample = [major, minor](Rng& r) {
    double theta = 0.0;
    do {
      theta = r.Uniform(0.0, 2.0 * kPi);
    } while (r.Uniform() * (major + minor) > major + minor * std::cos(theta));
    const double phi = r.Uniform(0.0, 2.0 * kPi);
    const Eigen::Vector3d n(std::cos(theta) * std::cos(phi), std::cos(theta) * std::sin(phi),
                            std::sin(theta));
    const Eigen::Vector3d axis(major * std::cos(phi), major * std::sin(phi), 0.0);
    return std::pair{Eigen::Vector3d(axis + minor * n), n};
  };
  const double xy = major + minor;
  s.bounds = Eigen::AlignedBox3d(Eigen::Vector3d(-xy, -xy, -minor), Eigen::Vector3d(xy, xy, minor));
  s.truth = std::make_shared<TrueTorus>(major, minor);
  s.detail = absl::StrFormat("torus R 1 r %.3f", minor);
  return s;
}

// A mesh's sampler, bounds and truth.
Shape FromMesh(std::shared_ptr<MeshSurface> mesh, std::string detail) {
  Shape s;
  s.area = mesh->Area();
  for (const Eigen::Vector3d& v : mesh->vertices()) s.bounds.extend(v);
  const MeshSurface* m = mesh.get();
  s.sample = [m](Rng& r) {
    const double pick = r.Uniform();
    const double r1 = r.Uniform();
    const double r2 = r.Uniform();
    return m->SampleAt(pick, r1, r2);
  };
  s.truth = std::move(mesh);
  s.detail = std::move(detail);
  return s;
}

// ---------------------------------------------------------------------------------------------
// Closed bumpy: r(u) = 1 + sum_j a_j exp(-(1 - u . c_j) / w_j^2) over the unit directions u, as
// a cube-sphere mesh with edges about half a spacing (the mesh is the true surface: its
// facets turn by about a hundredth of a radian from one to the next).

Shape MakeBumpyShape(Rng& rng, std::size_t points) {
  struct Bump {
    Eigen::Vector3d centre;
    double width, amplitude;
  };
  const double spacing = std::sqrt(4.0 * kPi / static_cast<double>(points));
  const int count = rng.UniformInt(6, 16);
  std::vector<Bump> bumps;
  double smallest_radius = kInf;
  for (int j = 0; j < count; ++j) {
    Bump b;
    b.centre = rng.UnitVector();
    b.width = rng.Uniform(0.12, 0.35);
    // The bump top's curvature is about 1 + a / w^2 (in 1 / radius): from a radius of
    // curvature drawn log-uniformly in 6-80 spacings.
    const double radius_spacings = rng.LogUniform(6.0, 80.0);
    const double kappa = 1.0 / (radius_spacings * spacing);
    const double sign = rng.Uniform() < 0.65 ? 1.0 : -1.0;
    b.amplitude = sign * std::min(0.3, std::max(0.0, kappa - 1.0) * b.width * b.width);
    smallest_radius = std::min(smallest_radius, radius_spacings);
    bumps.push_back(b);
  }
  auto radius = [bumps](const Eigen::Vector3d& u) {
    double r = 1.0;
    for (const Bump& b : bumps) {
      r += b.amplitude * std::exp(-(1.0 - u.dot(b.centre)) / (b.width * b.width));
    }
    return std::max(r, 0.4);
  };
  // Cube sphere, each face an n x n grid, tangent-warped so that the cells are about equal.
  const int n = std::max(16, static_cast<int>(std::ceil(kPi / (2.0 * 0.5 * spacing))));
  std::vector<Eigen::Vector3d> vertices;
  std::vector<MeshSurface::Triangle> triangles;
  for (int face = 0; face < 6; ++face) {
    const int axis = face / 2;
    const double side = face % 2 == 0 ? 1.0 : -1.0;
    const std::uint32_t first = static_cast<std::uint32_t>(vertices.size());
    for (int i = 0; i <= n; ++i) {
      for (int j = 0; j <= n; ++j) {
        const double s = std::tan(kPi / 4.0 * (-1.0 + 2.0 * i / n));
        const double t = std::tan(kPi / 4.0 * (-1.0 + 2.0 * j / n));
        Eigen::Vector3d c;
        c[axis] = side;
        c[(axis + 1) % 3] = s;
        c[(axis + 2) % 3] = t;
        const Eigen::Vector3d u = c.normalized();
        vertices.push_back(radius(u) * u);
      }
    }
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        const std::uint32_t v00 = first + static_cast<std::uint32_t>(i * (n + 1) + j);
        const std::uint32_t v10 = v00 + static_cast<std::uint32_t>(n + 1);
        const std::uint32_t v01 = v00 + 1;
        const std::uint32_t v11 = v10 + 1;
        triangles.push_back({v00, v10, v11});
        triangles.push_back({v00, v11, v01});
      }
    }
  }
  auto mesh = std::make_shared<MeshSurface>(std::move(vertices), std::move(triangles));
  return FromMesh(mesh, absl::StrFormat("bumpy, %d bumps and dents, sharpest radius of curvature "
                                        "%.0f spacings, mesh %zu triangles",
                                        count, smallest_radius, mesh->triangles()));
}

// ---------------------------------------------------------------------------------------------
// CAD: a stepped profile in xz (base on z = 0, x in [-1, 1]) with a chamfer and thin fins,
// extruded along y. The caps are triangulated by ear clipping.

// Ear clipping of a simple counter-clockwise polygon.
std::vector<std::array<int, 3>> EarClip(const std::vector<Eigen::Vector2d>& polygon) {
  std::vector<int> left(polygon.size());
  for (std::size_t i = 0; i < polygon.size(); ++i) left[i] = static_cast<int>(i);
  auto cross = [](const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c) {
    return (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
  };
  std::vector<std::array<int, 3>> out;
  while (left.size() > 3) {
    bool clipped = false;
    const std::size_t m = left.size();
    for (std::size_t k = 0; k < m; ++k) {
      const int ia = left[(k + m - 1) % m], ib = left[k], ic = left[(k + 1) % m];
      const Eigen::Vector2d &a = polygon[ia], &b = polygon[ib], &c = polygon[ic];
      if (cross(a, b, c) <= 1e-14) continue;  // reflex or degenerate
      bool empty = true;
      for (int other : left) {
        if (other == ia || other == ib || other == ic) continue;
        const Eigen::Vector2d& p = polygon[other];
        // Strictly inside (a vertex on the ear's border, as on a straight run of the profile,
        // does not block it).
        if (cross(a, b, p) > 1e-14 && cross(b, c, p) > 1e-14 && cross(c, a, p) > 1e-14) {
          empty = false;
          break;
        }
      }
      if (!empty) continue;
      out.push_back({ia, ib, ic});
      left.erase(left.begin() + static_cast<std::ptrdiff_t>(k));
      clipped = true;
      break;
    }
    if (!clipped) break;  // not simple: give up on the rest
  }
  if (left.size() == 3) out.push_back({left[0], left[1], left[2]});
  return out;
}

// The profile, counter-clockwise in (x, z): from (-1, 0) along the base to (1, 0), up the
// right side, leftwards over the top levels and fins, the chamfer, down the left side.
struct Profile {
  std::vector<Eigen::Vector2d> vertices;
  int fins = 0;
  double thinnest_fin = 0.0;  // shape units
};

Profile MakeProfile(Rng& rng, double spacing, std::vector<double>* draws) {
  // The draws are recorded on the first call and replayed on the second (the fin thickness
  // depends on the spacing, which depends on the area of the first profile).
  std::size_t at = 0;
  auto draw = [&](double lo, double hi) {
    if (at == draws->size()) draws->push_back(rng.Uniform());
    return lo + (hi - lo) * (*draws)[at++];
  };
  Profile profile;
  const int levels = static_cast<int>(draw(1.0, 3.999));
  std::vector<double> breaks = {-1.0};
  for (int i = 1; i < levels; ++i) breaks.push_back(-1.0 + 2.0 * i / levels + draw(-0.15, 0.15));
  breaks.push_back(1.0);
  std::vector<double> heights;
  for (int i = 0; i < levels; ++i) heights.push_back(draw(0.3, 0.9));
  const double chamfer = std::min(draw(0.06, 0.2), heights[0] - 0.1);
  // Fins: on some levels, a tall narrow rectangle.
  struct Fin {
    double x, thickness, height;
  };
  std::vector<std::vector<Fin>> fins(levels);
  const int fin_count = static_cast<int>(draw(1.0, 2.999));
  for (int f = 0; f < fin_count; ++f) {
    const int level = std::min(levels - 1, static_cast<int>(draw(0.0, levels)));
    const double lo = breaks[level] + (level == 0 ? chamfer : 0.0) + 0.12;
    const double hi = breaks[level + 1] - 0.12;
    const double t = draw(1.5, 4.0) * spacing;
    const double x = draw(lo, std::max(lo, hi - t));
    const double height = draw(0.15, 0.4);
    if (hi - lo < t + 0.05) continue;
    bool clear = true;
    for (const Fin& other : fins[level]) clear = clear && std::abs(other.x - x) > t + 0.1;
    if (!clear) continue;
    fins[level].push_back({x, t, height});
    profile.thinnest_fin = profile.fins == 0 ? t : std::min(profile.thinnest_fin, t);
    ++profile.fins;
  }
  std::vector<Eigen::Vector2d>& v = profile.vertices;
  v.push_back({-1.0, 0.0});
  v.push_back({1.0, 0.0});
  // The top from right to left.
  for (int level = levels - 1; level >= 0; --level) {
    const double h = heights[level];
    v.push_back({breaks[level + 1], h});
    std::vector<Fin> here = fins[level];
    std::sort(here.begin(), here.end(), [](const Fin& a, const Fin& b) { return a.x > b.x; });
    for (const Fin& f : here) {
      v.push_back({f.x + f.thickness, h});
      v.push_back({f.x + f.thickness, h + f.height});
      v.push_back({f.x, h + f.height});
      v.push_back({f.x, h});
    }
    if (level == 0) {
      v.push_back({-1.0 + chamfer, h});
      v.push_back({-1.0, h - chamfer});
    } else {
      v.push_back({breaks[level], h});
    }
  }
  // Drop repeated vertices (a step of zero height cannot occur, but be safe).
  std::vector<Eigen::Vector2d> unique;
  for (const Eigen::Vector2d& p : v) {
    if (unique.empty() || (p - unique.back()).norm() > 1e-12) unique.push_back(p);
  }
  v = unique;
  return profile;
}

// The extruded profile, or null when the caps' triangulation does not cover the profile.
std::shared_ptr<MeshSurface> ExtrudeProfile(const Profile& profile, double depth, double max_edge) {
  const std::vector<Eigen::Vector2d>& p = profile.vertices;
  double shoelace = 0.0, clipped = 0.0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    const Eigen::Vector2d& a = p[i];
    const Eigen::Vector2d& b = p[(i + 1) % p.size()];
    shoelace += 0.5 * (a.x() * b.y() - b.x() * a.y());
  }
  const std::vector<std::array<int, 3>> cap = EarClip(p);
  for (const auto& [a, b, c] : cap) {
    clipped +=
        0.5 * ((p[b] - p[a]).x() * (p[c] - p[a]).y() - (p[b] - p[a]).y() * (p[c] - p[a]).x());
  }
  if (!(std::abs(clipped - shoelace) <= 1e-9 * std::abs(shoelace))) return nullptr;
  const std::size_t m = p.size();
  std::vector<Eigen::Vector3d> vertices;
  std::vector<MeshSurface::Triangle> triangles;
  std::vector<MeshSurface::Segment> creases;
  auto at = [](const Eigen::Vector2d& q, double y) { return Eigen::Vector3d(q.x(), y, q.y()); };
  // Vertices: front ring (y = -depth) then back ring (y = +depth).
  for (const Eigen::Vector2d& q : p) vertices.push_back(at(q, -depth));
  for (const Eigen::Vector2d& q : p) vertices.push_back(at(q, depth));
  auto front = [](std::size_t i) { return static_cast<std::uint32_t>(i); };
  auto back = [m](std::size_t i) { return static_cast<std::uint32_t>(m + i); };
  for (std::size_t i = 0; i < m; ++i) {
    const std::size_t j = (i + 1) % m;
    // Side quad (i front, i back, j back, j front): outward for a ccw profile seen from -y.
    triangles.push_back({front(i), back(i), back(j)});
    triangles.push_back({front(i), back(j), front(j)});
    creases.push_back({vertices[front(i)], vertices[back(i)]});
    creases.push_back({vertices[front(i)], vertices[front(j)]});
    creases.push_back({vertices[back(i)], vertices[back(j)]});
  }
  for (const auto& [a, b, c] : cap) {
    // Front cap faces -y: ccw seen from -y is the profile's order.
    triangles.push_back({front(a), front(b), front(c)});
    triangles.push_back({back(a), back(c), back(b)});
  }
  return std::make_shared<MeshSurface>(std::move(vertices), std::move(triangles),
                                       std::move(creases), max_edge);
}

absl::StatusOr<Shape> MakeCadShape(Rng& rng, std::size_t points) {
  const double depth = rng.Uniform(0.3, 0.8);
  std::vector<double> draws;
  double spacing = 0.02;
  Profile profile;
  std::shared_ptr<MeshSurface> mesh;
  for (int pass = 0; pass < 2; ++pass) {
    profile = MakeProfile(rng, spacing, &draws);
    mesh = ExtrudeProfile(profile, depth, 0.0);
    if (mesh == nullptr) return absl::InternalError("cad member: the caps' triangulation failed");
    spacing = std::sqrt(mesh->Area() / static_cast<double>(points));
  }
  mesh = ExtrudeProfile(profile, depth, 2.0 * spacing);
  if (mesh == nullptr) return absl::InternalError("cad member: the caps' triangulation failed");
  return FromMesh(mesh, absl::StrFormat("cad, profile of %zu corners, depth %.2f, %d fins of "
                                        "thickness %.1f spacings or more",
                                        profile.vertices.size(), 2 * depth, profile.fins,
                                        profile.fins > 0 ? profile.thinnest_fin / spacing : 0.0));
}

// ---------------------------------------------------------------------------------------------
// Urban: a tilted ground square [-1, 1]^2 with buildings (walls, flat or gable roofs).

Shape MakeUrbanShape(Rng& rng, std::size_t points) {
  const double tilt_x = rng.Uniform(-0.05, 0.05), tilt_y = rng.Uniform(-0.05, 0.05);
  auto ground = [=](double x, double y) { return tilt_x * x + tilt_y * y; };
  struct Building {
    double x0, x1, y0, y1, eave, ridge;  // ridge < eave: flat roof
  };
  std::vector<Building> buildings;
  const int wanted = rng.UniformInt(3, 8);
  for (int attempt = 0; attempt < 400 && static_cast<int>(buildings.size()) < wanted; ++attempt) {
    const double wx = rng.Uniform(0.15, 0.45), wy = rng.Uniform(0.15, 0.45);
    const double cx = rng.Uniform(-0.95 + wx / 2, 0.95 - wx / 2);
    const double cy = rng.Uniform(-0.95 + wy / 2, 0.95 - wy / 2);
    Building b{cx - wx / 2, cx + wx / 2, cy - wy / 2, cy + wy / 2, 0.0, -1.0};
    bool clear = true;
    for (const Building& o : buildings) {
      clear = clear && (b.x1 + 0.06 < o.x0 || o.x1 + 0.06 < b.x0 || b.y1 + 0.06 < o.y0 ||
                        o.y1 + 0.06 < b.y0);
    }
    if (!clear) continue;
    b.eave = ground(cx, cy) + rng.Uniform(0.08, 0.35);
    if (rng.Uniform() < 0.5) b.ridge = b.eave + rng.Uniform(0.3, 0.8) * 0.5 * std::min(wx, wy);
    buildings.push_back(b);
  }
  std::vector<Eigen::Vector3d> vertices;
  std::vector<MeshSurface::Triangle> triangles;
  std::vector<MeshSurface::Segment> creases;
  // A convex planar polygon as a fan, oriented so that its normal points along `outward`.
  auto polygon = [&](const std::vector<Eigen::Vector3d>& v, const Eigen::Vector3d& outward,
                     bool crease_edges) {
    const std::uint32_t first = static_cast<std::uint32_t>(vertices.size());
    for (const Eigen::Vector3d& q : v) vertices.push_back(q);
    for (std::size_t i = 1; i + 1 < v.size(); ++i) {
      const Eigen::Vector3d n = (v[i] - v[0]).cross(v[i + 1] - v[0]);
      const std::uint32_t a = first, b = first + static_cast<std::uint32_t>(i),
                          c = first + static_cast<std::uint32_t>(i + 1);
      if (n.dot(outward) >= 0.0) {
        triangles.push_back({a, b, c});
      } else {
        triangles.push_back({a, c, b});
      }
    }
    if (crease_edges) {
      for (std::size_t i = 0; i < v.size(); ++i) creases.push_back({v[i], v[(i + 1) % v.size()]});
    }
  };
  // The ground outside the footprints: the cells of the grid of every footprint coordinate.
  std::vector<double> xs = {-1.0, 1.0}, ys = {-1.0, 1.0};
  for (const Building& b : buildings) {
    xs.push_back(b.x0);
    xs.push_back(b.x1);
    ys.push_back(b.y0);
    ys.push_back(b.y1);
  }
  std::sort(xs.begin(), xs.end());
  std::sort(ys.begin(), ys.end());
  for (std::size_t i = 0; i + 1 < xs.size(); ++i) {
    for (std::size_t j = 0; j + 1 < ys.size(); ++j) {
      const double cx = 0.5 * (xs[i] + xs[i + 1]), cy = 0.5 * (ys[j] + ys[j + 1]);
      bool inside = false;
      for (const Building& b : buildings) {
        inside = inside || (cx > b.x0 && cx < b.x1 && cy > b.y0 && cy < b.y1);
      }
      if (inside || xs[i + 1] - xs[i] <= 0.0 || ys[j + 1] - ys[j] <= 0.0) continue;
      auto g = [&](double x, double y) { return Eigen::Vector3d(x, y, ground(x, y)); };
      polygon({g(xs[i], ys[j]), g(xs[i + 1], ys[j]), g(xs[i + 1], ys[j + 1]), g(xs[i], ys[j + 1])},
              Eigen::Vector3d::UnitZ(), false);
    }
  }
  int gables = 0;
  for (const Building& b : buildings) {
    const Eigen::Vector3d centre(0.5 * (b.x0 + b.x1), 0.5 * (b.y0 + b.y1),
                                 0.5 * (ground(0.5 * (b.x0 + b.x1), 0.5 * (b.y0 + b.y1)) + b.eave));
    auto out_of = [&](const std::vector<Eigen::Vector3d>& v) {
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      for (const Eigen::Vector3d& q : v) mean += q;
      return Eigen::Vector3d(mean / static_cast<double>(v.size()) - centre);
    };
    const bool gable = b.ridge > b.eave;
    const bool ridge_along_x = (b.x1 - b.x0) >= (b.y1 - b.y0);
    const double xm = 0.5 * (b.x0 + b.x1), ym = 0.5 * (b.y0 + b.y1);
    auto base = [&](double x, double y) { return Eigen::Vector3d(x, y, ground(x, y)); };
    auto top = [&](double x, double y) { return Eigen::Vector3d(x, y, b.eave); };
    const std::array<std::pair<double, double>, 4> corners = {
        std::pair{b.x0, b.y0}, {b.x1, b.y0}, {b.x1, b.y1}, {b.x0, b.y1}};
    for (int k = 0; k < 4; ++k) {
      const auto [xa, ya] = corners[k];
      const auto [xb, yb] = corners[(k + 1) % 4];
      std::vector<Eigen::Vector3d> wall = {base(xa, ya), base(xb, yb), top(xb, yb), top(xa, ya)};
      // A gable end: the wall across the ridge gets the triangle up to the ridge.
      const bool across = ridge_along_x ? xa == xb : ya == yb;
      if (gable && across) {
        wall.insert(wall.begin() + 3, ridge_along_x ? Eigen::Vector3d(xa, ym, b.ridge)
                                                    : Eigen::Vector3d(xm, ya, b.ridge));
      }
      polygon(wall, out_of(wall), true);
    }
    if (!gable) {
      std::vector<Eigen::Vector3d> roof = {top(b.x0, b.y0), top(b.x1, b.y0), top(b.x1, b.y1),
                                           top(b.x0, b.y1)};
      polygon(roof, Eigen::Vector3d::UnitZ(), true);
      continue;
    }
    ++gables;
    std::vector<Eigen::Vector3d> side_a, side_b;
    if (ridge_along_x) {
      side_a = {top(b.x0, b.y0), top(b.x1, b.y0), {b.x1, ym, b.ridge}, {b.x0, ym, b.ridge}};
      side_b = {{b.x0, ym, b.ridge}, {b.x1, ym, b.ridge}, top(b.x1, b.y1), top(b.x0, b.y1)};
    } else {
      side_a = {top(b.x0, b.y0), {xm, b.y0, b.ridge}, {xm, b.y1, b.ridge}, top(b.x0, b.y1)};
      side_b = {{xm, b.y0, b.ridge}, top(b.x1, b.y0), top(b.x1, b.y1), {xm, b.y1, b.ridge}};
    }
    polygon(side_a, out_of(side_a), true);
    polygon(side_b, out_of(side_b), true);
  }
  // Spacing for the split of long triangles.
  double area = 0.0;
  for (const auto& [a, b, c] : triangles) {
    area += 0.5 * (vertices[b] - vertices[a]).cross(vertices[c] - vertices[a]).norm();
  }
  const double spacing = std::sqrt(area / static_cast<double>(points));
  auto mesh = std::make_shared<MeshSurface>(std::move(vertices), std::move(triangles),
                                            std::move(creases), 2.0 * spacing);
  return FromMesh(mesh, absl::StrFormat("urban, %zu buildings (%d gable roofs), ground tilt "
                                        "%.1f / %.1f %%",
                                        buildings.size(), gables, 100 * tilt_x, 100 * tilt_y));
}

// ---------------------------------------------------------------------------------------------
// Two sheets: z = f(x, y) and z = f(x, y) + g(x, y) over [-1, 1]^2, g = 2-6 spacings.

class WaveField : public TrueHeightField::Field {
 public:
  struct Wave {
    Eigen::Vector2d k;
    double amplitude, phase;
  };
  WaveField(std::vector<Wave> waves, double offset, double sign)
      : waves_(std::move(waves)), offset_(offset), sign_(sign) {}
  double Height(double x, double y) const override {
    double z = offset_;
    for (const Wave& w : waves_)
      z += w.amplitude * std::sin(w.k.dot(Eigen::Vector2d(x, y)) + w.phase);
    return z;
  }
  Eigen::Vector2d Gradient(double x, double y) const override {
    Eigen::Vector2d g = Eigen::Vector2d::Zero();
    for (const Wave& w : waves_) {
      g += w.amplitude * std::cos(w.k.dot(Eigen::Vector2d(x, y)) + w.phase) * w.k;
    }
    return g;
  }
  double sign() const { return sign_; }

 private:
  std::vector<Wave> waves_;
  double offset_;
  double sign_;  // +1: the normal points up (+z), -1: down
};

// A TrueHeightField whose normal points down where the field says so.
class OrientedSheet : public TrueHeightField {
 public:
  OrientedSheet(std::shared_ptr<const WaveField> field, double half)
      : TrueHeightField(field, half), sign_(field->sign()) {}
  Eigen::Vector3d Normal(const Eigen::Vector3d& q) const override {
    return sign_ * TrueHeightField::Normal(q);
  }

 private:
  double sign_;
};

Shape MakeTwoSheetsShape(Rng& rng, std::size_t points) {
  std::vector<WaveField::Wave> waves;
  const int count = rng.UniformInt(2, 4);
  for (int i = 0; i < count; ++i) {
    const double lambda = rng.Uniform(0.6, 2.0);
    const double angle = rng.Uniform(0.0, 2.0 * kPi);
    // Amplitudes that keep the radius of curvature (~1 / (a k^2)) above ~lambda.
    const double k = 2.0 * kPi / lambda;
    waves.push_back({k * Eigen::Vector2d(std::cos(angle), std::sin(angle)),
                     rng.Uniform(0.2, 0.6) / (k * k) * 2.0 / count, rng.Uniform(0.0, 2.0 * kPi)});
  }
  // The spacing on two sheets of about 8 units^2 together.
  const double spacing = std::sqrt(8.0 / static_cast<double>(points));
  const double gap_spacings = rng.Uniform(2.0, 6.0);
  const double gap = gap_spacings * spacing;
  std::vector<WaveField::Wave> upper_waves = waves;
  {
    const double lambda = rng.Uniform(0.8, 2.0);
    const double angle = rng.Uniform(0.0, 2.0 * kPi);
    const double k = 2.0 * kPi / lambda;
    upper_waves.push_back({k * Eigen::Vector2d(std::cos(angle), std::sin(angle)), 0.25 * gap,
                           rng.Uniform(0.0, 2.0 * kPi)});
  }
  auto lower = std::make_shared<const WaveField>(waves, 0.0, -1.0);
  auto upper = std::make_shared<const WaveField>(upper_waves, gap, 1.0);
  // Areas and z range by a fixed quadrature.
  constexpr int kSteps = 400;
  double area[2] = {0.0, 0.0};
  double zmin = kInf, zmax = -kInf, max_weight = 1.0;
  const WaveField* fields[2] = {lower.get(), upper.get()};
  for (int s = 0; s < 2; ++s) {
    for (int i = 0; i < kSteps; ++i) {
      for (int j = 0; j < kSteps; ++j) {
        const double x = -1.0 + (i + 0.5) * 2.0 / kSteps, y = -1.0 + (j + 0.5) * 2.0 / kSteps;
        const double w = std::sqrt(1.0 + fields[s]->Gradient(x, y).squaredNorm());
        area[s] += w * 4.0 / (kSteps * kSteps);
        max_weight = std::max(max_weight, w);
        zmin = std::min(zmin, fields[s]->Height(x, y));
        zmax = std::max(zmax, fields[s]->Height(x, y));
      }
    }
  }
  max_weight *= 1.05;
  Shape shape;
  shape.area = area[0] + area[1];
  const double share_lower = area[0] / shape.area;
  shape.sample = [lower, upper, share_lower, max_weight](Rng& r) {
    const WaveField& f = r.Uniform() < share_lower ? *lower : *upper;
    for (;;) {
      const double x = r.Uniform(-1.0, 1.0), y = r.Uniform(-1.0, 1.0);
      const Eigen::Vector2d g = f.Gradient(x, y);
      if (r.Uniform() * max_weight > std::sqrt(1.0 + g.squaredNorm())) continue;
      const Eigen::Vector3d n = f.sign() * Eigen::Vector3d(-g.x(), -g.y(), 1.0).normalized();
      return std::pair{Eigen::Vector3d(x, y, f.Height(x, y)), n};
    }
  };
  shape.bounds = Eigen::AlignedBox3d(Eigen::Vector3d(-1, -1, zmin), Eigen::Vector3d(1, 1, zmax));
  std::vector<std::unique_ptr<TrueSurface>> parts;
  parts.push_back(std::make_unique<OrientedSheet>(lower, 1.0));
  parts.push_back(std::make_unique<OrientedSheet>(upper, 1.0));
  shape.truth = std::make_shared<TrueUnion>(std::move(parts));
  shape.detail = absl::StrFormat("two sheets %.1f spacings apart, %d waves", gap_spacings, count);
  return shape;
}

// ---------------------------------------------------------------------------------------------
// The density field: keep(p) = ratio^-t(p), t(p) in [0, 1] the rescaled sum of a few plane
// waves in random directions (wavelengths 0.8-2.5 shape units), times the sparse regions.

struct DensityField {
  struct Wave {
    Eigen::Vector3d k;
    double phase;
  };
  std::vector<Wave> waves;
  double lo = 0.0, hi = 1.0;  // range of the raw sum over the surface
  double ratio = 1.0;
  struct Sparse {
    Eigen::Vector3d centre;
    double radius, factor;
  };
  std::vector<Sparse> sparse;

  double Raw(const Eigen::Vector3d& p) const {
    double s = 0.0;
    for (const Wave& w : waves) s += std::cos(w.k.dot(p) + w.phase);
    return s;
  }
  // The field's share in [0, 1] (1 = densest), before the sparse regions.
  double Smooth(const Eigen::Vector3d& p) const {
    if (ratio <= 1.0 || hi <= lo) return 1.0;
    const double t = std::clamp((hi - Raw(p)) / (hi - lo), 0.0, 1.0);
    return std::pow(ratio, -t);
  }
  // The sparse region p lies in, or -1.
  int SparseAt(const Eigen::Vector3d& p) const {
    for (std::size_t i = 0; i < sparse.size(); ++i) {
      if ((p - sparse[i].centre).norm() < sparse[i].radius) return static_cast<int>(i);
    }
    return -1;
  }
  double Keep(const Eigen::Vector3d& p) const {
    const int s = SparseAt(p);
    return Smooth(p) * (s >= 0 ? sparse[s].factor : 1.0);
  }
};

}  // namespace

// ---------------------------------------------------------------------------------------------
// True surfaces.

Eigen::Vector3d TrueSphere::Foot(const Eigen::Vector3d& p) const {
  const double n = p.norm();
  return n > 0 ? Eigen::Vector3d(p * (radius_ / n)) : Eigen::Vector3d(radius_, 0, 0);
}

Eigen::Vector3d TrueEllipsoid::Foot(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d e2 = radii_.cwiseProduct(radii_);
  auto f = [&](double t) {
    double s = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double v = radii_[i] * p[i] / (e2[i] + t);
      s += v * v;
    }
    return s - 1.0;
  };
  // f decreases on t > -min e^2 (from +inf where p has a component along the shortest axis).
  double lo = -e2.minCoeff();
  double hi = radii_.maxCoeff() * p.norm() + 1e-300;
  if (f(hi) > 0.0) hi = 2.0 * hi + 1.0;
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    if (mid <= lo || mid >= hi) break;
    (f(mid) > 0.0 ? lo : hi) = mid;
  }
  const double t = 0.5 * (lo + hi);
  Eigen::Vector3d q;
  for (int i = 0; i < 3; ++i) q[i] = e2[i] * p[i] / (e2[i] + t);
  return q;
}

Eigen::Vector3d TrueEllipsoid::Normal(const Eigen::Vector3d& q) const {
  return q.cwiseQuotient(radii_.cwiseProduct(radii_)).normalized();
}

Eigen::Vector3d TrueTorus::Foot(const Eigen::Vector3d& p) const {
  Eigen::Vector2d xy(p.x(), p.y());
  const double rho = xy.norm();
  const Eigen::Vector2d dir = rho > 0 ? Eigen::Vector2d(xy / rho) : Eigen::Vector2d(1, 0);
  const Eigen::Vector3d centre(major_ * dir.x(), major_ * dir.y(), 0.0);
  const Eigen::Vector3d d = p - centre;
  const double len = d.norm();
  const Eigen::Vector3d u =
      len > 0 ? Eigen::Vector3d(d / len) : Eigen::Vector3d(dir.x(), dir.y(), 0.0);
  return centre + minor_ * u;
}

Eigen::Vector3d TrueTorus::Normal(const Eigen::Vector3d& q) const {
  Eigen::Vector2d xy(q.x(), q.y());
  const double rho = xy.norm();
  const Eigen::Vector2d dir = rho > 0 ? Eigen::Vector2d(xy / rho) : Eigen::Vector2d(1, 0);
  const Eigen::Vector3d centre(major_ * dir.x(), major_ * dir.y(), 0.0);
  return (q - centre).normalized();
}

Eigen::Vector3d TrueHeightField::At(const Eigen::Vector2d& u) const {
  return {u.x(), u.y(), field_->Height(u.x(), u.y())};
}

Eigen::Vector3d TrueHeightField::Foot(const Eigen::Vector3d& p) const {
  auto clamp = [&](Eigen::Vector2d u) {
    return Eigen::Vector2d(std::clamp(u.x(), -half_, half_), std::clamp(u.y(), -half_, half_));
  };
  Eigen::Vector2d u = clamp(p.head<2>());
  for (int it = 0; it < 100; ++it) {
    const Eigen::Vector3d q = At(u);
    const Eigen::Vector3d n = TrueHeightField::Normal(q);
    const Eigen::Vector2d next = clamp((p - ((p - q).dot(n)) * n).head<2>());
    const double step = (next - u).norm();
    u = next;
    if (step < 1e-13 * half_) break;
  }
  return At(u);
}

Eigen::Vector3d TrueHeightField::Normal(const Eigen::Vector3d& q) const {
  const Eigen::Vector2d g = field_->Gradient(q.x(), q.y());
  return Eigen::Vector3d(-g.x(), -g.y(), 1.0).normalized();
}

std::unique_ptr<TrueHeightField> MakeSampleScanHeightField(double size) {
  struct SampleField : TrueHeightField::Field {
    explicit SampleField(double s) : s_(s) {}
    double Height(double x, double y) const override { return HeightFieldHeight(s_, x, y); }
    Eigen::Vector2d Gradient(double x, double y) const override {
      return HeightFieldGradient(s_, x, y);
    }
    double s_;
  };
  return std::make_unique<TrueHeightField>(std::make_shared<SampleField>(size), size);
}

std::unique_ptr<TrueSurface> MakeSampleScanTruth(SampleShape shape, double size) {
  switch (shape) {
    case SampleShape::kSphere:
      return std::make_unique<TrueSphere>(size);
    case SampleShape::kTorus:
      return std::make_unique<TrueTorus>(size, 0.35 * size);
    case SampleShape::kHeightField:
      return MakeSampleScanHeightField(size);
    case SampleShape::kBlock:
      break;
  }
  // The block of sample_scan.cc: an L-shaped profile in xz with a chamfer on the upper left
  // edge, extruded along y, base on z = 0, as triangles, and its crease segments.
  const double h1 = 0.8 * size, h2 = 0.4 * size, c = 0.2 * size, d = 0.6 * size;
  const std::vector<Eigen::Vector2d> profile = {{-size, 0.0},   {size, 0.0}, {size, h2},
                                                {0.0, h2},      {0.0, h1},   {-size + c, h1},
                                                {-size, h1 - c}};
  auto at = [](const Eigen::Vector2d& q, double y) { return Eigen::Vector3d(q.x(), y, q.y()); };
  std::vector<Eigen::Vector3d> vertices;
  std::vector<MeshSurface::Triangle> triangles;
  std::vector<MeshSurface::Segment> creases;
  auto polygon = [&](const std::vector<Eigen::Vector3d>& v) {
    const std::uint32_t first = static_cast<std::uint32_t>(vertices.size());
    for (const Eigen::Vector3d& q : v) vertices.push_back(q);
    for (std::size_t i = 1; i + 1 < v.size(); ++i) {
      triangles.push_back({first, first + static_cast<std::uint32_t>(i),
                           first + static_cast<std::uint32_t>(i + 1)});
    }
  };
  for (std::size_t i = 0; i < profile.size(); ++i) {
    const Eigen::Vector2d& p = profile[i];
    const Eigen::Vector2d& q = profile[(i + 1) % profile.size()];
    polygon({at(p, -d), at(p, d), at(q, d), at(q, -d)});
    creases.push_back({at(p, -d), at(p, d)});
    creases.push_back({at(p, -d), at(q, -d)});
    creases.push_back({at(p, d), at(q, d)});
  }
  const std::vector<Eigen::Vector2d> lower = {{-size, 0.0}, {size, 0.0}, {size, h2}, {-size, h2}};
  const std::vector<Eigen::Vector2d> upper = {
      {-size, h2}, {0.0, h2}, {0.0, h1}, {-size + c, h1}, {-size, h1 - c}};
  for (const auto* piece : {&lower, &upper}) {
    std::vector<Eigen::Vector3d> front, back;
    for (const auto& q : *piece) front.push_back(at(q, -d));
    for (auto it = piece->rbegin(); it != piece->rend(); ++it) back.push_back(at(*it, d));
    polygon(front);
    polygon(back);
  }
  return std::make_unique<MeshSurface>(std::move(vertices), std::move(triangles),
                                       std::move(creases), 0.05 * size);
}

const TrueSurface& TrueUnion::Nearest(const Eigen::Vector3d& p) const {
  std::size_t best = 0;
  double best_d = kInf;
  for (std::size_t i = 0; i < parts_.size(); ++i) {
    const double d = parts_[i]->Distance(p);
    if (d < best_d) {
      best_d = d;
      best = i;
    }
  }
  return *parts_[best];
}
Eigen::Vector3d TrueUnion::Foot(const Eigen::Vector3d& p) const { return Nearest(p).Foot(p); }
Eigen::Vector3d TrueUnion::Normal(const Eigen::Vector3d& q) const { return Nearest(q).Normal(q); }
double TrueUnion::CreaseDistance(const Eigen::Vector3d& q) const {
  double best = kInf;
  for (const auto& part : parts_) best = std::min(best, part->CreaseDistance(q));
  return best;
}
bool TrueUnion::HasCreases() const {
  for (const auto& part : parts_) {
    if (part->HasCreases()) return true;
  }
  return false;
}

MeshSurface::MeshSurface(std::vector<Eigen::Vector3d> vertices, std::vector<Triangle> triangles,
                         std::vector<Segment> creases, double max_edge)
    : vertices_(std::move(vertices)), creases_(std::move(creases)) {
  // Split long triangles uniformly into m^2 (barycentric grid), sharing nothing: a soup.
  for (const Triangle& t : triangles) {
    const Eigen::Vector3d &a = vertices_[t[0]], &b = vertices_[t[1]], &c = vertices_[t[2]];
    const double longest = std::max({(b - a).norm(), (c - b).norm(), (a - c).norm()});
    const int m = max_edge > 0.0 ? std::max(1, static_cast<int>(std::ceil(longest / max_edge))) : 1;
    if (m == 1) {
      triangles_.push_back(t);
      continue;
    }
    const Eigen::Vector3d a0 = a, b0 = b, c0 = c;
    // Grid vertex (i, j) with i + j <= m at a + (i / m)(b - a) + (j / m)(c - a).
    std::vector<std::uint32_t> index((m + 1) * (m + 1), 0);
    for (int i = 0; i <= m; ++i) {
      for (int j = 0; i + j <= m; ++j) {
        const double u = static_cast<double>(i) / m, v = static_cast<double>(j) / m;
        index[i * (m + 1) + j] = static_cast<std::uint32_t>(vertices_.size());
        vertices_.push_back(a0 + u * (b0 - a0) + v * (c0 - a0));
      }
    }
    for (int i = 0; i < m; ++i) {
      for (int j = 0; i + j < m; ++j) {
        const std::uint32_t p00 = index[i * (m + 1) + j], p10 = index[(i + 1) * (m + 1) + j],
                            p01 = index[i * (m + 1) + j + 1];
        triangles_.push_back({p00, p10, p01});
        if (i + j + 1 < m) {
          const std::uint32_t p11 = index[(i + 1) * (m + 1) + j + 1];
          triangles_.push_back({p10, p11, p01});
        }
      }
    }
  }
  double total = 0.0;
  centroids_.reserve(triangles_.size());
  for (const Triangle& t : triangles_) {
    const Eigen::Vector3d &a = vertices_[t[0]], &b = vertices_[t[1]], &c = vertices_[t[2]];
    const Eigen::Vector3d cross = (b - a).cross(c - a);
    const double area = 0.5 * cross.norm();
    total += area;
    cumulative_area_.push_back(total);
    face_normals_.push_back(area > 0.0 ? Eigen::Vector3d(cross.normalized())
                                       : Eigen::Vector3d::UnitZ());
    const Eigen::Vector3d centroid = (a + b + c) / 3.0;
    centroids_.push_back(centroid.cast<float>());
    for (const Eigen::Vector3d* v : {&a, &b, &c}) {
      reach_ = std::max(reach_, (*v - centroid).norm());
    }
  }
  (void)index_.Build(std::span<const Eigen::Vector3f>(centroids_));
}

Eigen::Vector3d MeshSurface::ClosestOn(std::size_t t, const Eigen::Vector3d& p) const {
  const Triangle& tri = triangles_[t];
  return ClosestOnTriangle(p, vertices_[tri[0]], vertices_[tri[1]], vertices_[tri[2]]);
}

std::size_t MeshSurface::NearestTriangle(const Eigen::Vector3d& p) const {
  std::vector<Neighbor> found;
  const Eigen::Vector3f q = p.cast<float>();
  index_.Knn(q, 1, &found);
  if (found.empty()) return 0;
  std::size_t best = found[0].slot;
  double best_d2 = (ClosestOn(best, p) - p).squaredNorm();
  // Any triangle closer than best has its centroid within best + reach (plus float slack).
  const double radius = std::sqrt(best_d2) + reach_;
  index_.Radius(q, static_cast<float>(radius * (1.0 + 1e-5) + 1e-7 * p.norm()), &found);
  for (const Neighbor& nb : found) {
    const double d2 = (ClosestOn(nb.slot, p) - p).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = nb.slot;
    }
  }
  return best;
}

Eigen::Vector3d MeshSurface::Foot(const Eigen::Vector3d& p) const {
  if (triangles_.empty()) return p;
  return ClosestOn(NearestTriangle(p), p);
}

Eigen::Vector3d MeshSurface::FootByBruteForce(const Eigen::Vector3d& p) const {
  Eigen::Vector3d best = p;
  double best_d2 = kInf;
  for (std::size_t t = 0; t < triangles_.size(); ++t) {
    const Eigen::Vector3d q = ClosestOn(t, p);
    const double d2 = (q - p).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = q;
    }
  }
  return best;
}

Eigen::Vector3d MeshSurface::Normal(const Eigen::Vector3d& q) const {
  if (triangles_.empty()) return Eigen::Vector3d::UnitZ();
  return face_normals_[NearestTriangle(q)];
}

double MeshSurface::CreaseDistance(const Eigen::Vector3d& q) const {
  double best = kInf;
  for (const auto& [a, b] : creases_) best = std::min(best, (q - ClosestOnSegment(q, a, b)).norm());
  return best;
}

std::pair<Eigen::Vector3d, Eigen::Vector3d> MeshSurface::SampleAt(double pick, double r1,
                                                                  double r2) const {
  const double target = pick * Area();
  const std::size_t t = std::min<std::size_t>(
      triangles_.size() - 1,
      std::upper_bound(cumulative_area_.begin(), cumulative_area_.end(), target) -
          cumulative_area_.begin());
  const Triangle& tri = triangles_[t];
  const double s = std::sqrt(r1);
  const Eigen::Vector3d p = (1.0 - s) * vertices_[tri[0]] + s * (1.0 - r2) * vertices_[tri[1]] +
                            s * r2 * vertices_[tri[2]];
  return {p, face_normals_[t]};
}

absl::StatusOr<std::unique_ptr<MeshSurface>> ReadPlyMesh(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::string line;
  std::size_t vertex_count = 0, face_count = 0;
  int vertex_props = 0;
  std::vector<std::string> vertex_names;
  enum { kNone, kVertex, kFace, kOther } element = kNone;
  if (!std::getline(in, line) || line.rfind("ply", 0) != 0) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a PLY file"));
  }
  while (std::getline(in, line)) {
    std::vector<std::string> tok = absl::StrSplit(line, ' ', absl::SkipEmpty());
    if (tok.empty()) continue;
    if (tok[0] == "format" && (tok.size() < 2 || tok[1] != "ascii")) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": only ascii PLY meshes are read"));
    }
    if (tok[0] == "element" && tok.size() >= 3) {
      element = tok[1] == "vertex" ? kVertex : tok[1] == "face" ? kFace : kOther;
      const std::size_t count = std::stoull(tok[2]);
      if (element == kVertex) vertex_count = count;
      if (element == kFace) face_count = count;
    } else if (tok[0] == "property" && element == kVertex) {
      ++vertex_props;
      vertex_names.push_back(tok.back());
    } else if (tok[0] == "end_header") {
      break;
    }
  }
  if (vertex_names.size() < 3 || vertex_names[0] != "x" || vertex_names[1] != "y" ||
      vertex_names[2] != "z") {
    return absl::InvalidArgumentError(absl::StrCat(path, ": vertices must start with x y z"));
  }
  std::vector<Eigen::Vector3d> vertices(vertex_count);
  for (std::size_t i = 0; i < vertex_count; ++i) {
    if (!std::getline(in, line)) return absl::InvalidArgumentError(absl::StrCat(path, ": short"));
    std::istringstream s(line);
    s >> vertices[i].x() >> vertices[i].y() >> vertices[i].z();
  }
  std::vector<MeshSurface::Triangle> triangles;
  for (std::size_t i = 0; i < face_count; ++i) {
    if (!std::getline(in, line)) return absl::InvalidArgumentError(absl::StrCat(path, ": short"));
    std::istringstream s(line);
    int n = 0;
    s >> n;
    std::vector<std::uint32_t> idx(std::max(0, n));
    for (auto& v : idx) s >> v;
    for (const std::uint32_t v : idx) {
      if (v >= vertex_count) {
        return absl::InvalidArgumentError(absl::StrCat(path, ": face index out of range"));
      }
    }
    for (int k = 1; k + 1 < n; ++k) triangles.push_back({idx[0], idx[k], idx[k + 1]});
  }
  return std::make_unique<MeshSurface>(std::move(vertices), std::move(triangles));
}

// ---------------------------------------------------------------------------------------------
// The family.

bool IsOutlierLabel(std::uint8_t label) {
  return label == kFamilyUniformOutlier || label == kFamilyClusteredOutlier ||
         label == kFamilyHoveringOutlier;
}
bool IsSurfaceLabel(std::uint8_t label) {
  return label == kFamilySurface || label == kFamilySparseSurface;
}

std::string_view FamilyLabelName(std::uint8_t label) {
  switch (label) {
    case kFamilySurface:
      return "surface";
    case kFamilyUniformOutlier:
      return "uniform";
    case kFamilyClusteredOutlier:
      return "clustered";
    case kFamilyHoveringOutlier:
      return "hovering";
    case kFamilySparseSurface:
      return "sparse surface";
    default:
      return "unknown";
  }
}

std::string_view FamilyShapeName(FamilyShape shape) {
  switch (shape) {
    case FamilyShape::kClosedSmooth:
      return "smooth";
    case FamilyShape::kClosedBumpy:
      return "bumpy";
    case FamilyShape::kCad:
      return "cad";
    case FamilyShape::kUrban:
      return "urban";
    case FamilyShape::kTwoSheets:
      return "sheets";
  }
  return "unknown";
}

std::uint64_t FreshReportingSeed() {
  std::random_device device;
  const std::uint64_t bits = (static_cast<std::uint64_t>(device()) << 32) | device();
  // Reporting seeds: [kTuningSeedLimit, kTuningSeedLimit + 1e9), short enough to type.
  return kTuningSeedLimit + bits % 1000000000ULL;
}

std::string FamilyMember::Describe() const {
  std::string mix;
  if (uniform_outliers > 0)
    absl::StrAppend(&mix, absl::StrFormat(" uniform %.1f%%", 100 * uniform_outliers));
  if (clustered_outliers > 0) {
    absl::StrAppend(&mix, absl::StrFormat(" clustered %.1f%%", 100 * clustered_outliers));
  }
  if (hovering_outliers > 0) {
    absl::StrAppend(&mix, absl::StrFormat(" hovering %.1f%%", 100 * hovering_outliers));
  }
  if (sparse_regions > 0)
    absl::StrAppend(&mix, absl::StrFormat(" sparse regions %d", sparse_regions));
  if (mix.empty()) mix = " none";
  return absl::StrFormat(
      "member %d of family %d (seed %d): %s, %zu points, scale %.3g, noise %.3f spacings (%s, %s), "
      "density ratio %.2f, outliers:%s",
      index, family_seed, seed, FamilyShapeName(shape), points, scale, noise,
      isotropic_noise ? "isotropic" : "along the normal",
      noise_follows_spacing ? "local spacing" : "mean spacing", density_ratio, mix);
}

FamilyMember DrawFamilyMember(std::uint64_t family_seed, int index, const FamilyOptions& options) {
  FamilyMember m;
  m.family_seed = family_seed;
  m.index = index;
  m.seed = SplitMix64(SplitMix64(family_seed) ^
                      SplitMix64(0x5eedULL + static_cast<std::uint64_t>(index)));
  Rng rng(m.seed);
  // Classes in turn (from an offset of the family seed), so that every run has each about
  // equally often; everything else drawn.
  m.shape = static_cast<FamilyShape>((static_cast<std::uint64_t>(index) + SplitMix64(family_seed)) %
                                     kFamilyShapes);
  m.points = static_cast<std::size_t>(std::llround(rng.LogUniform(
      static_cast<double>(options.min_points), static_cast<double>(options.max_points))));
  m.scale = rng.LogUniform(0.05, 50.0);
  m.noise = rng.LogUniform(options.min_noise, options.max_noise);
  m.isotropic_noise = rng.Uniform() < 0.5;
  m.noise_follows_spacing = rng.Uniform() < 0.5;
  m.density_ratio = rng.LogUniform(1.0, std::max(1.0, options.max_density_ratio));
  m.uniform_outliers = rng.Uniform() < 0.25 ? 0.0 : rng.Uniform(0.0, 0.03);
  m.clustered_outliers = rng.Uniform() < 0.3 ? 0.0 : rng.Uniform(0.0, 0.02);
  m.hovering_outliers = rng.Uniform() < 0.3 ? 0.0 : rng.Uniform(0.0, 0.03);
  m.sparse_regions = rng.UniformInt(0, 2);
  return m;
}

absl::StatusOr<FamilyCloud> MakeFamilyCloud(const FamilyMember& member) {
  if (member.points < 100) return absl::InvalidArgumentError("a member needs >= 100 points");
  Rng rng(SplitMix64(member.seed ^ 0x6e0e7ULL));
  Shape shape;
  switch (member.shape) {
    case FamilyShape::kClosedSmooth:
      shape = rng.Uniform() < 0.5 ? MakeEllipsoidShape(rng) : MakeTorusShape(rng);
      break;
    case FamilyShape::kClosedBumpy:
      shape = MakeBumpyShape(rng, member.points);
      break;
    case FamilyShape::kCad: {
      absl::StatusOr<Shape> cad = MakeCadShape(rng, member.points);
      if (!cad.ok()) return cad.status();
      shape = *std::move(cad);
      break;
    }
    case FamilyShape::kUrban:
      shape = MakeUrbanShape(rng, member.points);
      break;
    case FamilyShape::kTwoSheets:
      shape = MakeTwoSheetsShape(rng, member.points);
      break;
  }
  // Pose: a random rotation (about z only for the urban scene, which keeps z up), the scale,
  // and a world translation as the set's origin.
  Eigen::Matrix3d rotation = rng.Rotation();
  if (member.shape == FamilyShape::kUrban) {
    const double angle = rng.Uniform(0.0, 2.0 * kPi);
    rotation = Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  }
  const double scale = member.scale;
  const Eigen::Vector3d origin(rng.Uniform(-1e4, 1e4), rng.Uniform(-1e4, 1e4),
                               rng.Uniform(-1e3, 1e3));
  auto to_local = [&](const Eigen::Vector3d& y) { return Eigen::Vector3d(scale * (rotation * y)); };

  // The density field, its range over a pre-sample of the surface, its mean keep rate.
  DensityField density;
  density.ratio = member.density_ratio;
  const int waves = rng.UniformInt(2, 3);
  for (int i = 0; i < waves; ++i) {
    const double lambda = rng.Uniform(0.8, 2.5);
    density.waves.push_back({rng.UnitVector() * (2.0 * kPi / lambda), rng.Uniform(0.0, 2 * kPi)});
  }
  constexpr int kPreSample = 20000;
  std::vector<Eigen::Vector3d> pre(kPreSample);
  double lo = kInf, hi = -kInf;
  for (int i = 0; i < kPreSample; ++i) {
    pre[i] = shape.sample(rng).first;
    const double raw = density.Raw(pre[i]);
    lo = std::min(lo, raw);
    hi = std::max(hi, raw);
  }
  density.lo = lo;
  density.hi = hi;
  const double mean_spacing_shape = std::sqrt(shape.area / static_cast<double>(member.points));
  for (int i = 0; i < member.sparse_regions; ++i) {
    const Eigen::Vector3d centre = pre[static_cast<std::size_t>(rng.UniformInt(0, kPreSample - 1))];
    density.sparse.push_back(
        {centre, rng.Uniform(6.0, 15.0) * mean_spacing_shape, rng.Uniform(0.1, 0.3)});
  }
  double keep_sum = 0.0;
  for (const Eigen::Vector3d& p : pre) keep_sum += density.Keep(p);
  const double mean_keep = keep_sum / kPreSample;
  // Points per unit area at p: points * keep(p) / (area * mean_keep); its spacing in local units.
  auto spacing_at = [&](double keep) {
    return scale * std::sqrt(shape.area * mean_keep / (static_cast<double>(member.points) * keep));
  };

  FamilyCloud cloud;
  cloud.member = member;
  cloud.detail = shape.detail;
  cloud.area = shape.area * scale * scale;
  cloud.spacing = scale * mean_spacing_shape;
  cloud.truth = std::make_unique<Transformed>(shape.truth, rotation, scale);

  std::vector<Eigen::Vector3d> positions;
  std::vector<std::uint8_t> labels;
  // Surface points: uniform by area, kept with probability keep(p), then the noise.
  const std::size_t max_attempts = 2000 + 2000 * member.points;
  for (std::size_t attempt = 0; cloud.clean.size() < member.points && attempt < max_attempts;
       ++attempt) {
    const auto [y, ny] = shape.sample(rng);
    const double keep = density.Keep(y);
    if (rng.Uniform() >= keep) continue;
    const Eigen::Vector3d q = to_local(y);
    const Eigen::Vector3d n = rotation * ny;
    const double local = spacing_at(keep);
    const double sigma = member.noise * (member.noise_follows_spacing ? local : cloud.spacing);
    const Eigen::Vector3d offset = member.isotropic_noise
                                       ? Eigen::Vector3d(sigma * rng.Gaussian3())
                                       : Eigen::Vector3d(sigma * rng.Gaussian() * n);
    cloud.clean.push_back(q);
    cloud.density.push_back(keep);
    cloud.local_spacing.push_back(local);
    positions.push_back(q + offset);
    labels.push_back(density.SparseAt(y) >= 0 ? kFamilySparseSurface : kFamilySurface);
  }
  if (cloud.clean.size() < member.points) {
    return absl::InternalError("family member: the density field rejected too many samples");
  }

  // Outliers, in the bounding box of the surface points (padded).
  Eigen::AlignedBox3d box;
  for (const Eigen::Vector3d& q : cloud.clean) box.extend(q);
  cloud.diagonal = box.diagonal().norm();
  const Eigen::Vector3d pad = 0.05 * box.diagonal();
  const Eigen::Vector3d lo_box = box.min() - pad, hi_box = box.max() + pad;
  auto in_box = [&](Rng& r) {
    return Eigen::Vector3d(r.Uniform(lo_box.x(), hi_box.x()), r.Uniform(lo_box.y(), hi_box.y()),
                           r.Uniform(lo_box.z(), hi_box.z()));
  };
  const double n_points = static_cast<double>(member.points);
  const auto uniform = static_cast<std::size_t>(std::llround(member.uniform_outliers * n_points));
  for (std::size_t i = 0; i < uniform; ++i) {
    positions.push_back(in_box(rng));
    labels.push_back(kFamilyUniformOutlier);
    cloud.local_spacing.push_back(cloud.spacing);
  }
  const auto clustered =
      static_cast<std::size_t>(std::llround(member.clustered_outliers * n_points));
  for (std::size_t made = 0; made < clustered;) {
    const std::size_t size =
        std::min<std::size_t>(clustered - made, static_cast<std::size_t>(rng.UniformInt(5, 40)));
    Eigen::Vector3d centre = in_box(rng);
    for (int attempt = 0; attempt < 1000 && cloud.truth->Distance(centre) < 5.0 * cloud.spacing;
         ++attempt) {
      centre = in_box(rng);
    }
    for (std::size_t i = 0; i < size; ++i) {
      positions.push_back(centre + rng.Gaussian3() * (0.5 * cloud.spacing));
      labels.push_back(kFamilyClusteredOutlier);
      cloud.local_spacing.push_back(cloud.spacing);
    }
    made += size;
  }
  const auto hovering = static_cast<std::size_t>(std::llround(member.hovering_outliers * n_points));
  for (std::size_t made = 0; made < hovering;) {
    const std::size_t size =
        std::min<std::size_t>(hovering - made, static_cast<std::size_t>(rng.UniformInt(4, 20)));
    const auto [y, ny] = shape.sample(rng);
    const double local = spacing_at(density.Keep(y));
    const Eigen::Vector3d centre = to_local(y) + (rotation * ny) * (rng.Uniform(1.5, 5.0) * local);
    for (std::size_t i = 0; i < size; ++i) {
      positions.push_back(centre + rng.Gaussian3() * (0.25 * local));
      labels.push_back(kFamilyHoveringOutlier);
      cloud.local_spacing.push_back(local);
    }
    made += size;
  }

  PointSet set(origin);
  set.Reserve(positions.size());
  int label_index = -1;
  (void)set.AddAttribute({std::string(kSampleLabelAttribute), ScalarType::kUInt8}, &label_index);
  for (std::size_t i = 0; i < positions.size(); ++i) {
    const Slot slot = set.Add(positions[i].cast<float>());
    set.mutable_attribute(label_index)[slot] = labels[i];
  }
  cloud.points = std::move(set);
  cloud.labels = std::move(labels);
  return cloud;
}

PointSet SurfacePointsOf(const FamilyCloud& cloud) {
  PointSet set(cloud.points.origin());
  set.Reserve(cloud.surface_points());
  for (std::size_t i = 0; i < cloud.surface_points(); ++i) {
    set.Add(cloud.points.positions()[static_cast<Slot>(i)]);
  }
  return set;
}

}  // namespace scanclean::bench
