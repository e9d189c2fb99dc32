#include "server/core/normals.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "server/core/io/point_file.h"
#include "tests/core/spatial_test_clouds.h"

namespace scanclean {
namespace {

using testing::MakeSet;

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> out(set.slot_count());
  for (Slot s = 0; s < out.size(); ++s) out[s] = s;
  return out;
}

// Points on a sphere of radius `r` about `c` (Fibonacci lattice, shuffled), optional noise.
std::vector<Eigen::Vector3f> Sphere(int n, const Eigen::Vector3f& c, float r, float noise,
                                    unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> gauss(0.0f, noise);
  std::vector<Eigen::Vector3f> pts;
  const double golden = std::numbers::pi * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - 2.0 * (i + 0.5) / n;
    const double rho = std::sqrt(1.0 - z * z);
    const double phi = golden * i;
    const Eigen::Vector3f dir(rho * std::cos(phi), rho * std::sin(phi), z);
    pts.push_back(c + dir * (r + (noise > 0 ? gauss(rng) : 0.0f)));
  }
  std::shuffle(pts.begin(), pts.end(), rng);
  return pts;
}

double AngleDeg(const Eigen::Vector3f& a, const Eigen::Vector3f& b) {
  const double c = std::clamp<double>(a.normalized().dot(b.normalized()), -1.0, 1.0);
  return std::acos(c) * 180.0 / std::numbers::pi;
}

void ExpectUnitAndFinite(const std::vector<Eigen::Vector3f>& normals) {
  for (const Eigen::Vector3f& n : normals) {
    ASSERT_TRUE(n.allFinite());
    EXPECT_NEAR(n.norm(), 1.0f, 1e-5f);
  }
}

TEST(NormalsTest, NoisyPlaneHasItsNormalOrientedUp) {
  // z = 0.3 x - 0.2 y + 1, sampled with small noise; propagation seeds towards +z.
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> uni(0.0f, 1.0f);
  std::normal_distribution<float> noise(0.0f, 0.001f);
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < 4000; ++i) {
    const float x = uni(rng), y = uni(rng);
    pts.emplace_back(x, y, 0.3f * x - 0.2f * y + 1.0f + noise(rng));
  }
  const PointSet set = MakeSet(pts);
  const Eigen::Vector3f truth = Eigen::Vector3f(-0.3f, 0.2f, 1.0f).normalized();
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(normals.ok()) << normals.status();
  ASSERT_EQ(normals->size(), pts.size());
  ExpectUnitAndFinite(*normals);
  double worst = 0.0, mean = 0.0;
  for (const auto& n : *normals) {
    worst = std::max(worst, AngleDeg(n, truth));
    mean += AngleDeg(n, truth) / normals->size();
  }
  EXPECT_LT(mean, 2.0);    // noise / neighbourhood radius ~ 0.001 / 0.03
  EXPECT_LT(worst, 10.0);  // boundary points see a one-sided neighbourhood
}

TEST(NormalsTest, SphereNormalsAreRadialAndPropagateOutward) {
  const Eigen::Vector3f c(0.2f, -0.1f, 0.4f);
  const PointSet set = MakeSet(Sphere(6000, c, 1.0f, 0.0f, 2));
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(normals.ok());
  ExpectUnitAndFinite(*normals);
  double worst = 0.0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const Eigen::Vector3f radial = set.positions()[s] - c;
    worst = std::max(worst, AngleDeg((*normals)[s], radial));
  }
  EXPECT_LT(worst, 3.0);  // all outward, not just parallel
}

TEST(NormalsTest, TwoSpheresAreEachOrientedOutward) {
  std::vector<Eigen::Vector3f> pts = Sphere(2000, Eigen::Vector3f(0, 0, 0), 0.5f, 0.002f, 3);
  const std::vector<Eigen::Vector3f> b = Sphere(2000, Eigen::Vector3f(5, 0, -3), 0.3f, 0.0f, 4);
  pts.insert(pts.end(), b.begin(), b.end());
  const PointSet set = MakeSet(pts);
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(normals.ok());
  int outward = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const Eigen::Vector3f c = s < 2000 ? Eigen::Vector3f(0, 0, 0) : Eigen::Vector3f(5, 0, -3);
    if ((*normals)[s].dot(set.positions()[s] - c) > 0.0f) ++outward;
  }
  EXPECT_EQ(outward, 4000);
}

