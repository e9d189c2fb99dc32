// The viewer's window-free parts: the camera against the software renderer's framing, the
// trackball's invariants, and the script parser.
#include <gtest/gtest.h>

#include <cmath>

#include "client/viewer/call_queue.h"
#include "client/viewer/camera.h"
#include "client/viewer/script.h"

namespace scanclean::viewer {
namespace {

Eigen::Vector2d ToPixel(const Camera& cam, const Eigen::Vector3d& world) {
  const Eigen::Vector4f clip = cam.LocalToClip(Eigen::Vector3d::Zero()) *
                               Eigen::Vector4f(world.x(), world.y(), world.z(), 1.0f);
  return {(clip.x() / clip.w() + 1.0) * 0.5 * cam.width(),
          (1.0 - clip.y() / clip.w()) * 0.5 * cam.height()};
}

// The window depth the GL pipeline gives a world point.
double ToDepth(const Camera& cam, const Eigen::Vector3d& world) {
  const Eigen::Vector4f clip = cam.LocalToClip(Eigen::Vector3d::Zero()) *
                               Eigen::Vector4f(world.x(), world.y(), world.z(), 1.0f);
  return 0.5 * (clip.z() / clip.w() + 1.0);
}

TEST(CameraTest, FitFramesTheBoxAsTheRendererDoes) {
  // A 2 x 2 x 2 box seen from the front in 200 x 100 with a 4 % margin: the height limits,
  // 92 usable pixels for 2 units, so x = +-1 lands at 100 +- 46.
  const Eigen::AlignedBox3d box(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  const Camera cam = Camera::Fit(render::View{}, render::UpAxis::kZ, box, 200, 100);
  EXPECT_NEAR(cam.pixels_per_unit(), 46.0, 1e-9);
  const Eigen::Vector2d right = ToPixel(cam, {1, 0, 0});
  EXPECT_NEAR(right.x(), 146.0, 1e-4);
  EXPECT_NEAR(right.y(), 50.0, 1e-4);
  const Eigen::Vector2d top = ToPixel(cam, {0, 0, 1});  // z up: the top of the image
  EXPECT_NEAR(top.y(), 4.0, 1e-4);
  // y up: world +y is screen up, and front looks from +z.
  const Camera ycam = Camera::Fit(render::View{}, render::UpAxis::kY, box, 200, 100);
  EXPECT_NEAR(ToPixel(ycam, {0, 1, 0}).y(), 4.0, 1e-4);
  EXPECT_LT(ycam.ViewDirection().z(), -0.99);
}

// Perspective: Project, DepthOf and UnprojectDepth agree with the clip matrix the shaders
// use, near things look larger, and a fit keeps every corner of the box in the image.
TEST(CameraTest, PerspectiveAgreesWithItsClipMatrix) {
  const Eigen::AlignedBox3d box(Eigen::Vector3d(-2, -1, 0), Eigen::Vector3d(2, 1, 1.5));
  const Camera cam = Camera::Fit(*render::ParseView("iso"), render::UpAxis::kZ, box, 640, 480,
                                 /*field_of_view=*/40.0);
  ASSERT_TRUE(cam.perspective());
  EXPECT_DOUBLE_EQ(cam.field_of_view(), 40.0);
  for (int c = 0; c < 8; ++c) {
    const Eigen::Vector3d p = box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c));
    const Eigen::Vector2d pixel = cam.Project(p);
    EXPECT_NEAR(pixel.x(), ToPixel(cam, p).x(), 1e-2);
    EXPECT_NEAR(pixel.y(), ToPixel(cam, p).y(), 1e-2);
    EXPECT_NEAR(cam.DepthOf(p), ToDepth(cam, p), 1e-5);
    EXPECT_GT(cam.DepthOf(p), 0.0);
    EXPECT_LT(cam.DepthOf(p), 1.0);
    // In the image, with the 4 % margin (within a pixel).
    EXPECT_GE(pixel.x(), 0.04 * 640 - 1.0);
    EXPECT_LE(pixel.x(), 0.96 * 640 + 1.0);
    EXPECT_GE(pixel.y(), 0.04 * 480 - 1.0);
    EXPECT_LE(pixel.y(), 0.96 * 480 + 1.0);
    const Eigen::Vector3d back = cam.UnprojectDepth(pixel.x(), pixel.y(), cam.DepthOf(p));
    EXPECT_LT((back - p).norm(), 1e-9);
  }
  // Two equal offsets, one nearer the eye: the nearer one is further from the centre.
  const Eigen::Vector3d toward = -cam.ViewDirection();
  const Eigen::Vector3d side = cam.WorldToCamera().row(0).transpose();
  const Eigen::Vector3d centre = box.center();
  const Eigen::Vector2d mid = cam.Project(centre);
  const double near_offset = (cam.Project(centre + toward + 0.5 * side) - mid).norm();
  const double far_offset = (cam.Project(centre - toward + 0.5 * side) - mid).norm();
  EXPECT_GT(near_offset, 1.1 * far_offset);
  // On the target's plane a world length is pixels_per_unit pixels, as the splats size it.
  const double w = (cam.LocalToClip(Eigen::Vector3d::Zero()) *
                    Eigen::Vector4f(centre.x(), centre.y(), centre.z(), 1.0f))
                       .w();
  EXPECT_NEAR(cam.SizeScale() / w, cam.pixels_per_unit(), 1e-4 * cam.pixels_per_unit());
  // Behind the eye: no pixel.
  const Eigen::Vector3d behind = centre + toward * 1e3;
  EXPECT_TRUE(std::isnan(cam.Project(behind).x()));
  // Back to orthographic: the same target plane, drawn at the same scale.
  Camera ortho = cam;
  ortho.SetFieldOfView(0.0);
  EXPECT_FALSE(ortho.perspective());
  EXPECT_LT((ortho.Project(centre) - mid).norm(), 1e-6);
  EXPECT_DOUBLE_EQ(ortho.SizeScale(), ortho.pixels_per_unit());
}

TEST(CameraTest, PerspectiveZoomMovesTowardThePointUnderTheCursor) {
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(3, 1, 2));
  Camera cam = Camera::Fit(*render::ParseView("iso"), render::UpAxis::kZ, box, 640, 480, 60.0);
  const Eigen::Vector3d before = cam.Unproject(100.5, 400.25);
  const Eigen::Vector3d corner(3, 1, 2);
  const Eigen::Vector2d corner_before = cam.Project(corner);
  cam.ZoomAt(100.5, 400.25, 2.0);
  EXPECT_LT((cam.Unproject(100.5, 400.25) - before).norm(), 1e-9);
  const Eigen::Vector2d p = cam.Project(before);
  EXPECT_NEAR(p.x(), 100.5, 1e-6);
  EXPECT_NEAR(p.y(), 400.25, 1e-6);
  EXPECT_GT((cam.Project(corner) - corner_before).norm(), 1.0);  // the rest moved
}

