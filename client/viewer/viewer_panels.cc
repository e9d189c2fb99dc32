// The viewer's ImGui panels: the tool panels generated from ListTools, the outlier panel of
// Fig. 5, the brush and presence panels, the status bar, and the markers drawn over the splats.
#include <algorithm>
#include <cmath>
#include <iterator>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/viewer/viewer_app.h"
#include "client/viewer/viewer_look.h"
#include "imgui.h"

namespace scanclean::viewer {

void ViewerApp::DrawFields(ToolForm& form, const std::vector<std::string>& skip) {
  for (ToolForm::Field& f : form.fields()) {
    const v1::ToolParam& p = f.param;
    if (IsScopeParam(p) && p.type() != v1::PARAM_TYPE_BRUSH) continue;
    if (std::find(skip.begin(), skip.end(), p.name()) != skip.end()) continue;
    ImGui::PushID(p.name().c_str());
    const char* label = p.name().c_str();
    std::optional<std::string> set;
    switch (p.type()) {
      case v1::PARAM_TYPE_INT: {
        int v = static_cast<int>(std::lround(ToolForm::Number(f, 1.0)));
        const bool bounded = p.has_min() && p.has_max() && p.max() - p.min() <= 4096;
        if (bounded
                ? ImGui::SliderInt(label, &v, static_cast<int>(p.min()), static_cast<int>(p.max()))
                : ImGui::InputInt(label, &v)) {
          set = absl::StrCat(std::lround(ToolForm::Clamp(p, v, 1.0)));
        }
        break;
      }
      case v1::PARAM_TYPE_REAL: {
        double v = ToolForm::Number(f, 1e-6);
        const double lo = p.has_min() ? p.min() : 0.0, hi = p.has_max() ? p.max() : 0.0;
        const bool bounded = p.has_min() && p.has_max();
        if (bounded ? ImGui::SliderScalar(label, ImGuiDataType_Double, &v, &lo, &hi, "%.4g")
                    : ImGui::InputDouble(label, &v, 0.0, 0.0, "%.6g")) {
          set = absl::StrFormat("%.9g", ToolForm::Clamp(p, v, 1e-6));
        }
        break;
      }
      case v1::PARAM_TYPE_BOOL: {
        bool v = f.value == "1" || f.value == "true";
        if (ImGui::Checkbox(label, &v)) set.emplace(v ? "1" : "0");
        break;
      }
      case v1::PARAM_TYPE_CHOICE: {
        int current = 0;
        std::vector<const char*> names;
        for (int i = 0; i < p.choices_size(); ++i) {
          names.push_back(p.choices(i).c_str());
          if (p.choices(i) == f.value) current = i;
        }
        if (ImGui::Combo(label, &current, names.data(), static_cast<int>(names.size()))) {
          set = p.choices(current);
        }
        break;
      }
      case v1::PARAM_TYPE_VECTOR3: {
        double v[3] = {0.0, 0.0, 0.0};
        absl::StatusOr<Eigen::Vector3d> parsed = ParsePoint(f.value);
        if (parsed.ok()) {
          for (int i = 0; i < 3; ++i) v[i] = (*parsed)[i];
        }
        if (ImGui::InputScalarN(label, ImGuiDataType_Double, v, 3, nullptr, nullptr, "%.6g")) {
          set = absl::StrFormat("%.9g,%.9g,%.9g", v[0], v[1], v[2]);
        }
        break;
      }
      case v1::PARAM_TYPE_SEED: {
        std::uint64_t v = 0;
        if (!absl::SimpleAtoi(f.value, &v)) v = 0;
        if (ImGui::InputScalar(label, ImGuiDataType_U64, &v)) set = absl::StrCat(v);
        break;
      }
      case v1::PARAM_TYPE_BRUSH:
        if (!IsScopeParam(p) && ImGui::Button(absl::StrCat(p.name(), ": the brush").c_str())) {
          set = FormatBrush(brush_);
        }
        break;
      default:
        ImGui::TextDisabled("%s", label);
        break;
    }
    if (set.has_value()) form.Set(p.name(), *set).IgnoreError();  // a field of this form
    if (f.given) {
      ImGui::SameLine();
      if (ImGui::SmallButton("default")) form.Reset(p.name());
    } else if (p.auto_default()) {
      ImGui::SameLine();
      ImGui::TextDisabled("auto");
    }
    if (ImGui::IsItemHovered() || ImGui::IsItemActive()) {
      ImGui::SetTooltip("%s%s%s (default %s)", p.help().c_str(), p.unit().empty() ? "" : ", ",
                        p.unit().c_str(),
                        p.default_value().empty() ? "unset" : p.default_value().c_str());
    }
    ImGui::PopID();
  }
}

void ViewerApp::DrawRunning() {
  if (run_ == nullptr) return;
  const std::string label =
      run_->stage.empty() ? run_->tool : absl::StrCat(run_->tool, ": ", run_->stage);
  ImGui::ProgressBar(static_cast<float>(run_->fraction), ImVec2(-1, 0), label.c_str());
  if (!run_->cancelled && ImGui::Button("cancel")) {
    run_->cancelled = true;
    run_->edits->Cancel();
  }
}

void ViewerApp::DrawToolPanels() {
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("tools")) return;
  ImGui::Combo("scope", &panel_scope_, kPanelScopes, static_cast<int>(std::size(kPanelScopes)));
  for (ToolForm& form : forms_) {
    if (form.name() == "outliers") continue;  // the outlier panel
    if (open_panels_) ImGui::SetNextItemOpen(true);
    if (!ImGui::TreeNode(form.name().c_str())) continue;
    ImGui::TextWrapped("%s", form.summary().c_str());
    DrawFields(form, {});
    if (run_ == nullptr && ImGui::Button("apply")) {
      if (absl::Status s = StartTool(form.name(), form.Params(), PanelScope()); !s.ok()) {
        status_line_ = s.ToString();
      }
    }
    ImGui::TreePop();
  }
}

