#include "client/viewer/tool_form.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace scanclean::viewer {

bool IsScopeParam(const v1::ToolParam& param) {
  return param.name() == "scope" || param.name() == "brush";
}

ToolForm::ToolForm(const v1::ToolDescription& tool) : name_(tool.name()), summary_(tool.summary()) {
  for (const v1::ToolParam& p : tool.params()) {
    fields_.push_back(Field{p, p.default_value(), false});
  }
}

ToolForm::Field* ToolForm::Find(const std::string& name) {
  for (Field& f : fields_) {
    if (f.param.name() == name) return &f;
  }
  return nullptr;
}

absl::Status ToolForm::Set(const std::string& name, const std::string& value) {
  Field* f = Find(name);
  if (f == nullptr) {
    return absl::NotFoundError(absl::StrCat(name_, " has no parameter '", name, "'"));
  }
  if (value.empty() || value == f->param.default_value()) {
    Reset(name);
    return absl::OkStatus();
  }
  f->value = value;
  f->given = true;
  return absl::OkStatus();
}

void ToolForm::Reset(const std::string& name) {
  if (Field* f = Find(name); f != nullptr) {
    f->value = f->param.default_value();
    f->given = false;
  }
}

client::SessionHandle::Params ToolForm::Params() const {
  client::SessionHandle::Params params;
  for (const Field& f : fields_) {
    if (f.given && !IsScopeParam(f.param)) params[f.param.name()] = f.value;
  }
  return params;
}

double ToolForm::Number(const Field& field, double step) {
  const v1::ToolParam& p = field.param;
  double v = 0.0;
  if (!absl::SimpleAtod(field.value, &v) || !std::isfinite(v)) {
    if (!absl::SimpleAtod(p.default_value(), &v) || !std::isfinite(v)) {
      v = p.has_min() ? p.min() : 0.0;
    }
  }
  return Clamp(p, v, step);
}

double ToolForm::Clamp(const v1::ToolParam& p, double v, double step) {
  if (p.has_min()) v = std::max(v, p.min() + (p.min_exclusive() ? step : 0.0));
  if (p.has_max()) v = std::min(v, p.max() - (p.max_exclusive() ? step : 0.0));
  return v;
}

}  // namespace scanclean::viewer