TEST(CameraTest, ZoomKeepsThePointUnderTheCursor) {
  const Eigen::AlignedBox3d box(Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(3, 1, 2));
  Camera cam = Camera::Fit(*render::ParseView("iso"), render::UpAxis::kZ, box, 640, 480);
  const Eigen::Vector3d before = cam.Unproject(100.5, 400.25);
  cam.ZoomAt(100.5, 400.25, 2.5);
  EXPECT_LT((cam.Unproject(100.5, 400.25) - before).norm(), 1e-9);
  EXPECT_GT((cam.Unproject(320, 240) - before).norm(), 1e-3);  // the rest moved
}

TEST(CameraTest, PanMovesTheSceneWithTheCursor) {
  const Eigen::AlignedBox3d box(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  Camera cam = Camera::Fit(render::View{}, render::UpAxis::kZ, box, 200, 200);
  const Eigen::Vector2d p0 = ToPixel(cam, {0.3, 0.2, -0.4});
  cam.Pan(12.0, -7.0);
  const Eigen::Vector2d p1 = ToPixel(cam, {0.3, 0.2, -0.4});
  EXPECT_NEAR(p1.x() - p0.x(), 12.0, 1e-3);
  EXPECT_NEAR(p1.y() - p0.y(), -7.0, 1e-3);
}

TEST(CameraTest, OrbitTurnsAboutTheTargetAndStaysOrthonormal) {
  const Eigen::AlignedBox3d box(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  Camera cam = Camera::Fit(render::View{}, render::UpAxis::kZ, box, 300, 300);
  const Eigen::Vector2d centre = ToPixel(cam, {0, 0, 0});
  for (int i = 0; i < 50; ++i) cam.Orbit(150, 150, 163, 141);
  const Eigen::Matrix3d r = cam.WorldToCamera();
  EXPECT_LT((r * r.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-9);
  EXPECT_NEAR(r.determinant(), 1.0, 1e-9);
  const Eigen::Vector2d after = ToPixel(cam, {0, 0, 0});  // the target stays put
  EXPECT_NEAR(after.x(), centre.x(), 1e-3);
  EXPECT_NEAR(after.y(), centre.y(), 1e-3);
  EXPECT_LT(std::abs(cam.ViewDirection().dot(Eigen::Vector3d(0, 1, 0))), 0.99);  // it turned
  // A horizontal drag turns about the screen's up axis: up stays up.
  Camera flat = Camera::Fit(render::View{}, render::UpAxis::kZ, box, 300, 300);
  const Eigen::Vector3d near_point(0, -1, 0);  // on the side facing the eye (front: from -y)
  const double x0 = ToPixel(flat, near_point).x();
  flat.Orbit(150, 150, 190, 150);
  EXPECT_NEAR(flat.WorldToCamera().row(1).dot(Eigen::Vector3d(0, 0, 1)), 1.0, 1e-9);
  // The surface under the cursor follows it: the near side moves right.
  EXPECT_GT(ToPixel(flat, near_point).x(), x0 + 5.0);
}

TEST(ScriptTest, LinesSkipBlanksAndComments) {
  const std::vector<ScriptLine> lines = ParseScript("# a comment\n\nsize 10x20\n  view  iso \n");
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_EQ(lines[0].number, 3);
  EXPECT_EQ(lines[1].number, 4);
  EXPECT_EQ(lines[1].text, "view  iso");
  EXPECT_EQ(lines[1].words, (std::vector<std::string>{"view", "iso"}));
}

TEST(ScriptTest, StrokeStepsRunFromEndToEnd) {
  const std::vector<ScriptLine> lines =
      ParseScript("stroke erase scope=brush from 0,0,0 to 1,2,3 steps 3");
  absl::StatusOr<StrokeSpec> stroke = ParseStroke(lines[0].words);
  ASSERT_TRUE(stroke.ok()) << stroke.status();
  EXPECT_EQ(stroke->tool, "erase");
  EXPECT_EQ(stroke->params.at("scope"), "brush");
  EXPECT_EQ(stroke->steps, 3);
  EXPECT_EQ(stroke->Center(0), Eigen::Vector3d(0, 0, 0));
  EXPECT_EQ(stroke->Center(1), Eigen::Vector3d(0.5, 1, 1.5));
  EXPECT_EQ(stroke->Center(2), Eigen::Vector3d(1, 2, 3));
  stroke->steps = 1;
  EXPECT_EQ(stroke->Center(0), Eigen::Vector3d(0.5, 1, 1.5));
}

TEST(ScriptTest, DragsRunThroughPixels) {
  absl::StatusOr<DragSpec> drag =
      ParseDrag(ParseScript("drag select-add from 10,20 to 30,60 steps 3")[0].words);
  ASSERT_TRUE(drag.ok()) << drag.status();
  EXPECT_EQ(drag->action, "select-add");
  EXPECT_EQ(drag->Pointer(1), Eigen::Vector2d(20, 40));
  EXPECT_EQ(drag->Pointer(2), Eigen::Vector2d(30, 60));
  for (const char* bad : {"drag erase from 1,2,3 to 4,5 steps 2", "drag erase from 1,2 to 4,5",
                          "stroke erase from 1,2 to 4,5 steps 2"}) {
    EXPECT_FALSE(ParseDrag(ParseScript(bad)[0].words).ok()) << bad;
  }
}

TEST(CallQueueTest, CallsRunInOrderAndReportTheirResults) {
  CallQueue queue;
  std::vector<int> order;
  for (int i = 0; i < 5; ++i) {
    queue.Submit([&order, i] {
      order.push_back(i);
      CallResult r;
      r.version = static_cast<std::uint64_t>(10 + i);
      if (i == 3) r.status = absl::FailedPreconditionError("nothing to undo");
      return r;
    });
  }
  ASSERT_TRUE(queue.WaitIdle(std::chrono::seconds(10)));
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2, 3, 4}));
  const std::vector<CallResult> results = queue.Take();
  ASSERT_EQ(results.size(), 5u);
  EXPECT_EQ(results[4].version, 14u);
  EXPECT_EQ(results[3].status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(queue.Take().empty());
  EXPECT_EQ(queue.pending(), 0u);
}

TEST(ScriptTest, BadStrokesAndParametersAreInvalidArguments) {
  for (const char* bad :
       {"stroke erase from 0,0,0 to 1,1,1 steps 0", "stroke erase from 0,0 to 1,1,1 steps 2",
        "stroke erase from 0,0,0 to 1,1,nan steps 2",
        "stroke erase oops from 0,0,0 to 1,1,1 steps 2", "stroke erase from 0,0,0 steps 2"}) {
    EXPECT_EQ(ParseStroke(ParseScript(bad)[0].words).status().code(),
              absl::StatusCode::kInvalidArgument)
        << bad;
  }
  EXPECT_FALSE(ParseParams({"tool", "x", "=1"}, 2).ok());
  EXPECT_EQ(ParseParams({"tool", "x", "k=1", "w=a=b"}, 2)->at("w"), "a=b");
}

}  // namespace
}  // namespace scanclean::viewer
