// The parameters of one tool as a panel edits them, built from its ListTools description: the
// panels have no code of their own for any tool's parameters.
#ifndef SCANCLEAN_CLIENT_VIEWER_TOOL_FORM_H_
#define SCANCLEAN_CLIENT_VIEWER_TOOL_FORM_H_

#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/session_handle.h"
#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::viewer {

// Whether `param` is one of the scope keys (`scope`, `brush`): the panel's scope sets those.
bool IsScopeParam(const v1::ToolParam& param);

class ToolForm {
 public:
  struct Field {
    v1::ToolParam param;
    std::string value;   // as the parser reads it (the default until given)
    bool given = false;  // sent with the request; else the tool's default (or auto) applies
  };

  ToolForm() = default;
  explicit ToolForm(const v1::ToolDescription& tool);

  const std::string& name() const { return name_; }
  const std::string& summary() const { return summary_; }
  std::vector<Field>& fields() { return fields_; }
  const std::vector<Field>& fields() const { return fields_; }
  Field* Find(const std::string& name);

  // Gives `name` the value `value`; "" or the default (for an auto parameter, "auto") takes
  // it back. NotFound for a parameter the tool does not have (the server checks the value).
  absl::Status Set(const std::string& name, const std::string& value);
  void Reset(const std::string& name);
  // The request's parameters: the fields given, the scope keys left out.
  client::SessionHandle::Params Params() const;

  // A field's value as a number for a widget: the value, else the default, else the lower
  // bound, else 0; then clamped to the bounds (an exclusive bound moved inside by `step`).
  static double Number(const Field& field, double step);
  // `v` within the parameter's bounds (an exclusive bound moved inside by `step`).
  static double Clamp(const v1::ToolParam& param, double v, double step);

 private:
  std::string name_;
  std::string summary_;
  std::vector<Field> fields_;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_TOOL_FORM_H_
