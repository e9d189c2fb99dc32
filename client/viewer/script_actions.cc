// The script actions of `scanclean-viewer --script` (docs/viewer.md): one member function per
// action, and the table that names them.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iterator>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/viewer/viewer_app.h"
#include "client/viewer/viewer_look.h"

namespace scanclean::viewer {
namespace {

absl::Status NeedWords(const ScriptLine& line, std::size_t count, const char* usage) {
  if (line.words.size() != count) {
    return absl::InvalidArgumentError(absl::StrCat("expected '", usage, "'"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status ViewerApp::ActionConnect(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 3, "connect HOST:PORT SESSION"); !s.ok()) return s;
  return Connect(w[1], w[2]);
}

absl::Status ViewerApp::ActionOpen(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "open FILE"); !s.ok()) return s;
  return Open(w[1]);
}

absl::Status ViewerApp::ActionSize(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "size WxH"); !s.ok()) return s;
  absl::StatusOr<std::pair<int, int>> size = render::ParseSize(w[1]);
  if (!size.ok()) return size.status();
  camera_.Resize(size->first, size->second);
  if (camera_fitted_) FitCamera();
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionView(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "view front|back|left|right|top|bottom|iso|AZ,EL");
      !s.ok()) {
    return s;
  }
  absl::StatusOr<render::View> view = render::ParseView(w[1]);
  if (!view.ok()) return view.status();
  view_ = *view;
  if (absl::Status s = Sync(); !s.ok()) return s;
  FitCamera();
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionProjection(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  constexpr char kUsage[] = "projection orthographic|perspective [DEGREES]";
  if (w.size() < 2 || w.size() > 3 || (w[1] != "orthographic" && w[1] != "perspective") ||
      (w[1] == "orthographic" && w.size() == 3)) {
    return absl::InvalidArgumentError(absl::StrCat("usage: ", kUsage));
  }
  if (w.size() == 3) {
    double degrees = 0.0;
    if (!absl::SimpleAtod(w[2], &degrees) || !(degrees >= 5.0 && degrees <= 120.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("projection: the field of view must be 5 to 120 degrees, not '", w[2], "'"));
    }
    perspective_fov_ = degrees;
  }
  SetPerspective(w[1] == "perspective");
  if (camera_fitted_) FitCamera();
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionUp(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "up z|y"); !s.ok()) return s;
  absl::StatusOr<render::UpAxis> up = render::ParseUpAxis(w[1]);
  if (!up.ok()) return up.status();
  style_.up = *up;
  style_dirty_ = true;
  if (camera_fitted_) FitCamera();
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionColor(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "color rgb|normal|height|attribute:NAME|..."); !s.ok()) {
    return s;
  }
  absl::StatusOr<render::ColorBy> color = render::ParseColorBy(w[1]);
  if (!color.ok()) return color.status();
  style_.color_by = *color;
  style_dirty_ = true;
  if (watch_ == nullptr) return absl::OkStatus();
  return Sync();
}

