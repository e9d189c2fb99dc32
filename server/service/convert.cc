#include "server/service/convert.h"

#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "proto/wire/wire_codec.h"
#include "server/service/status_map.h"

namespace scanclean::service {

void FillSessionInfo(const SessionSummary& s, v1::SessionInfo* info) {
  info->set_id(s.id);
  info->set_name(s.name);
  info->set_version(s.version);
  info->set_point_count(s.points);
  if (!s.world_bounds.isEmpty()) {
    v1::Bounds* b = info->mutable_bounds();
    b->mutable_min()->set_x(s.world_bounds.min().x());
    b->mutable_min()->set_y(s.world_bounds.min().y());
    b->mutable_min()->set_z(s.world_bounds.min().z());
    b->mutable_max()->set_x(s.world_bounds.max().x());
    b->mutable_max()->set_y(s.world_bounds.max().y());
    b->mutable_max()->set_z(s.world_bounds.max().z());
  }
  v1::Schema* schema = info->mutable_schema();
  schema->set_has_normals(s.has_normals);
  schema->set_has_colors(s.has_colors);
  schema->set_has_radii(s.has_radii);
  for (const AttributeSpec& a : s.attributes) {
    v1::Attribute* attr = schema->add_attributes();
    attr->set_name(a.name);
    attr->set_type(wire::ToProto(a.type));
  }
  info->set_undo_depth(static_cast<std::uint32_t>(s.undo_depth));
  info->set_redo_depth(static_cast<std::uint32_t>(s.redo_depth));
  if (!s.damage.empty()) info->set_damage(CapMessage(s.damage));
}

void FillSessionInfo(const Session& session, v1::SessionInfo* info) {
  const std::shared_ptr<const CommittedState> committed = session.Committed();
  FillSessionInfo(committed->summary, info);
  v1::Vec3* origin = info->mutable_schema()->mutable_origin();
  origin->set_x(committed->origin.x());
  origin->set_y(committed->origin.y());
  origin->set_z(committed->origin.z());
}

absl::StatusOr<ToolRequest> ToToolRequest(const v1::ToolRequest& request) {
  if (request.tool().empty()) return FieldError("tool", "required");
  ToolParams params(request.params().begin(), request.params().end());
  // The scope field, when set; scope keys among the params are the registry's to read (and
  // to refuse beside the field).
  std::optional<ToolScope> scope;
  const v1::Scope& field = request.scope();
  switch (request.has_scope() ? field.kind_case() : v1::Scope::KIND_NOT_SET) {
    case v1::Scope::kAll:
      scope.emplace().kind = ToolScope::Kind::kAll;
      break;
    case v1::Scope::kSelection:
      scope.emplace().kind = ToolScope::Kind::kSelection;
      break;
    case v1::Scope::kBrush: {
      absl::StatusOr<Brush> brush = wire::FromProto(field.brush(), "scope.brush");
      if (!brush.ok()) return brush.status();
      scope.emplace().kind = ToolScope::Kind::kBrush;
      scope->brush = *brush;
      break;
    }
    case v1::Scope::KIND_NOT_SET:
      break;
  }
  return MakeToolRequest(request.tool(), std::move(params), scope);
}

absl::StatusOr<SampleScanOptions> ToSampleOptions(const v1::SampleScan& sample,
                                                  std::uint64_t max_points) {
  SampleScanOptions o;
  switch (sample.shape()) {
    case v1::SampleScan::SHAPE_UNSPECIFIED:
    case v1::SampleScan::SHAPE_SPHERE:
      o.shape = SampleShape::kSphere;
      break;
    case v1::SampleScan::SHAPE_TORUS:
      o.shape = SampleShape::kTorus;
      break;
    case v1::SampleScan::SHAPE_HEIGHT_FIELD:
      o.shape = SampleShape::kHeightField;
      break;
    case v1::SampleScan::SHAPE_BLOCK:
      o.shape = SampleShape::kBlock;
      break;
    default:
      return FieldError("sample.shape", "unknown shape");
  }
  if (sample.points() == 0) return FieldError("sample.points", "must be > 0");
  if (sample.points() > max_points) {
    return absl::ResourceExhaustedError(
        absl::StrCat("sample.points: more than the limit of ", max_points));
  }
  o.points = sample.points();
  if (sample.size() != 0) o.size = sample.size();
  o.noise = sample.noise();
  o.uniform_outliers = sample.uniform_outliers();
  if (sample.seed() != 0) o.seed = sample.seed();
  return o;
}

void FillToolResponse(const ApplyResult& result, std::uint64_t request_id,
                      v1::ToolResponse* response) {
  response->set_request_id(request_id);
  response->set_version(result.version);
  response->set_removed(result.removed);
  response->set_changed(result.changed);
  response->set_added(result.added);
  response->set_point_count(result.points);
  response->set_milliseconds(result.milliseconds);
  response->mutable_stats()->insert(result.stats.begin(), result.stats.end());
}

v1::ToolResponse ToolErrorResponse(std::uint64_t request_id, const absl::Status& status) {
  const grpc::Status converted = ToGrpcStatus(status);
  v1::ToolResponse response;
  response.set_request_id(request_id);
  response.set_error_code(static_cast<int>(converted.error_code()));
  response.set_error_message(converted.error_message());
  return response;
}

}  // namespace scanclean::service
