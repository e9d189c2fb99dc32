// The viewer's brush without the window: the robust depth under the pointer (paper §5.1), the
// placement on the surface or free in space, rotation and resizing, the centres a drag sends
// and the outline drawn.
#include "client/viewer/brush_control.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "client/viewer/picking.h"

namespace scanclean::viewer {
namespace {

const Eigen::AlignedBox3d kBox(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));

Eigen::Vector2d ToPixel(const Camera& cam, const Eigen::Vector3d& world) {
  const Eigen::Vector4f clip = cam.LocalToClip(Eigen::Vector3d::Zero()) *
                               Eigen::Vector4f(world.x(), world.y(), world.z(), 1.0f);
  return {(clip.x() + 1.0) * 0.5 * cam.width(), (1.0 - clip.y()) * 0.5 * cam.height()};
}

TEST(BrushControlTest, DepthOfAndUnprojectDepthAreInverses) {
  Camera cam = Camera::Fit(*render::ParseView("iso"), render::UpAxis::kY, kBox, 320, 240);
  cam.Orbit(100, 100, 130, 90);
  const Eigen::Vector3d p(0.3, -0.7, 0.45);
  const Eigen::Vector2d px = ToPixel(cam, p);
  const double depth = cam.DepthOf(p);
  EXPECT_GT(depth, 0.0);
  EXPECT_LT(depth, 1.0);
  EXPECT_LT((cam.UnprojectDepth(px.x(), px.y(), depth) - p).norm(), 1e-5);
  // The clip matrix's depth is the same one (window depth = (ndc + 1) / 2).
  const Eigen::Vector4f clip =
      cam.LocalToClip(Eigen::Vector3d::Zero()) * Eigen::Vector4f(0.3f, -0.7f, 0.45f, 1.0f);
  EXPECT_NEAR(0.5 * (clip.z() + 1.0), depth, 1e-6);
  // Nearer the eye is smaller.
  EXPECT_LT(cam.DepthOf(p - cam.ViewDirection() * 0.1), depth);
}

// A 31 x 31 window around pixel (15.5, 15.5): a surface at depth 0.4 with a little noise, a
// tenth of the pixels stray surfels in front (0.1), a fifth a surface behind (0.8) seen past
// a silhouette, some pixels empty.
DepthWindow MixedWindow() {
  DepthWindow w;
  w.width = w.height = 31;
  w.depth.resize(31 * 31);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (float& d : w.depth) {
    const double r = u(rng);
    d = r < 0.1    ? 0.1f
        : r < 0.3  ? 0.8f
        : r < 0.35 ? 1.0f
                   : static_cast<float>(0.4 + 0.002 * (u(rng) - 0.5));
  }
  return w;
}

TEST(BrushControlTest, RobustDepthIgnoresStraySurfelsAndSurfacesBehind) {
  const DepthWindow w = MixedWindow();
  const std::optional<double> depth = RobustDepth(w, 15.5, 15.5, 15.0);
  ASSERT_TRUE(depth.has_value());
  EXPECT_NEAR(*depth, 0.4, 0.002);  // a plain mean of the drawn pixels would be ~0.43
  // Nothing drawn near the pointer: no depth.
  DepthWindow empty = w;
  std::fill(empty.depth.begin(), empty.depth.end(), 1.0f);
  EXPECT_FALSE(RobustDepth(empty, 15.5, 15.5, 15.0).has_value());
  // Only the pixels within the radius count: a surface in the corners only is not seen.
  DepthWindow corners = empty;
  corners.depth[0] = corners.depth[30] = corners.depth[30 * 31] = corners.depth[31 * 31 - 1] = 0.2f;
  EXPECT_FALSE(RobustDepth(corners, 15.5, 15.5, 15.0, 1).has_value());
  EXPECT_TRUE(RobustDepth(corners, 15.5, 15.5, 22.0, 1).has_value());
}

TEST(BrushControlTest, WindowAroundIsClippedToTheImage) {
  const DepthWindow w = DepthWindow::Around(3.2, 198.0, 8.0, 200, 200);
  EXPECT_EQ(w.x0, 0);
  EXPECT_EQ(w.y0, 190);
  EXPECT_EQ(w.width, 12);
  EXPECT_EQ(w.height, 10);
}

TEST(BrushControlTest, TheBrushFollowsTheSurfaceOrStaysAtItsDepth) {
  const Camera cam = Camera::Fit(render::View{}, render::UpAxis::kZ, kBox, 200, 200);
  // The front view looks along +y; a wall at y = -0.25 fills the window.
  const Eigen::Vector3d on_wall(0.1, -0.25, 0.2);
  const Eigen::Vector2d px = ToPixel(cam, on_wall);
  DepthWindow w = DepthWindow::Around(px.x(), px.y(), 6.0, 200, 200);
  w.depth.assign(static_cast<std::size_t>(w.width) * w.height,
                 static_cast<float>(cam.DepthOf(on_wall)));
  const Eigen::Vector3d current(0.0, 0.6, 0.0);
  const Placement on = PlaceBrush(cam, px.x(), px.y(), w, 6.0, true, current);
  EXPECT_TRUE(on.on_surface);
  EXPECT_LT((on.center - on_wall).norm(), 1e-5);
  const Placement free = PlaceBrush(cam, px.x(), px.y(), w, 6.0, false, current);
  EXPECT_FALSE(free.on_surface);
  EXPECT_NEAR(free.center.y(), 0.6, 1e-6);  // the depth of the brush as it was
  EXPECT_NEAR(free.center.x(), 0.1, 1e-6);  // under the pointer
  EXPECT_NEAR(free.center.z(), 0.2, 1e-6);
  // Following, but nothing under the pointer: free.
  std::fill(w.depth.begin(), w.depth.end(), 1.0f);
  const Placement off = PlaceBrush(cam, px.x(), px.y(), w, 6.0, true, current);
  EXPECT_FALSE(off.on_surface);
  EXPECT_NEAR(off.center.y(), 0.6, 1e-6);
}

TEST(BrushControlTest, RotationAndResizingAreInTheScreensFrame) {
  Camera cam = Camera::Fit(*render::ParseView("iso"), render::UpAxis::kZ, kBox, 200, 200);
  Brush b;
  b.half_extents = Eigen::Vector3d(0.1, 0.2, 0.3);
  b = AlignToView(b, cam);
  Eigen::Matrix3d axes = b.rotation.toRotationMatrix();
  EXPECT_LT((axes.col(2) + cam.ViewDirection()).norm(), 1e-9);  // z toward the eye
  b = RotateOnScreen(b, cam, std::numbers::pi / 2);
  axes = b.rotation.toRotationMatrix();
  EXPECT_LT((axes.col(2) + cam.ViewDirection()).norm(), 1e-9);  // still
  // The brush's x axis now points up the screen.
  EXPECT_NEAR(axes.col(0).dot(cam.WorldToCamera().row(1)), 1.0, 1e-9);
  const Brush deeper = ResizeBrush(b, cam, 2.0, true, 1e-3, 10.0);
  EXPECT_EQ(deeper.half_extents, Eigen::Vector3d(0.1, 0.2, 0.6));
  const Brush bigger = ResizeBrush(b, cam, 2.0, false, 1e-3, 0.5);
  EXPECT_EQ(bigger.half_extents, Eigen::Vector3d(0.2, 0.4, 0.5));  // clamped
  const Brush tilted = RotateOnScreen(b, cam, std::numbers::pi / 2, true);
  EXPECT_LT(std::abs(tilted.rotation.toRotationMatrix().col(2).dot(cam.ViewDirection())), 1e-9);
}

TEST(BrushControlTest, StrokeCentresAreEvenlySpacedAlongTheDrag) {
  StrokeSampler s(0.25);
  EXPECT_EQ(s.Begin(Eigen::Vector3d::Zero()).size(), 1u);
  EXPECT_TRUE(s.MoveTo(Eigen::Vector3d(0.2, 0, 0)).empty());  // not far enough yet
  const std::vector<Eigen::Vector3d> jump = s.MoveTo(Eigen::Vector3d(1.1, 0, 0));
  ASSERT_EQ(jump.size(), 4u);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(jump[i].x(), 0.25 * (i + 1), 1e-12);
  // The next one counts from the last sent (1.0), not from the pointer.
  EXPECT_EQ(s.MoveTo(Eigen::Vector3d(1.2, 0, 0)).size(), 0u);
  EXPECT_EQ(s.MoveTo(Eigen::Vector3d(1.25, 0, 0)).size(), 1u);
  Brush b;
  b.half_extents = Eigen::Vector3d(0.4, 0.1, 0.3);
  EXPECT_DOUBLE_EQ(StrokeSpacing(b), 0.05);
}

TEST(BrushControlTest, OutlinesLieOnTheBrushBoundary) {
  for (BrushShape shape : {BrushShape::kBox, BrushShape::kEllipsoid}) {
    Brush b;
    b.shape = shape;
    b.center = Eigen::Vector3d(1, 2, 3);
    b.half_extents = Eigen::Vector3d(0.5, 0.2, 0.1);
    b.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 0).normalized()));
    const auto lines = BrushOutline(b, 32);
    EXPECT_EQ(lines.size(), shape == BrushShape::kBox ? 12u : 96u);
    const BrushVolume volume(b, Eigen::Vector3d::Zero());
    for (const auto& [a, c] : lines) {
      EXPECT_NEAR(volume.NormalizedRadius(a.cast<float>()), 1.0, 1e-5);
      EXPECT_NEAR(volume.NormalizedRadius(c.cast<float>()), 1.0, 1e-5);
    }
  }
}