// The surface of an axis-aligned box of half extents `h` about the origin, on a grid of
// spacing `step` per face (edges and corners shared by the faces that meet there).
std::vector<Eigen::Vector3f> BoxSurface(const Eigen::Vector3f& h, float step) {
  std::vector<Eigen::Vector3f> pts;
  for (int axis = 0; axis < 3; ++axis) {
    const int u = (axis + 1) % 3, v = (axis + 2) % 3;
    const int nu = static_cast<int>(std::round(2.0f * h[u] / step));
    const int nv = static_cast<int>(std::round(2.0f * h[v] / step));
    for (float sign : {-1.0f, 1.0f}) {
      for (int i = 0; i <= nu; ++i) {
        for (int j = 0; j <= nv; ++j) {
          // Faces own their rims only on the first axis that reaches them (no duplicates).
          if ((i == 0 || i == nu) && u < axis) continue;
          if ((j == 0 || j == nv) && v < axis) continue;
          Eigen::Vector3f p;
          p[axis] = sign * h[axis];
          p[u] = -h[u] + 2.0f * h[u] * static_cast<float>(i) / static_cast<float>(nu);
          p[v] = -h[v] + 2.0f * h[v] * static_cast<float>(j) / static_cast<float>(nv);
          pts.push_back(p);
        }
      }
    }
  }
  return pts;
}

// Outward for a box about the origin: the normal points away from the box's interior along
// the axis of the face (at edges and corners, along one of the faces that meet).
int CountInwardOnBox(const PointSet& set, const std::vector<Eigen::Vector3f>& normals,
                     const Eigen::Vector3f& h) {
  int inward = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const Eigen::Vector3f p = set.positions()[s];
    float along = 0.0f;
    for (int axis = 0; axis < 3; ++axis) {
      if (std::abs(std::abs(p[axis]) - h[axis]) < 1e-5f) along += normals[s][axis] * p[axis];
    }
    if (along <= 0.0f) ++inward;
  }
  return inward;
}

TEST(NormalsTest, ClosedShapesWithCreasesAndThinPartsAreOrientedOutward) {
  // A cube (90-degree creases everywhere) and a slab two spacings thick, whose two faces are
  // each other's nearest neighbours: n_i . n_j cannot tell which normals agree across them.
  for (const Eigen::Vector3f& h :
       {Eigen::Vector3f(0.5f, 0.5f, 0.5f), Eigen::Vector3f(0.6f, 0.4f, 0.02f)}) {
    const PointSet set = MakeSet(BoxSurface(h, 0.02f));
    for (int k : {8, 16, 24}) {
      NormalOptions options;
      options.k = k;
      absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
          EstimateNormals(set, AllSlots(set), options);
      ASSERT_TRUE(normals.ok());
      EXPECT_EQ(CountInwardOnBox(set, *normals, h), 0)
          << "box " << h.transpose() << ", k " << k << ", " << set.size() << " points";
    }
  }
}

TEST(NormalsTest, ARecordedSensorSeedsTheOrientation) {
  // A tilted plane 2 m in front of a depth camera at the origin, looking along +z: without a
  // sensor the top point is turned to +z (away from the camera); an organised PCD's viewpoint
  // turns every normal towards the camera instead.
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < 40; ++i) {
    for (int j = 0; j < 40; ++j) {
      const float x = -0.4f + 0.02f * i, y = -0.4f + 0.02f * j;
      pts.emplace_back(x, y, 2.0f + 0.3f * x);
    }
  }
  PointSet set = MakeSet(pts);
  absl::StatusOr<std::vector<Eigen::Vector3f>> plain = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(plain.ok());
  for (const Eigen::Vector3f& n : *plain) ASSERT_GT(n.z(), 0.0f);
  set.metadata()["pcd.viewpoint"] = "0 0 0 1 0 0 0";
  set.metadata()["pcd.height"] = "40";
  absl::StatusOr<std::vector<Eigen::Vector3f>> seen = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(seen.ok());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    ASSERT_GT((*seen)[s].dot(-set.positions()[s]), 0.0f) << "point " << s;
  }
  // An unorganised cloud with the default identity viewpoint (a converted terrain tile) has
  // no sensor: the seed is the top point again.
  set.metadata()["pcd.height"] = "1";
  absl::StatusOr<std::vector<Eigen::Vector3f>> terrain = EstimateNormals(set, AllSlots(set), {});
  ASSERT_TRUE(terrain.ok());
  for (const Eigen::Vector3f& n : *terrain) ASSERT_GT(n.z(), 0.0f);
}

