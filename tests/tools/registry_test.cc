#include "server/tools/registry.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>

#include "absl/strings/str_cat.h"
#include "server/tools/spray.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using ::testing::HasSubstr;

TEST(RegistryTest, ListsTheToolsWithTheirParameters) {
  const std::vector<ToolInfo>& tools = ListTools();
  ASSERT_EQ(tools.size(), 8u);
  EXPECT_EQ(tools[0].name, "erase");
  EXPECT_EQ(tools[1].name, "normals");
  EXPECT_EQ(tools[2].name, "radii");
  EXPECT_EQ(tools[3].name, "outliers");
  EXPECT_EQ(tools[4].name, "smooth");
  EXPECT_EQ(tools[5].name, "relax");
  EXPECT_EQ(tools[6].name, "spray");
  EXPECT_EQ(tools[7].name, "fill-holes");
  auto has_param = [](const ToolInfo& info, const std::string& name) {
    for (const OptionInfo& p : info.params) {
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
  ExpectInvalid("normals h=1", {"unknown parameter", "h", "scope", "brush"});
  ExpectInvalid("smooth h=-1", {"smooth", "h", ">= 0 or auto"});
  ExpectInvalid("smooth h=autox", {"h"});
  ExpectInvalid("smooth shrink=2", {"shrink", "0 or 1"});
  ExpectInvalid("outliers threshold=1.5", {"threshold", "[0, 1]"});
  ExpectInvalid("outliers percent=auto", {"percent", "[0, 100]"});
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

const OptionInfo* FindParam(const std::string& tool, const std::string& key) {
  for (const ToolInfo& info : ListTools()) {
    if (info.name != tool) continue;
    for (const OptionInfo& p : info.params) {
      if (p.name == key) return &p;
    }
  }
  return nullptr;
}

// The defaults ListTools advertises are the options structs' own, key by key.
TEST(RegistryTest, AdvertisedDefaultsAreTheStructDefaults) {
  const OptionInfo* h_scale = FindParam("spray", "h_scale");
  ASSERT_NE(h_scale, nullptr);
  EXPECT_EQ(h_scale->default_value, FormatOptionNumber(SprayOptions{}.mls.h_scale));
  EXPECT_EQ(h_scale->default_value, "2.5");
  const OptionInfo* cutoff = FindParam("smooth", "cutoff");
  ASSERT_NE(cutoff, nullptr);
  EXPECT_EQ(cutoff->default_value, "2");
  EXPECT_EQ(FindParam("relax", "cutoff"), nullptr);  // relax and spray keep the MLS cutoff
  const OptionInfo* h = FindParam("smooth", "h");
  ASSERT_NE(h, nullptr);
  EXPECT_EQ(h->default_value, "auto");
  EXPECT_TRUE(h->auto_default);
  ASSERT_TRUE(h->min.has_value());
  EXPECT_EQ(*h->min, 0.0);
  EXPECT_EQ(h->unit, "world units");
  const OptionInfo* percent = FindParam("outliers", "percent");
  ASSERT_NE(percent, nullptr);
  EXPECT_EQ(percent->default_value, "");  // off unless given
  EXPECT_FALSE(percent->auto_default);
  const OptionInfo* mode = FindParam("outliers", "mode");
  ASSERT_NE(mode, nullptr);
  EXPECT_EQ(mode->type, OptionType::kChoice);
  EXPECT_EQ(mode->default_value, "max");
  EXPECT_EQ(mode->choices, (std::vector<std::string>{"linear", "max"}));
}

// For every tool and option: key=<advertised default> runs with exactly the defaults, and
// the advertised default is the value a request without the key runs with.
TEST(RegistryTest, EveryAdvertisedDefaultParsesToTheDefault) {
  for (const ToolInfo& tool : ListTools()) {
    const absl::StatusOr<ToolParams> defaults = EffectiveToolParams(tool.name, {});
    ASSERT_TRUE(defaults.ok()) << tool.name << ": " << defaults.status();
    std::size_t options = 0;
    for (const OptionInfo& p : tool.params) {
      if (IsScopeKey(p.name)) continue;
      ++options;
      ASSERT_TRUE(defaults->contains(p.name)) << tool.name << " " << p.name;
      EXPECT_EQ(defaults->at(p.name), p.default_value) << tool.name << " " << p.name;
      EXPECT_EQ(p.auto_default, p.default_value == "auto") << tool.name << " " << p.name;
      if (p.default_value.empty()) continue;  // off unless given
      const absl::StatusOr<ToolParams> parsed =
          EffectiveToolParams(tool.name, {{p.name, p.default_value}});
      ASSERT_TRUE(parsed.ok()) << tool.name << " " << p.name << "=" << p.default_value << ": "
                               << parsed.status();
      EXPECT_EQ(*parsed, *defaults) << tool.name << " " << p.name << "=" << p.default_value;
    }
    EXPECT_EQ(options, defaults->size()) << tool.name;
  }
}

// For every declared bound: a closed end is accepted, an open end is not, and just outside is
// refused; just inside an open end is accepted.
TEST(RegistryTest, EveryDeclaredRangeAcceptsItsEndsAndRejectsJustOutside) {
  std::size_t bounds = 0;
  for (const ToolInfo& tool : ListTools()) {
    for (const OptionInfo& p : tool.params) {
      const bool integer =
          p.type == OptionType::kInt || p.type == OptionType::kBool || p.type == OptionType::kSeed;
      if (IsScopeKey(p.name) || (!integer && p.type != OptionType::kReal)) continue;
      auto accepts = [&](double v) {
        const std::string text =
            integer ? absl::StrCat(static_cast<std::int64_t>(v)) : FormatOptionNumber(v);
        return EffectiveToolParams(tool.name, {{p.name, text}}).ok();
      };
      auto step = [&](double end) { return integer ? 1.0 : 1e-6 * std::max(1.0, std::fabs(end)); };
      const std::string what = absl::StrCat(tool.name, " ", p.name);
      if (p.min.has_value()) {
        ++bounds;
        EXPECT_FALSE(accepts(*p.min - step(*p.min))) << what << " below " << *p.min;
        EXPECT_EQ(accepts(*p.min), !p.min_exclusive) << what << " at " << *p.min;
        EXPECT_TRUE(accepts(*p.min + step(*p.min))) << what << " above " << *p.min;
      }
      if (p.max.has_value()) {
        ++bounds;
        EXPECT_FALSE(accepts(*p.max + step(*p.max))) << what << " above " << *p.max;
        EXPECT_EQ(accepts(*p.max), !p.max_exclusive) << what << " at " << *p.max;
        EXPECT_TRUE(accepts(*p.max - step(*p.max))) << what << " below " << *p.max;
      }
    }
  }
  EXPECT_GT(bounds, 40u);
}

TEST(RegistryTest, EveryToolRefusesUnknownKeys) {
  for (const ToolInfo& tool : ListTools()) {
    for (const ToolParams& params :
         {ToolParams{{"no_such_key", "1"}}, ToolParams{{"K", "16"}}, ToolParams{{"", "1"}}}) {
      const absl::StatusOr<ToolParams> parsed = EffectiveToolParams(tool.name, params);
      ASSERT_EQ(parsed.status().code(), absl::StatusCode::kInvalidArgument) << tool.name;
      EXPECT_THAT(std::string(parsed.status().message()), HasSubstr(tool.name));
      EXPECT_THAT(std::string(parsed.status().message()), HasSubstr("unknown parameter"));
      absl::StatusOr<ToolRequest> request = MakeToolRequest(tool.name, params);
      EXPECT_EQ(request.status().code(), absl::StatusCode::kInvalidArgument) << tool.name;
    }
  }
}

// `auto` is a value of the options whose default is chosen from the data, and only of those.
TEST(RegistryTest, AutoIsAcceptedWhereTheDefaultIsAuto) {
  for (const ToolInfo& tool : ListTools()) {
    for (const OptionInfo& p : tool.params) {
      if (IsScopeKey(p.name)) continue;
      EXPECT_EQ(EffectiveToolParams(tool.name, {{p.name, "auto"}}).ok(), p.auto_default)
          << tool.name << " " << p.name;
    }
  }
  // Explicit values win over auto, and h=0 still means auto.
  absl::StatusOr<ToolParams> smooth = EffectiveToolParams("smooth", {{"h", "0.25"}});
  ASSERT_TRUE(smooth.ok());
  EXPECT_EQ(smooth->at("h"), "0.25");
  smooth = EffectiveToolParams("smooth", {{"h", "0"}});
  ASSERT_TRUE(smooth.ok());
  EXPECT_EQ(smooth->at("h"), "auto");
}

TEST(RegistryTest, ScopePoliciesAreListedAndEnforced) {
  const OptionInfo* erase_scope = FindParam("erase", "scope");
  ASSERT_NE(erase_scope, nullptr);
  EXPECT_TRUE(erase_scope->required);
  EXPECT_EQ(erase_scope->default_value, "");
  const OptionInfo* spray_scope = FindParam("spray", "scope");
  ASSERT_NE(spray_scope, nullptr);
  EXPECT_EQ(spray_scope->default_value, "brush");
  EXPECT_EQ(spray_scope->choices, (std::vector<std::string>{"brush"}));
  const OptionInfo* spray_brush = FindParam("spray", "brush");
  ASSERT_NE(spray_brush, nullptr);
  EXPECT_TRUE(spray_brush->required);
  EXPECT_EQ(FindParam("normals", "scope")->default_value, "all");
  EXPECT_FALSE(FindParam("outliers", "scope")->required);

  // A destructive tool with no scope refuses; scope=all given explicitly runs.
  ExpectInvalid("erase", {"erase", "no scope", "scope=all", "scope=selection"});
  ExpectInvalid("spray", {"spray", "brush"});
  ExpectInvalid("spray scope=selection", {"spray", "brush", "scope=selection"});
  EXPECT_TRUE(ParseToolStep("erase scope=all").ok());
  EXPECT_TRUE(ParseToolStep("erase scope=selection").ok());
  absl::StatusOr<ToolRequest> implicit = ParseToolStep("normals");
  ASSERT_TRUE(implicit.ok());
  EXPECT_TRUE(implicit->scope.implicit);
  EXPECT_EQ(implicit->scope.kind, ToolScope::Kind::kAll);
  // A scope from elsewhere (the wire's scope field) counts as named, but not beside scope keys.
  EXPECT_TRUE(MakeToolRequest("erase", {}, ToolScope{}).ok());  // kind kAll, not implicit
  EXPECT_EQ(MakeToolRequest("erase", {{"scope", "all"}}, ToolScope{}).status().code(),
            absl::StatusCode::kInvalidArgument);

  // RunTool enforces the policy too, whoever built the request.
  testing::ViewFixture f(testing::Lattice(3));
  ToolRequest request;
  request.tool = "erase";
  request.scope.implicit = true;
  absl::StatusOr<Edit> edit = RunTool(request, f.view());
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kInvalidArgument);
  request.scope.implicit = false;
  edit = RunTool(request, f.view());
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(edit->removed.size(), 27u);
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