// A window at (x, y) holding `depth` where something is drawn, 1 elsewhere.
DepthWindow Filled(const Camera& cam, double x, double y, double depth) {
  DepthWindow w = DepthWindow::Around(x, y, 4.0, cam.width(), cam.height());
  w.depth.assign(static_cast<std::size_t>(w.width) * w.height, static_cast<float>(depth));
  return w;
}

TEST(PickingTest, ThePointDrawnAtTheDepthUnderThePointerIsPicked) {
  const Camera cam = Camera::Fit(render::View{}, render::UpAxis::kZ, kBox, 200, 200);
  // Two points on one line of sight (front view: along +y), one a little aside.
  PointSet set;
  const Slot front = set.Add(Eigen::Vector3f(0.1f, -0.5f, 0.2f));
  const Slot back = set.Add(Eigen::Vector3f(0.1f, 0.5f, 0.2f));
  const Slot aside = set.Add(Eigen::Vector3f(0.12f, -0.6f, 0.2f));  // nearer, 2 px away
  const Eigen::Vector2d px = cam.Project(Eigen::Vector3d(0.1, -0.5, 0.2));
  EXPECT_LT((cam.Project(Eigen::Vector3d(0.1, 0.5, 0.2)) - px).norm(), 1e-9);
  // What the depth buffer holds under the pointer decides, not the nearness to the eye.
  const auto pick = [&](double depth) {
    return PickPoint(set, cam, px.x(), px.y(), Filled(cam, px.x(), px.y(), depth), 5.0);
  };
  EXPECT_EQ(pick(cam.DepthOf(Eigen::Vector3d(0.1, -0.5, 0.2))), front);
  EXPECT_EQ(pick(cam.DepthOf(Eigen::Vector3d(0.1, 0.5, 0.2))), back);
  EXPECT_EQ(pick(cam.DepthOf(Eigen::Vector3d(0.12, -0.6, 0.2))), aside);
  // A depth no point has: the front-most one near the pointer.
  EXPECT_EQ(pick(0.3), aside);
  // Nothing drawn: nothing picked.
  EXPECT_FALSE(pick(1.0).has_value());
  // Erased points are not picked.
  ASSERT_TRUE(set.Erase(set.id(front)));
  EXPECT_EQ(pick(cam.DepthOf(Eigen::Vector3d(0.1, -0.5, 0.2))), aside);
  const std::string text = DescribePoint(set, back);
  EXPECT_NE(text.find("\"id\":1"), std::string::npos) << text;
  EXPECT_NE(text.find("\"position\":[0.100000001,0.5,0.200000003]"), std::string::npos) << text;
}

}  // namespace
}  // namespace scanclean::viewer