// fandisk.obj (a closed CAD part with creases, ../shared/data/scans): the estimated normals
// against the mesh's area-weighted vertex normals, at the default k and at k = 24.
TEST(NormalsTest, FandiskNormalsAgreeWithItsMesh) {
  const std::filesystem::path path =
      std::filesystem::path(SCANCLEAN_SHARED_DIR) / "data" / "scans" / "fandisk.obj";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no shared scans";
  absl::StatusOr<PointSet> set = ReadPointFile(path.string());
  ASSERT_TRUE(set.ok()) << set.status();
  std::vector<Eigen::Vector3d> mesh_normal(set->size(), Eigen::Vector3d::Zero());
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("f ", 0) != 0) continue;
    std::istringstream words(line.substr(2));
    int v[3];
    for (int& i : v) {
      std::string word;
      words >> word;
      i = std::stoi(word.substr(0, word.find('/'))) - 1;
    }
    const auto p = [&](int i) { return set->ToWorld(set->positions()[i]); };
    const Eigen::Vector3d area = (p(v[1]) - p(v[0])).cross(p(v[2]) - p(v[0]));
    for (int i : v) mesh_normal[i] += area;
  }
  for (int k : {16, 24}) {
    NormalOptions options;
    options.k = k;
    absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
        EstimateNormals(*set, AllSlots(*set), options);
    ASSERT_TRUE(normals.ok());
    int inward = 0;
    for (Slot s = 0; s < set->size(); ++s) {
      if ((*normals)[s].cast<double>().dot(mesh_normal[s]) < 0.0) ++inward;
    }
    EXPECT_EQ(inward, 0) << "k " << k << ": " << inward << " of " << set->size() << " inward";
  }
}

TEST(NormalsTest, ViewpointOrientationUsesWorldCoordinates) {
  // A sphere in a shifted frame; the viewpoint is the centre in world coordinates, so every
  // normal must point inward.
  const Eigen::Vector3d origin(500000.0, 4200000.0, 30.0);
  PointSet set(origin);
  const Eigen::Vector3f c(1.0f, 2.0f, 3.0f);
  for (const auto& p : Sphere(3000, c, 0.5f, 0.0f, 5)) set.Add(p);
  NormalOptions options;
  options.viewpoint = origin + c.cast<double>();
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
      EstimateNormals(set, AllSlots(set), options);
  ASSERT_TRUE(normals.ok());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    EXPECT_LT((*normals)[s].dot(set.positions()[s] - c), 0.0f);
    EXPECT_GT(AngleDeg(-(*normals)[s], set.positions()[s] - c), -1.0);
    EXPECT_LT(AngleDeg(-(*normals)[s], set.positions()[s] - c), 3.0);
  }
  // A viewpoint far above a plane: all normals point up even though the plane is tilted.
  PointSet plane;
  for (int i = 0; i < 30; ++i) {
    for (int j = 0; j < 30; ++j)
      plane.Add(Eigen::Vector3f(i * 0.01f, j * 0.01f, -0.5f * i * 0.01f));
  }
  options.viewpoint = Eigen::Vector3d(0.1, 0.1, -10.0);
  normals = EstimateNormals(plane, AllSlots(plane), options);
  ASSERT_TRUE(normals.ok());
  for (const auto& n : *normals) EXPECT_LT(n.z(), 0.0f);
}

TEST(NormalsTest, SubsetUsesAllLivePointsAsNeighbours) {
  const PointSet set = MakeSet(Sphere(5000, Eigen::Vector3f::Zero(), 1.0f, 0.0f, 6));
  std::vector<Slot> subset;
  for (Slot s = 0; s < set.slot_count(); s += 50) subset.push_back(s);  // too sparse alone
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals = EstimateNormals(set, subset, {});
  ASSERT_TRUE(normals.ok());
  ASSERT_EQ(normals->size(), subset.size());
  for (std::size_t i = 0; i < subset.size(); ++i) {
    const double angle = AngleDeg((*normals)[i], set.positions()[subset[i]]);
    EXPECT_TRUE(angle < 3.0 || angle > 177.0) << angle;  // radial (orientation per component)
  }
}

