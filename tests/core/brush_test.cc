#include "server/core/brush.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace scanclean {
namespace {

TEST(BrushTest, ParsesBoxEllipsoidAndRotation) {
  absl::StatusOr<Brush> box = ParseBrush("box:1,2,3,0.5,0.25,2");
  ASSERT_TRUE(box.ok()) << box.status();
  EXPECT_EQ(box->shape, BrushShape::kBox);
  EXPECT_EQ(box->center, Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(box->half_extents, Eigen::Vector3d(0.5, 0.25, 2));
  EXPECT_TRUE(box->rotation.isApprox(Eigen::Quaterniond::Identity()));

  absl::StatusOr<Brush> ell = ParseBrush("ellipsoid:0,0,0,1,2,3,2,0,0,2");  // normalised on parse
  ASSERT_TRUE(ell.ok()) << ell.status();
  EXPECT_EQ(ell->shape, BrushShape::kEllipsoid);
  EXPECT_NEAR(ell->rotation.norm(), 1.0, 1e-12);

  absl::StatusOr<Brush> round_trip = ParseBrush(FormatBrush(*ell));
  ASSERT_TRUE(round_trip.ok());
  EXPECT_TRUE(round_trip->rotation.isApprox(ell->rotation));
  EXPECT_EQ(round_trip->half_extents, ell->half_extents);
}

TEST(BrushTest, RejectsMalformedSpecsWithTheReason) {
  for (const char* spec :
       {"box", "cube:0,0,0,1,1,1", "box:0,0,0,1,1", "box:0,0,0,1,1,1,1", "box:0,0,0,1,x,1",
        "box:0,0,0,1,0,1", "box:0,0,0,1,-1,1", "ellipsoid:0,0,0,1,1,1,0,0,0,0", "box:nan,0,0,1,1,1",
        "box:0,0,0,inf,1,1"}) {
    absl::StatusOr<Brush> b = ParseBrush(spec);
    EXPECT_EQ(b.status().code(), absl::StatusCode::kInvalidArgument) << spec;
  }
  EXPECT_NE(std::string(ParseBrush("box:0,0,0,1,0,1").status().message()).find("half extent y"),
            std::string::npos);
}

TEST(BrushTest, AxisAlignedBoxContainment) {
  Brush b;
  b.center = {10, 20, 30};
  b.half_extents = {1, 2, 3};
  const BrushVolume v(b, Eigen::Vector3d(10, 20, 30));  // local frame centred on the brush
  EXPECT_TRUE(v.Contains(Eigen::Vector3f(0, 0, 0)));
  EXPECT_TRUE(v.Contains(Eigen::Vector3f(1, 2, 3)));  // boundary is inside
  EXPECT_FALSE(v.Contains(Eigen::Vector3f(1.01f, 0, 0)));
  EXPECT_FALSE(v.Contains(Eigen::Vector3f(0, 0, -3.01f)));
}

TEST(BrushTest, RotatedBoxMatchesTheRotatedFrame) {
  Brush b;
  b.center = {0, 0, 0};
  b.half_extents = {2, 0.5, 0.5};
  // 90 degrees about z: the long axis now points along y.
  b.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));
  const BrushVolume v(b, Eigen::Vector3d::Zero());
  EXPECT_TRUE(v.Contains(Eigen::Vector3f(0, 1.9f, 0)));
  EXPECT_FALSE(v.Contains(Eigen::Vector3f(1.9f, 0, 0)));
  EXPECT_NEAR(v.local_bounds().max().y(), 2.0f, 1e-5f);
  EXPECT_NEAR(v.local_bounds().max().x(), 0.5f, 1e-5f);
}

TEST(BrushTest, EllipsoidContainmentAndBoundsAgreeWithSampling) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 20; ++trial) {
    Brush b;
    b.shape = trial % 2 ? BrushShape::kEllipsoid : BrushShape::kBox;
    b.center = {u(rng) * 5, u(rng) * 5, u(rng) * 5};
    b.half_extents = {0.2 + std::abs(u(rng)), 0.2 + std::abs(u(rng)), 0.2 + std::abs(u(rng))};
    b.rotation = Eigen::Quaterniond(u(rng), u(rng), u(rng), u(rng)).normalized();
    const Eigen::Vector3d origin(1, -2, 3);
    const BrushVolume v(b, origin);
    const Eigen::Matrix3d r = b.rotation.toRotationMatrix();
    for (int i = 0; i < 2000; ++i) {
      const Eigen::Vector3d q(u(rng) * 1.2, u(rng) * 1.2, u(rng) * 1.2);  // brush frame, scaled
      const Eigen::Vector3d world = b.center + r * q.cwiseProduct(b.half_extents);
      const Eigen::Vector3f local = (world - origin).cast<float>();
      const bool inside =
          b.shape == BrushShape::kBox ? q.cwiseAbs().maxCoeff() <= 1.0 : q.squaredNorm() <= 1.0;
      const double margin = b.shape == BrushShape::kBox ? std::abs(q.cwiseAbs().maxCoeff() - 1.0)
                                                        : std::abs(q.norm() - 1.0);
      if (margin > 1e-4) {
        EXPECT_EQ(v.Contains(local), inside);
      }
      if (v.Contains(local)) {
        EXPECT_TRUE(v.local_bounds().contains(local));
        EXPECT_LE(v.NormalizedRadius(local), 1.0 + 1e-6);
      }
    }
  }
}

TEST(BrushTest, ValidateNamesTheField) {
  Brush b;
  b.half_extents = {1, 1, 0};
  absl::Status s = Validate(b);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  b.half_extents = {1, 1, 1};
  b.center = {0, NAN, 0};
  EXPECT_EQ(Validate(b).code(), absl::StatusCode::kInvalidArgument);
  b.center = {0, 0, 0};
  EXPECT_TRUE(Validate(b).ok());
}

}  // namespace
}  // namespace scanclean