absl::Status ViewerApp::ActionBudget(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  std::size_t budget = 0;
  if (w.size() != 2 || !absl::SimpleAtoi(w[1], &budget) || budget < 1) {
    return absl::InvalidArgumentError("expected 'budget N' with N >= 1 points");
  }
  style_.point_budget = budget;
  style_dirty_ = true;
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionBrush(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "brush box:...|ellipsoid:..."); !s.ok()) return s;
  absl::StatusOr<Brush> brush = ParseBrush(w[1]);
  if (!brush.ok()) return brush.status();
  brush_ = *brush;
  brush_given_ = true;
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionFollow(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (w.size() != 2 || (w[1] != "surface" && w[1] != "free")) {
    return absl::InvalidArgumentError("expected 'follow surface|free'");
  }
  follow_surface_ = w[1] == "surface";
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionPointer(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "pointer X,Y"); !s.ok()) return s;
  absl::StatusOr<Eigen::Vector2d> px = ParsePixel(w[1]);
  if (!px.ok()) return px.status();
  if (absl::Status s = Sync(); !s.ok()) return s;
  absl::StatusOr<DepthWindow> depth = PointerDepth(px->x(), px->y());
  if (!depth.ok()) return depth.status();
  const Placement p = MoveBrushTo(px->x(), px->y(), *depth);
  absl::PrintF("{\"pointer\":[%g,%g],\"center\":%s,\"on_surface\":%s}\n", px->x(), px->y(),
               FormatPoint(p.center), p.on_surface ? "true" : "false");
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionDrag(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  absl::StatusOr<DragSpec> drag = ParseDrag(w);
  if (!drag.ok()) return drag.status();
  if (absl::Status s = Sync(); !s.ok()) return s;
  // The pointer's depth comes from the picture as it was when the button went down: the
  // script does not wait for answers in between (on screen, the picture follows them).
  for (int i = 0; i < drag->steps; ++i) {
    const Eigen::Vector2d px = drag->Pointer(i);
    absl::StatusOr<DepthWindow> depth = PointerDepth(px.x(), px.y());
    if (!depth.ok()) return depth.status();
    absl::Status s = i == 0 ? BeginStroke(drag->action, drag->params, px.x(), px.y(), *depth)
                            : ContinueStroke(px.x(), px.y(), *depth);
    if (!s.ok()) return s;
  }
  const std::vector<Eigen::Vector3d> centres = stroke_->centres;
  stroke_->released = true;
  if (absl::Status s = FinishStroke(); !s.ok()) return s;
  if (absl::Status s = Sync(); !s.ok()) return s;
  std::vector<std::string> out;
  for (const Eigen::Vector3d& c : centres) out.push_back(FormatPoint(c));
  absl::PrintF("{\"drag\":\"%s\",\"brush\":\"%s\",\"centers\":[%s]}\n", drag->action,
               FormatBrush(brush_), absl::StrJoin(out, ","));
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionSelect(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  static const std::map<std::string, client::SelectAction> kActions = {
      {"add", client::SelectAction::kAdd},
      {"subtract", client::SelectAction::kSubtract},
      {"clear", client::SelectAction::kClear},
      {"invert", client::SelectAction::kInvert}};
  auto it = w.size() == 2 ? kActions.find(w[1]) : kActions.end();
  if (it == kActions.end()) {
    return absl::InvalidArgumentError("expected 'select add|subtract|clear|invert'");
  }
  if (absl::Status s = Sync(); !s.ok()) return s;
  EnsureBrush();
  QueueSelect(it->second, brush_);
  if (absl::Status s = Sync(); !s.ok()) return s;
  absl::PrintF("{\"select\":\"%s\",\"shown\":%d,\"server\":\"%s\"}\n", w[1], selection_.size(),
               status_line_);
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionSlider(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (w.size() < 3 || w[1] != "outliers") {
    return absl::InvalidArgumentError(
        "expected 'slider outliers percent=P|threshold=T [key=value...]'");
  }
  absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
  if (!params.ok()) return params.status();
  ToolForm* form = FormOf("outliers");
  if (form == nullptr) return absl::FailedPreconditionError("the server has no outliers tool");
  OutlierCut cut;
  int cuts = 0;
  for (const auto& [key, value] : *params) {
    if (key == "percent" || key == "threshold") {
      double v = 0.0;
      if (!absl::SimpleAtod(value, &v) || !(v >= 0.0) || v > (key == "percent" ? 100.0 : 1.0)) {
        return absl::InvalidArgumentError(absl::StrCat(
            key, "=", value, ": expected a number in [0, ", key == "percent" ? "100" : "1", "]"));
      }
      cut.by_percent = key == "percent";
      cut.value = cut.by_percent ? v : SnapThreshold(v);
      ++cuts;
    } else if (absl::Status s = form->Set(key, value); !s.ok()) {
      return s;
    }
  }
  if (cuts != 1) return absl::InvalidArgumentError("expected one of percent=P or threshold=T");
  if (absl::Status s = Sync(); !s.ok()) return s;
  outlier_cut_ = cut;
  preview_on_ = true;
  RequestPreview();
  if (!preview_calls_.WaitIdle(options_.wait_timeout)) {
    return absl::DeadlineExceededError("the outlier scores did not come in time");
  }
  UpdatePreview(true);
  if (!preview_.has_value()) return absl::UnavailableError(status_line_);
  if (absl::Status s = Refresh(false); !s.ok()) return s;
  std::vector<std::string> ids;
  for (PointId id : preview_ids_) ids.push_back(absl::StrCat(id));
  absl::PrintF(
      "{\"slider\":\"outliers\",\"%s\":%s,\"version\":%d,\"scored\":%d,"
      "\"would_remove\":%d,\"ids\":[%s]}\n",
      cut.key(), cut.FormatValue(), preview_->version, preview_->ids.size(), preview_->would_remove,
      absl::StrJoin(ids, ","));
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionRun(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (w.size() < 2) return absl::InvalidArgumentError("expected 'run TOOL [key=value...]'");
  absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
  if (!params.ok()) return params.status();
  // The watch must be live first: its progress events are what the run reports, and a
  // snapshot asked for while a long tool runs may wait for it.
  if (absl::Status s = Sync(); !s.ok()) return s;
  return StartTool(w[1], *params, PanelScope());
}

absl::Status ViewerApp::ActionScope(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  for (int i = 0; w.size() == 2 && i < static_cast<int>(std::size(kPanelScopes)); ++i) {
    if (w[1] == kPanelScopes[i]) {
      panel_scope_ = i;
      return absl::OkStatus();
    }
  }
  return absl::InvalidArgumentError("expected 'scope all|selection|brush'");
}

absl::Status ViewerApp::ActionWaitProgress(const ScriptLine& line, bool* quit) {
  if (absl::Status s = NeedWords(line, 1, "wait-progress"); !s.ok()) return s;
  const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
  while (run_ != nullptr && run_->fraction <= 0.0) {
    if (std::optional<absl::Status> done = PollTool(); done.has_value()) {
      return absl::FailedPreconditionError("the tool finished before reporting progress");
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return absl::DeadlineExceededError("no progress reported in time");
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  if (run_ == nullptr) return absl::FailedPreconditionError("no tool is running");
  absl::PrintF("{\"progress\":%.3f,\"stage\":\"%s\"}\n", run_->fraction, run_->stage);
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionCancel(const ScriptLine& line, bool* quit) {
  if (absl::Status s = NeedWords(line, 1, "cancel"); !s.ok()) return s;
  if (run_ == nullptr) return absl::FailedPreconditionError("no tool is running");
  run_->cancelled = true;
  run_->edits->Cancel();
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionWaitTool(const ScriptLine& line, bool* quit) {
  if (absl::Status s = NeedWords(line, 1, "wait-tool"); !s.ok()) return s;
  std::string report;
  if (absl::Status s = WaitTool(&report); !s.ok()) return s;
  absl::PrintF("%s\n", report);
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionLatency(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  // A stroke sent one request at a time: each time from the send until this viewer has the
  // answer's version uploaded and drawn (glFinish), on a clock other processes share.
  std::vector<std::string> words = w;
  words[0] = "stroke";
  absl::StatusOr<StrokeSpec> stroke = ParseStroke(words);
  if (!stroke.ok()) return stroke.status();
  if (absl::Status s = Sync(); !s.ok()) return s;
  client::EditStream edits(*session_, next_request_id_);
  std::vector<double> ms;
  for (int i = 0; i < stroke->steps; ++i) {
    Brush b = brush_;
    b.center = stroke->Center(i);
    const auto sent = std::chrono::steady_clock::now();
    absl::StatusOr<std::uint64_t> id =
        edits.Send(stroke->tool, stroke->params, client::Scope::InBrush(b));
    if (!id.ok()) return id.status();
    next_request_id_ = *id + 1;
    const auto deadline = sent + options_.wait_timeout;
    for (;;) {
      bool shown = false;
      if (edits.answered() > static_cast<std::uint64_t>(i)) {
        expected_version_ = std::max(expected_version_, edits.latest_version());
        watch_->WithReplica([&](const client::Replica& r) {
          shown = r.ready() && r.version() >= expected_version_;
        });
      }
      if (shown) break;
      if (edits.ended() || std::chrono::steady_clock::now() > deadline) {
        return absl::DeadlineExceededError(absl::StrCat("latency: step ", i, " not shown"));
      }
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    if (absl::Status s = Refresh(false); !s.ok()) return s;
    if (absl::StatusOr<std::vector<double>> f = splats_->TimeFrames(camera_, kBackground, 1);
        !f.ok()) {
      return f.status();
    }
    const auto shown = std::chrono::steady_clock::now();
    ms.push_back(std::chrono::duration<double, std::milli>(shown - sent).count());
    absl::PrintF(
        "{\"version\":%d,\"sent_ns\":%d,\"own_ms\":%.3f}\n", expected_version_,
        std::chrono::duration_cast<std::chrono::nanoseconds>(sent.time_since_epoch()).count(),
        ms.back());
  }
  if (absl::StatusOr<std::vector<client::ToolResult>> r = edits.WaitAll(options_.wait_timeout);
      !r.ok()) {
    return r.status();
  }
  std::sort(ms.begin(), ms.end());
  absl::PrintF(
      "{\"latency\":\"own\",\"steps\":%d,\"median_ms\":%.3f,\"p99_ms\":%.3f,"
      "\"max_ms\":%.3f}\n",
      ms.size(), ms[ms.size() / 2],
      ms[std::min(ms.size() - 1, static_cast<std::size_t>(0.99 * ms.size()))], ms.back());
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionWatchLatency(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  // Draws each version as it arrives and prints when it was on screen, for `latency` in
  // another viewer to compare with its send times.
  int versions = 0;
  if (w.size() != 2 || !absl::SimpleAtoi(w[1], &versions) || versions < 1) {
    return absl::InvalidArgumentError("expected 'watch-latency N' with N >= 1");
  }
  if (absl::Status s = Sync(); !s.ok()) return s;
  std::uint64_t seen = shown_version_;
  const std::uint64_t last = seen + static_cast<std::uint64_t>(versions);
  absl::PrintF("{\"watching\":%d}\n", seen);
  std::fflush(stdout);
  const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
  while (seen < last) {
    std::uint64_t version = 0;
    watch_->WithReplica([&](const client::Replica& r) { version = r.ready() ? r.version() : 0; });
    if (version > seen) {
      if (absl::Status s = Refresh(false); !s.ok()) return s;
      if (absl::StatusOr<std::vector<double>> f = splats_->TimeFrames(camera_, kBackground, 1);
          !f.ok()) {
        return f.status();
      }
      const auto now = std::chrono::steady_clock::now().time_since_epoch();
      for (std::uint64_t v = seen + 1; v <= std::min(shown_version_, last); ++v) {
        absl::PrintF("{\"version\":%d,\"shown_ns\":%d}\n", v,
                     std::chrono::duration_cast<std::chrono::nanoseconds>(now).count());
      }
      seen = std::max(seen, shown_version_);
      continue;
    }
    if (watch_->ended() || std::chrono::steady_clock::now() > deadline) {
      return absl::DeadlineExceededError(absl::StrCat("watch-latency: at version ", seen));
    }
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionPick(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "pick X,Y"); !s.ok()) return s;
  absl::StatusOr<Eigen::Vector2d> px = ParsePixel(w[1]);
  if (!px.ok()) return px.status();
  if (absl::Status s = Sync(); !s.ok()) return s;
  DepthWindow window =
      DepthWindow::Around(px->x(), px->y(), 8.0, camera_.width(), camera_.height());
  if (absl::Status s = splats_->CaptureDepth(camera_, &window); !s.ok()) return s;
  Pick(px->x(), px->y(), window);
  absl::PrintF("{\"pick\":[%g,%g],\"point\":%s}\n", px->x(), px->y(),
               picked_.has_value() ? picked_text_ : "null");
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionPresence(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (absl::Status s = NeedWords(line, 2, "presence LABEL"); !s.ok()) return s;
  if (!session_.has_value()) {
    return absl::FailedPreconditionError("no session (connect or open first)");
  }
  presence_label_ = w[1];
  presence_calls_.WaitIdle(options_.wait_timeout);
  presence_calls_.Take();
  EnsureBrush();
  // With the current brush; a refusal for coming too soon after the last update waits.
  absl::StatusOr<std::uint32_t> n = session_->UpdatePresence(presence_label_, &brush_);
  if (n.status().code() == absl::StatusCode::kResourceExhausted) {
    std::this_thread::sleep_for(kPresenceInterval);
    n = session_->UpdatePresence(presence_label_, &brush_);
  }
  if (!n.ok()) return n.status();
  presence_any_ = true;
  presence_sent_ = std::chrono::steady_clock::now();
  presence_brush_ = brush_;
  absl::PrintF("{\"presence\":\"%s\",\"clients\":%d}\n", presence_label_, *n);
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionWaitPresence(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  int others = 0;
  if (w.size() < 2 || w.size() > 3 || !absl::SimpleAtoi(w[1], &others) || others < 0) {
    return absl::InvalidArgumentError("expected 'wait-presence N [LABEL]' with N >= 0");
  }
  if (watch_ == nullptr) return absl::FailedPreconditionError("no session");
  const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
  for (;;) {
    std::vector<std::string> labels;
    bool labelled = w.size() < 3;
    for (const v1::ClientPresence& p : watch_->presence()) {
      if (p.client() == client_name_) continue;
      labels.push_back(absl::StrCat("\"", p.label(), "\""));
      labelled = labelled || p.label() == w[2];
    }
    if (static_cast<int>(labels.size()) == others && labelled) {
      absl::PrintF("{\"present\":[%s],\"brushes\":%d}\n", absl::StrJoin(labels, ","),
                   OthersBrushes().size());
      return absl::OkStatus();
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return absl::DeadlineExceededError(
          absl::StrCat(labels.size(), " other clients present, waited for ", others));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

absl::Status ViewerApp::ActionUndoOrRedo(const ScriptLine& line, bool* quit) {
  const std::string& verb = line.words[0];
  if (absl::Status s = NeedWords(line, 1, verb == "undo" ? "undo" : "redo"); !s.ok()) return s;
  QueueUndo(verb == "redo");
  return Sync();
}

absl::Status ViewerApp::ActionStroke(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  absl::StatusOr<StrokeSpec> stroke = ParseStroke(w);
  if (!stroke.ok()) return stroke.status();
  if (!session_.has_value()) {
    return absl::FailedPreconditionError("no session (connect or open first)");
  }
  // One request per step over one Edit stream, written without waiting for the answers.
  client::EditStream edits(*session_, next_request_id_);
  next_request_id_ += static_cast<std::uint64_t>(stroke->steps);
  for (int i = 0; i < stroke->steps; ++i) {
    Brush b = brush_;
    b.center = stroke->Center(i);
    absl::StatusOr<std::uint64_t> sent =
        edits.Send(stroke->tool, stroke->params, client::Scope::InBrush(b));
    if (!sent.ok()) return sent.status();
  }
  absl::StatusOr<std::vector<client::ToolResult>> results = edits.WaitAll(options_.wait_timeout);
  if (!results.ok()) return results.status();
  const EditTotals totals = SumResults(*results);
  expected_version_ = std::max(expected_version_, totals.version);
  status_line_ = absl::StrFormat("stroke %s: %d steps, -%d ~%d +%d", stroke->tool, stroke->steps,
                                 totals.removed, totals.changed, totals.added);
  brush_.center = stroke->to;
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionTool(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  if (w.size() < 2) return absl::InvalidArgumentError("expected 'tool TOOL [key=value...]'");
  absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
  if (!params.ok()) return params.status();
  return ApplyTool(w[1], *params, client::Scope{});
}

absl::Status ViewerApp::ActionWaitVersion(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  std::uint64_t version = 0;
  if (w.size() != 2 || !absl::SimpleAtoi(w[1], &version)) {
    return absl::InvalidArgumentError("expected 'wait-version N'");
  }
  expected_version_ = std::max(expected_version_, version);
  return Sync();
}

absl::Status ViewerApp::ActionScreenshot(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  const bool with_brush = w.size() == 3 && w[2] == "brush";
  if (w.size() != 2 && !with_brush) {
    return absl::InvalidArgumentError("expected 'screenshot FILE.png [brush]'");
  }
  if (absl::Status s = Sync(); !s.ok()) return s;
  std::function<void()> overlay;
  if (with_brush) {
    EnsureBrush();
    overlay = [this] {
      DrawMarkers();
      overlay_->Draw(camera_, brush_, kBrushColor);
    };
  }
  absl::StatusOr<render::Image> image = splats_->Capture(camera_, kBackground, overlay);
  if (!image.ok()) return image.status();
  return render::WritePng(*image, w[1]);
}

absl::Status ViewerApp::ActionFrames(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  int frames = 0;
  if (w.size() != 2 || !absl::SimpleAtoi(w[1], &frames) || frames < 1 || frames > 10000) {
    return absl::InvalidArgumentError("expected 'frames N' with N in [1, 10000]");
  }
  if (absl::Status s = Sync(); !s.ok()) return s;
  absl::StatusOr<std::vector<double>> ms = splats_->TimeFrames(camera_, kBackground, frames);
  if (!ms.ok()) return ms.status();
  std::vector<double> sorted = *ms;
  std::sort(sorted.begin(), sorted.end());
  double sum = 0.0;
  for (double v : sorted) sum += v;
  absl::PrintF(
      "{\"frames\":%d,\"width\":%d,\"height\":%d,\"points\":%d,\"drawn\":%d,"
      "\"mean_ms\":%.2f,\"median_ms\":%.2f,\"max_ms\":%.2f}\n",
      frames, camera_.width(), camera_.height(), splats_->live_points(), splats_->drawn_points(),
      sum / frames, sorted[sorted.size() / 2], sorted.back());
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionUiFrames(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  int frames = 0;
  if (w.size() != 2 || !absl::SimpleAtoi(w[1], &frames) || frames < 1 || frames > 10000) {
    return absl::InvalidArgumentError("expected 'ui-frames N' with N in [1, 10000]");
  }
  if (absl::Status s = Sync(); !s.ok()) return s;
  // The interactive loop itself, every panel open and the brush under the pointer.
  open_panels_ = true;
  brush_mode_ = true;
  const Camera camera = camera_;  // the window's size is not the screenshots'
  double sum = 0.0;
  for (int i = 0; i < frames; ++i) {
    Frame();
    sum += frame_ms_;
  }
  open_panels_ = false;
  brush_mode_ = false;
  camera_ = camera;
  absl::PrintF("{\"ui_frames\":%d,\"mean_ms\":%.2f,\"status\":\"%s\"}\n", frames, sum / frames,
               status_line_);
  return absl::OkStatus();
}

absl::Status ViewerApp::ActionQuit(const ScriptLine& line, bool* quit) {
  *quit = true;
  return absl::OkStatus();
}

absl::Status ViewerApp::Execute(const ScriptLine& line, bool* quit) {
  using Action = absl::Status (ViewerApp::*)(const ScriptLine&, bool*);
  static constexpr std::pair<std::string_view, Action> kActions[] = {
      {"connect", &ViewerApp::ActionConnect},
      {"open", &ViewerApp::ActionOpen},
      {"size", &ViewerApp::ActionSize},
      {"view", &ViewerApp::ActionView},
      {"up", &ViewerApp::ActionUp},
      {"projection", &ViewerApp::ActionProjection},
      {"color", &ViewerApp::ActionColor},
      {"budget", &ViewerApp::ActionBudget},
      {"brush", &ViewerApp::ActionBrush},
      {"follow", &ViewerApp::ActionFollow},
      {"pointer", &ViewerApp::ActionPointer},
      {"drag", &ViewerApp::ActionDrag},
      {"select", &ViewerApp::ActionSelect},
      {"slider", &ViewerApp::ActionSlider},
      {"run", &ViewerApp::ActionRun},
      {"scope", &ViewerApp::ActionScope},
      {"wait-progress", &ViewerApp::ActionWaitProgress},
      {"cancel", &ViewerApp::ActionCancel},
      {"wait-tool", &ViewerApp::ActionWaitTool},
      {"latency", &ViewerApp::ActionLatency},
      {"watch-latency", &ViewerApp::ActionWatchLatency},
      {"pick", &ViewerApp::ActionPick},
      {"presence", &ViewerApp::ActionPresence},
      {"wait-presence", &ViewerApp::ActionWaitPresence},
      {"undo", &ViewerApp::ActionUndoOrRedo},
      {"redo", &ViewerApp::ActionUndoOrRedo},
      {"stroke", &ViewerApp::ActionStroke},
      {"tool", &ViewerApp::ActionTool},
      {"wait-version", &ViewerApp::ActionWaitVersion},
      {"screenshot", &ViewerApp::ActionScreenshot},
      {"frames", &ViewerApp::ActionFrames},
      {"ui-frames", &ViewerApp::ActionUiFrames},
      {"quit", &ViewerApp::ActionQuit},
  };
  const std::string& verb = line.words[0];
  for (const auto& [name, action] : kActions) {
    if (verb == name) return (this->*action)(line, quit);
  }
  std::vector<std::string> names;
  for (const auto& entry : kActions) names.emplace_back(entry.first);
  return absl::InvalidArgumentError(
      absl::StrCat("unknown action '", verb, "' (", absl::StrJoin(names, ", "), ")"));
}

int ViewerApp::RunScript(const std::vector<ScriptLine>& lines) {
  for (const ScriptLine& line : lines) {
    bool quit = false;
    absl::Status s = Execute(line, &quit);
    if (!s.ok()) {
      absl::FPrintF(stderr, "scanclean-viewer: script line %d (%s): %s\n", line.number, line.text,
                    s.ToString());
      return 1;
    }
    if (quit) return 0;
  }
  return 0;
}

}  // namespace scanclean::viewer