TEST(NormalsTest, DegenerateNeighbourhoodsNeverGiveNaN) {
  NormalOptions options;
  options.k = 4;
  // One point, two points, all duplicates.
  PointSet one;
  one.Add(Eigen::Vector3f(1, 2, 3));
  auto normals = EstimateNormals(one, AllSlots(one), options);
  ASSERT_TRUE(normals.ok());
  EXPECT_EQ((*normals)[0], Eigen::Vector3f(0, 0, 1));

  PointSet two;
  two.Add(Eigen::Vector3f(0, 0, 0));
  two.Add(Eigen::Vector3f(1, 0, 0));
  normals = EstimateNormals(two, AllSlots(two), options);
  ASSERT_TRUE(normals.ok());
  ExpectUnitAndFinite(*normals);
  for (const auto& n : *normals) EXPECT_NEAR(n.x(), 0.0f, 1e-6f);

  PointSet dups;
  for (int i = 0; i < 10; ++i) dups.Add(Eigen::Vector3f(0.5f, 0.5f, 0.5f));
  normals = EstimateNormals(dups, AllSlots(dups), options);
  ASSERT_TRUE(normals.ok());
  for (const auto& n : *normals) EXPECT_EQ(n, Eigen::Vector3f(0, 0, 1));

  // Duplicates fall back to the previous normal when there is one.
  dups.EnableNormals();
  dups.mutable_normals()[3] = Eigen::Vector3f(0, 2, 0);
  normals = EstimateNormals(dups, AllSlots(dups), options);
  ASSERT_TRUE(normals.ok());
  EXPECT_TRUE((*normals)[3].isApprox(Eigen::Vector3f(0, 1, 0)) ||
              (*normals)[3].isApprox(Eigen::Vector3f(0, -1, 0)));

  // Collinear points along z: a normal perpendicular to the line.
  PointSet line;
  for (int i = 0; i < 20; ++i) line.Add(Eigen::Vector3f(0.3f, 0.1f, 0.05f * i));
  normals = EstimateNormals(line, AllSlots(line), options);
  ASSERT_TRUE(normals.ok());
  ExpectUnitAndFinite(*normals);
  for (const auto& n : *normals) EXPECT_NEAR(n.z(), 0.0f, 1e-5f);

  // Non-finite positions.
  PointSet bad;
  bad.Add(Eigen::Vector3f(NAN, 0, 0));
  for (int i = 0; i < 5; ++i) bad.Add(Eigen::Vector3f(i, i * i, 0));
  normals = EstimateNormals(bad, AllSlots(bad), options);
  ASSERT_TRUE(normals.ok());
  ExpectUnitAndFinite(*normals);

  PointSet empty;
  normals = EstimateNormals(empty, {}, options);
  ASSERT_TRUE(normals.ok());
  EXPECT_TRUE(normals->empty());
}

TEST(NormalsTest, DeterministicAcrossThreads) {
  const PointSet set = MakeSet(Sphere(8000, Eigen::Vector3f::Zero(), 1.0f, 0.01f, 7));
  NormalOptions options;
  options.threads = 1;
  auto one = EstimateNormals(set, AllSlots(set), options);
  options.threads = 3;
  auto many = EstimateNormals(set, AllSlots(set), options);
  ASSERT_TRUE(one.ok());
  ASSERT_TRUE(many.ok());
  EXPECT_EQ(*one, *many);
}

TEST(NormalsTest, InvalidOptionsAndCancellation) {
  const PointSet set = MakeSet(Sphere(500, Eigen::Vector3f::Zero(), 1.0f, 0.0f, 8));
  NormalOptions bad;
  bad.k = 1;
  EXPECT_EQ(EstimateNormals(set, AllSlots(set), bad).status().code(),
            absl::StatusCode::kInvalidArgument);
  bad.k = 5000;
  EXPECT_EQ(Validate(bad).code(), absl::StatusCode::kInvalidArgument);
  bad = NormalOptions{};
  bad.viewpoint = Eigen::Vector3d(0, NAN, 0);
  EXPECT_EQ(Validate(bad).code(), absl::StatusCode::kInvalidArgument);
  bad = NormalOptions{};
  bad.threads = -1;
  EXPECT_EQ(Validate(bad).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(Validate(NormalOptions{}).ok());
  const std::vector<Slot> dead{9999};
  EXPECT_EQ(EstimateNormals(set, dead, {}).status().code(), absl::StatusCode::kInvalidArgument);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(EstimateNormals(set, AllSlots(set), {}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