void ViewerApp::DrawOutlierPanel() {
  ToolForm* form = FormOf("outliers");
  if (form == nullptr) return;
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("outliers")) return;
  if (ImGui::Checkbox("preview", &preview_on_)) {
    if (preview_on_) RequestPreview();
    UpdatePreview(true);
  }
  DrawFields(*form, {"threshold", "percent"});
  int by = outlier_cut_.by_percent ? 1 : 0;
  if (ImGui::RadioButton("threshold", &by, 0) || ImGui::RadioButton("percent", &by, 1)) {
    outlier_cut_.by_percent = by == 1;
    outlier_cut_.value = outlier_cut_.by_percent ? 1.0 : SnapThreshold(OutlierCut{}.value);
  }
  double v = outlier_cut_.value;
  const double lo = 0.0, hi = outlier_cut_.by_percent ? 100.0 : 1.0;
  if (ImGui::SliderScalar("cut", ImGuiDataType_Double, &v, &lo, &hi, "%.4f")) {
    outlier_cut_.value = outlier_cut_.by_percent ? v : SnapThreshold(v);
  }
  if (preview_on_) {
    // Scores again when the criteria's parameters or the session changed (cheap while the
    // server's cache holds them); the cut alone only recomputes the red points here.
    if (preview_calls_.pending() == 0 &&
        (PreviewParams() != preview_params_ || preview_asked_version_ < shown_version_)) {
      RequestPreview();
    }
    if (preview_.has_value()) {
      ImGui::Text("%zu of %zu points red", preview_ids_.size(), preview_->ids.size());
    } else {
      ImGui::TextDisabled("scoring...");
    }
  }
  if (run_ == nullptr && ImGui::Button("remove the red points")) {
    client::SessionHandle::Params params = PreviewParams();
    params[outlier_cut_.key()] = outlier_cut_.FormatValue();
    if (absl::Status s = StartTool("outliers", params, PanelScope()); !s.ok()) {
      status_line_ = s.ToString();
    }
  }
}

void ViewerApp::DrawMarkers() {
  if (picked_.has_value() && watch_ != nullptr) {
    // A small box around the picked point, 4 pixels either side.
    watch_->WithReplica([&](const client::Replica& r) {
      const Slot s = r.points().SlotOf(*picked_);
      if (s == kNoSlot) return;
      Brush marker;
      marker.center = r.points().ToWorld(r.points().positions()[s]);
      marker.half_extents = Eigen::Vector3d::Constant(4.0 / camera_.pixels_per_unit());
      overlay_->Draw(camera_, AlignToView(marker, camera_), kPickedMarker);
    });
  }
  for (const Brush& b : OthersBrushes()) overlay_->Draw(camera_, b, kOthersBrush);
}

void ViewerApp::DrawPresencePanel() {
  if (watch_ == nullptr) return;
  const std::vector<v1::ClientPresence> present = watch_->presence();
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader(absl::StrFormat("present (%d)###present", present.size()).c_str())) {
    return;
  }
  ImGui::Text("you are %s", presence_label_.c_str());
  for (const v1::ClientPresence& p : present) {
    const bool me = p.client() == client_name_;
    ImGui::BulletText("%s%s%s", p.label().c_str(), me ? " (you)" : "",
                      p.has_brush() ? ", brushing" : "");
  }
}

