#include "server/tools/registry.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using ::testing::HasSubstr;

TEST(RegistryTest, ListsTheToolsWithTheirParameters) {
  const std::vector<ToolInfo>& tools = ListTools();
  ASSERT_EQ(tools.size(), 7u);
  EXPECT_EQ(tools[0].name, "erase");
  EXPECT_EQ(tools[1].name, "normals");
  EXPECT_EQ(tools[2].name, "radii");
  EXPECT_EQ(tools[3].name, "outliers");
  EXPECT_EQ(tools[4].name, "smooth");
  EXPECT_EQ(tools[5].name, "relax");
  EXPECT_EQ(tools[6].name, "spray");
  auto has_param = [](const ToolInfo& info, const std::string& name) {
    for (const ParamInfo& p : info.params) {
      if (p.name == name) return true;
    }
    return false;
  };
  EXPECT_TRUE(has_param(tools[1], "k"));
  EXPECT_TRUE(has_param(tools[1], "viewpoint"));
  EXPECT_TRUE(has_param(tools[2], "scale"));
  EXPECT_TRUE(has_param(tools[3], "skip"));
  EXPECT_TRUE(has_param(tools[3], "percent"));
  for (const ToolInfo& info : tools) {
    EXPECT_TRUE(has_param(info, "scope")) << info.name;
    EXPECT_TRUE(has_param(info, "brush")) << info.name;
    EXPECT_FALSE(info.summary.empty());
  }
}

TEST(RegistryTest, ParsesABrushStep) {
  absl::StatusOr<ToolRequest> r = ParseToolStep("erase brush=box:1,2,3,0.1,0.2,0.3");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->tool, "erase");
  EXPECT_TRUE(r->params.empty());
  EXPECT_EQ(r->scope.kind, ToolScope::Kind::kBrush);
  EXPECT_EQ(r->scope.brush.shape, BrushShape::kBox);
  EXPECT_EQ(r->scope.brush.center, Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(r->scope.brush.half_extents, Eigen::Vector3d(0.1, 0.2, 0.3));
}

TEST(RegistryTest, ParsesToolParametersAndScopes) {
  absl::StatusOr<ToolRequest> r = ParseToolStep("  normals\tk=16 viewpoint=0,0,10  ");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->tool, "normals");
  EXPECT_EQ(r->scope.kind, ToolScope::Kind::kAll);
  EXPECT_EQ(r->params.at("k"), "16");
  EXPECT_EQ(r->params.at("viewpoint"), "0,0,10");

  r = ParseToolStep("erase scope=selection");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->scope.kind, ToolScope::Kind::kSelection);

  r = ParseToolStep("radii k=4 scale=1.5 scope=brush brush=ellipsoid:0,0,0,1,1,1");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->scope.kind, ToolScope::Kind::kBrush);
  EXPECT_EQ(r->scope.brush.shape, BrushShape::kEllipsoid);

  r = MakeToolRequest("erase", {{"brush", "sphere:1,1,1,0.5"}});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->scope.kind, ToolScope::Kind::kBrush);
  EXPECT_EQ(r->scope.brush.half_extents, Eigen::Vector3d(0.5, 0.5, 0.5));
}

void ExpectInvalid(std::string_view step, const std::vector<std::string>& words) {
  absl::StatusOr<ToolRequest> r = ParseToolStep(step);
  ASSERT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << step;
  for (const std::string& w : words) {
    EXPECT_THAT(std::string(r.status().message()), HasSubstr(w)) << step;
  }
}

TEST(RegistryTest, RejectsBadStepsNamingTheCulprit) {
  ExpectInvalid("", {"empty"});
  ExpectInvalid("sharpen amount=1", {"unknown tool", "sharpen", "erase", "spray"});
  ExpectInvalid("normals kk=3", {"unknown parameter", "kk", "viewpoint"});
  ExpectInvalid("normals k=abc", {"k", "[3, 256]"});
  ExpectInvalid("normals k=2", {"k", "[3, 256]"});
  ExpectInvalid("normals k=100000", {"k", "[3, 256]"});
  ExpectInvalid("normals k=3.5", {"k"});
  ExpectInvalid("normals viewpoint=1,2", {"viewpoint", "x,y,z"});
  ExpectInvalid("normals viewpoint=1,2,nan", {"viewpoint"});
  ExpectInvalid("normals k=4 k=5", {"k", "twice"});
  ExpectInvalid("normals k", {"key=value"});
  ExpectInvalid("radii scale=0", {"scale", "(0, 100]"});
  ExpectInvalid("radii scale=-1", {"scale"});
  ExpectInvalid("radii scale=inf", {"scale"});
  ExpectInvalid("radii k=0", {"k", "[1, 256]"});
  ExpectInvalid("radii threads=-1", {"threads"});
  ExpectInvalid("erase scope=everything", {"scope", "all, brush or selection"});
  ExpectInvalid("erase scope=brush", {"brush="});
  ExpectInvalid("erase scope=all brush=box:0,0,0,1,1,1", {"brush", "scope=all"});
  ExpectInvalid("erase brush=box:0,0,0,1,1", {"brush"});
  ExpectInvalid("outliers w_plane=-1", {"w_plane"});
  ExpectInvalid("outliers w_plane=0 w_miniball=0 w_reciprocity=0 w_statistical=0", {"weight"});
  ExpectInvalid("outliers mode=median", {"mode", "linear"});
  ExpectInvalid("outliers threshold=0.5 percent=3", {"percent"});
  ExpectInvalid("outliers percent=101", {"percent"});
  ExpectInvalid("outliers skip=300", {"skip", "[0, 256]"});
}

TEST(RegistryTest, RunToolRejectsUnparsedRequests) {
  testing::ViewFixture f(testing::Lattice(3));
  ToolRequest request;
  request.tool = "normals";
  request.params = {{"k", "1"}};
  EXPECT_EQ(RunTool(request, f.view()).status().code(), absl::StatusCode::kInvalidArgument);
  request.tool = "nope";
  EXPECT_EQ(RunTool(request, f.view()).status().code(), absl::StatusCode::kInvalidArgument);
  request.tool = "erase";
  request.params = {{"scope", "all"}};
  EXPECT_EQ(RunTool(request, f.view()).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(RegistryTest, ResolveScopeKinds) {
  testing::ViewFixture f(testing::Lattice(4));
  f.points.Erase(5);
  f.grid.Build(f.points);
  ToolScope all;
  EXPECT_EQ(ResolveScope(f.view(), all).size(), 63u);
  ToolScope brush;
  brush.kind = ToolScope::Kind::kBrush;
  brush.brush.center = {0, 0, 0};
  brush.brush.half_extents = {1, 1, 1};  // corner: the 8 points with coordinates 0..1
  const std::vector<Slot> in_brush = ResolveScope(f.view(), brush);
  EXPECT_EQ(in_brush.size(), 7u);  // point 5 = (0, 1, 1) is erased
  EXPECT_TRUE(std::is_sorted(in_brush.begin(), in_brush.end()));
  f.selection = Selection({5, 2, 60});
  ToolScope selection;
  selection.kind = ToolScope::Kind::kSelection;
  EXPECT_EQ(ResolveScope(f.view(), selection), (std::vector<Slot>{2, 60}));
}

}  // namespace
}  // namespace scanclean
