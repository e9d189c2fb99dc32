#include "server/volume/distance_volume.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <set>
#include <tuple>

namespace scanclean {
namespace {

// A linear field a . x + b, harmonic, so the diffusion must reproduce it from any shell.
float Linear(const Eigen::Vector3f& x) { return 0.3f * x.x() - 0.5f * x.y() + 0.2f * x.z() + 0.1f; }

DistanceVolume Ball(float voxel, float radius) {
  DistanceVolume volume(voxel);
  EXPECT_TRUE(volume.AddBall(Eigen::Vector3f(0.05f, -0.02f, 0.01f), radius).ok());
  EXPECT_TRUE(volume.Finalize().ok());
  return volume;
}

TEST(DistanceVolumeTest, BallHoldsExactlyTheVoxelsWithinTheRadius) {
  const float voxel = 0.1f, radius = 0.73f;
  const Eigen::Vector3f center(0.05f, -0.02f, 0.01f);
  DistanceVolume volume = Ball(voxel, radius);
  std::size_t expected = 0;
  for (int x = -10; x <= 10; ++x) {
    for (int y = -10; y <= 10; ++y) {
      for (int z = -10; z <= 10; ++z) {
        const VoxelCoord c(x, y, z);
        const bool inside = (c.cast<double>() * voxel - center.cast<double>()).norm() <= radius;
        expected += inside ? 1 : 0;
        const std::int64_t i = volume.Find(c);
        ASSERT_EQ(i >= 0, inside) << x << " " << y << " " << z;
        if (i >= 0) {
          EXPECT_EQ(volume.coord(static_cast<std::size_t>(i)), c);
        }
      }
    }
  }
  EXPECT_EQ(volume.size(), expected);
  // Neighbours are the face neighbours that are in the domain.
  for (std::size_t i = 0; i < volume.size(); ++i) {
    const std::array<std::int64_t, 6> nb = volume.Neighbours(i);
    const VoxelCoord c = volume.coord(i);
    const VoxelCoord off[6] = {{-1, 0, 0}, {1, 0, 0}, {0, -1, 0}, {0, 1, 0}, {0, 0, -1}, {0, 0, 1}};
    for (int d = 0; d < 6; ++d) EXPECT_EQ(nb[d], volume.Find(c + off[d]));
  }
}

TEST(DistanceVolumeTest, DiffusionReproducesAHarmonicFieldFromItsShell) {
  // Known: the voxels within two voxels of the ball's surface; unknown: the core. The linear
  // field is harmonic, so its discrete harmonic extension is itself, by either method.
  for (DiffusionMethod method :
       {DiffusionMethod::kConjugateGradient, DiffusionMethod::kConvolution}) {
    DistanceVolume volume = Ball(0.1f, 1.5f);
    const Eigen::Vector3f center(0.05f, -0.02f, 0.01f);
    std::size_t unknown = 0;
    for (std::size_t i = 0; i < volume.size(); ++i) {
      const Eigen::Vector3f x = volume.center(i);
      if ((x - center).norm() > 1.3f) {
        volume.mutable_states()[i] = VoxelState::kKnown;
        volume.mutable_values()[i] = Linear(x);
      } else {
        ++unknown;
      }
    }
    DiffusionOptions options;
    options.method = method;
    options.max_iterations = 20000;
    options.tolerance = method == DiffusionMethod::kConvolution ? 1e-7 : 1e-7;
    absl::StatusOr<DiffusionReport> report = volume.Diffuse(options, 2);
    ASSERT_TRUE(report.ok()) << report.status();
    EXPECT_EQ(report->unknown, unknown);
    EXPECT_TRUE(report->converged);
    double worst = 0.0;
    for (std::size_t i = 0; i < volume.size(); ++i) {
      worst = std::max(
          worst, static_cast<double>(std::abs(volume.values()[i] - Linear(volume.center(i)))));
    }
    EXPECT_LT(worst, 2e-4) << static_cast<int>(method);
  }
}

TEST(DistanceVolumeTest, ConjugateGradientsReachTheSweepsFixedPointSooner) {
  // A slab of known voxels with a disc hole 15 voxels across: the sweeps' fixed point, and
  // conjugate gradients to the same values in far fewer iterations.
  auto run = [](DiffusionMethod method, DiffusionReport* report) {
    DistanceVolume volume = Ball(0.1f, 1.5f);
    for (std::size_t i = 0; i < volume.size(); ++i) {
      const Eigen::Vector3f x = volume.center(i);
      if (std::abs(x.z()) < 0.21f && x.head<2>().norm() > 0.75f) {
        volume.mutable_states()[i] = VoxelState::kKnown;
        volume.mutable_values()[i] = x.z() + 0.1f * x.x() * x.x();
      }
    }
    DiffusionOptions options;
    options.method = method;
    options.max_iterations = 200000;
    options.tolerance = method == DiffusionMethod::kConvolution ? 1e-7 : 1e-8;
    absl::StatusOr<DiffusionReport> r = volume.Diffuse(options, 2);
    EXPECT_TRUE(r.ok());
    *report = *r;
    return std::vector<float>(volume.values().begin(), volume.values().end());
  };
  DiffusionReport sweeps, cg;
  const std::vector<float> a = run(DiffusionMethod::kConvolution, &sweeps);
  const std::vector<float> b = run(DiffusionMethod::kConjugateGradient, &cg);
  ASSERT_EQ(a.size(), b.size());
  double worst = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i)
    worst = std::max(worst, static_cast<double>(std::abs(a[i] - b[i])));
  std::printf("sweeps %d, conjugate gradients %d, largest difference %.2e\n", sweeps.iterations,
              cg.iterations, worst);
  EXPECT_TRUE(sweeps.converged);
  EXPECT_TRUE(cg.converged);
  EXPECT_LT(worst, 5e-4);
  EXPECT_LT(cg.iterations * 10, sweeps.iterations);
}

TEST(DistanceVolumeTest, DiffusionIsIndependentOfThreads) {
  auto run = [](int threads) {
    DistanceVolume volume = Ball(0.1f, 1.2f);
    for (std::size_t i = 0; i < volume.size(); ++i) {
      const Eigen::Vector3f x = volume.center(i);
      if (x.x() > 0.4f || std::abs(x.z()) < 0.15f) {
        volume.mutable_states()[i] = VoxelState::kKnown;
        volume.mutable_values()[i] = std::sin(3 * x.x()) + x.z();
      }
    }
    EXPECT_TRUE(volume.Diffuse({}, threads).ok());
    return std::vector<float>(volume.values().begin(), volume.values().end());
  };
  EXPECT_EQ(run(1), run(2));
  EXPECT_EQ(run(1), run(4));
}

TEST(DistanceVolumeTest, CancelledDiffusion) {
  DistanceVolume volume = Ball(0.1f, 1.0f);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(volume.Diffuse({}, 1, &interrupter).status().code(), absl::StatusCode::kCancelled);
}

TEST(DistanceVolumeTest, InvalidOptions) {
  DistanceVolume volume = Ball(0.1f, 0.5f);
  DiffusionOptions o;
  o.max_iterations = 0;
  EXPECT_EQ(volume.Diffuse(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.tolerance = 0.0;
  EXPECT_EQ(volume.Diffuse(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.tolerance = 1.0;
  EXPECT_EQ(volume.Diffuse(o).status().code(), absl::StatusCode::kInvalidArgument);
  DistanceVolume open(0.1f);
  EXPECT_EQ(open.Diffuse({}).status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(DistanceVolumeTest, SampleIsExactOnALinearField) {
  DistanceVolume volume = Ball(0.1f, 1.0f);
  for (std::size_t i = 0; i < volume.size(); ++i)
    volume.mutable_values()[i] = Linear(volume.center(i));
  const Eigen::Vector3f x(0.123f, -0.234f, 0.0456f);
  float value = 0.0f;
  Eigen::Vector3f gradient;
  ASSERT_TRUE(volume.Sample(x, &value, &gradient));
  EXPECT_NEAR(value, Linear(x), 1e-5);
  EXPECT_NEAR(gradient.x(), 0.3f, 1e-4);
  EXPECT_NEAR(gradient.y(), -0.5f, 1e-4);
  EXPECT_NEAR(gradient.z(), 0.2f, 1e-4);
  EXPECT_FALSE(volume.Sample(Eigen::Vector3f(5, 5, 5), &value));
}

TEST(DistanceVolumeTest, ZeroSetOfAPlaneLiesOnThePlane) {
  DistanceVolume volume = Ball(0.1f, 1.0f);
  for (std::size_t i = 0; i < volume.size(); ++i) {
    volume.mutable_values()[i] = volume.center(i).z() - 0.033f;
  }
  absl::StatusOr<ZeroSetMesh> mesh = volume.ExtractZeroSet(1.0f);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  std::size_t inner = 0;
  for (const Eigen::Vector3f& p : mesh->vertices) {
    // Away from the domain's boundary, where negative values meet the outside value.
    if (p.norm() > 0.8f) continue;
    ++inner;
    EXPECT_NEAR(p.z(), 0.033f, 1e-4);
  }
  EXPECT_GT(inner, 150u);
  EXPECT_FALSE(mesh->quads.empty());
}

TEST(DistanceVolumeTest, SliceShowsTheDomainAndStates) {
  DistanceVolume volume = Ball(0.1f, 0.5f);
  for (std::size_t i = 0; i < volume.size(); ++i) {
    if (volume.coord(i).x() > 0) volume.mutable_states()[i] = VoxelState::kKnown;
    volume.mutable_values()[i] = static_cast<float>(volume.coord(i).y());
  }
  const VolumeSlice slice = volume.Slice(2, 0);
  ASSERT_EQ(slice.values.size(), static_cast<std::size_t>(slice.width) * slice.height);
  std::size_t in_domain = 0;
  for (int y = 0; y < slice.height; ++y) {
    for (int x = 0; x < slice.width; ++x) {
      const VoxelCoord c(slice.min.x() + x, slice.min.y() + y, 0);
      const std::size_t at = static_cast<std::size_t>(y) * slice.width + x;
      const std::int64_t i = volume.Find(c);
      if (i < 0) {
        EXPECT_EQ(slice.state[at], 0);
        continue;
      }
      ++in_domain;
      EXPECT_EQ(slice.state[at], c.x() > 0 ? 1 : 2);
      EXPECT_EQ(slice.values[at], static_cast<float>(c.y()));
    }
  }
  EXPECT_GT(in_domain, 50u);
}

TEST(DistanceVolumeTest, EstimateCoversWhatIsHeld) {
  DistanceVolume volume = Ball(0.05f, 1.0f);
  EXPECT_LE(volume.MemoryBytes(), DistanceVolume::EstimateBytes(volume.size()));
}

}  // namespace
}  // namespace scanclean