void ViewerApp::DrawUi() {
  ImGui::SetNextWindowPos(ImVec2(8, 8), ImGuiCond_FirstUseEver);
  ImGui::SetNextWindowSize(ImVec2(300, 0), ImGuiCond_FirstUseEver);
  ImGui::Begin("scanclean");
  if (session_.has_value()) {
    ImGui::Text("session %s", session_->name().c_str());
    ImGui::Text("version %llu, %zu points (%zu drawn)",
                static_cast<unsigned long long>(shown_version_), splats_->live_points(),
                splats_->drawn_points());
  } else {
    ImGui::TextUnformatted("no session");
  }
  ImGui::Text("frame %.1f ms", frame_ms_);
  static const char* kColorings[] = {"auto", "rgb", "normal", "height", "selection"};
  static int coloring = 0;
  if (ImGui::Combo("colour", &coloring, kColorings, IM_ARRAYSIZE(kColorings))) {
    absl::StatusOr<render::ColorBy> c = render::ParseColorBy(kColorings[coloring]);
    if (c.ok()) {
      style_.color_by = *c;
      style_dirty_ = true;
    }
  }
  int budget_k = static_cast<int>(style_.point_budget / 1000);
  if (ImGui::SliderInt("budget (k)", &budget_k, 10, 4000)) {
    style_.point_budget = static_cast<std::size_t>(budget_k) * 1000;
    style_dirty_ = true;
  }
  bool perspective = camera_.perspective();
  if (ImGui::Checkbox("perspective (P)", &perspective)) SetPerspective(perspective);
  if (perspective) {
    ImGui::SameLine();
    float fov = static_cast<float>(perspective_fov_);
    ImGui::SetNextItemWidth(120);
    if (ImGui::SliderFloat("field of view", &fov, 5.0f, 120.0f, "%.0f deg")) {
      perspective_fov_ = fov;
      SetPerspective(true);
    }
  }
  if (ImGui::Button("fit (F)")) FitCamera();
  ImGui::SameLine();
  for (const char* v : {"front", "top", "iso"}) {
    ImGui::SameLine();
    if (ImGui::Button(v)) {
      view_ = *render::ParseView(v);
      FitCamera();
    }
  }
  if (picked_.has_value()) {
    ImGui::TextWrapped("picked: %s", picked_text_.c_str());
    if (ImGui::SmallButton("forget")) picked_.reset();
  } else {
    ImGui::TextDisabled("click a point to see what it holds");
  }
  DrawBrushPanel();
  DrawPresencePanel();
  DrawOutlierPanel();
  DrawToolPanels();
  DrawRunning();
  if (!status_line_.empty()) ImGui::TextWrapped("%s", status_line_.c_str());
  ImGui::TextDisabled("left: orbit, right/middle: pan, wheel: zoom, shift+wheel: field of view");
  ImGui::End();
}

void ViewerApp::DrawBrushPanel() {
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("brush", ImGuiTreeNodeFlags_DefaultOpen)) return;
  ImGui::Checkbox("brush mode (B)", &brush_mode_);
  ImGui::SameLine();
  ImGui::Checkbox("on surface (S)", &follow_surface_);
  EnsureBrush();
  int shape = brush_.shape == BrushShape::kBox ? 0 : 1;
  if (ImGui::Combo("shape (Tab)", &shape, "box\0ellipsoid\0")) {
    brush_.shape = shape == 0 ? BrushShape::kBox : BrushShape::kEllipsoid;
  }
  float extents[3] = {static_cast<float>(brush_.half_extents.x()),
                      static_cast<float>(brush_.half_extents.y()),
                      static_cast<float>(brush_.half_extents.z())};
  const float largest = std::max({extents[0], extents[1], extents[2]});
  if (ImGui::DragFloat3("half extents", extents, 0.01f * largest, 1e-9f, 1e9f, "%.4g")) {
    for (int i = 0; i < 3; ++i) brush_.half_extents[i] = std::max(1e-9, double{extents[i]});
  }
  if (ImGui::Button("face the view (V)")) brush_ = AlignToView(brush_, camera_);
  if (!stroke_actions_.empty()) {
    std::vector<const char*> names;
    for (const std::string& a : stroke_actions_) names.push_back(a.c_str());
    ImGui::Combo("drag does", &stroke_action_, names.data(), static_cast<int>(names.size()));
    ImGui::TextDisabled("(with the parameters of its tool panel)");
  }
  ImGui::Text("selection: %zu points", selection_.size());
  if (ImGui::Button("add")) QueueSelect(client::SelectAction::kAdd, brush_);
  ImGui::SameLine();
  if (ImGui::Button("subtract")) QueueSelect(client::SelectAction::kSubtract, brush_);
  ImGui::SameLine();
  if (ImGui::Button("clear")) QueueSelect(client::SelectAction::kClear, brush_);
  ImGui::SameLine();
  if (ImGui::Button("invert")) QueueSelect(client::SelectAction::kInvert, brush_);
  if (ImGui::Button("erase selection (Del)") && session_.has_value()) {
    if (absl::Status s = ApplyTool("erase", {}, client::Scope::Selected()); !s.ok()) {
      status_line_ = s.ToString();
    }
  }
  if (ImGui::Button("undo (Ctrl+Z)")) QueueUndo(false);
  ImGui::SameLine();
  if (ImGui::Button("redo (Ctrl+Y)")) QueueUndo(true);
  ImGui::TextDisabled("brush mode: left drag applies, Ctrl+left orbits, Alt+wheel or [ ] size,");
  ImGui::TextDisabled(", . depth, Q E turn, R T tilt");
}

}  // namespace scanclean::viewer
