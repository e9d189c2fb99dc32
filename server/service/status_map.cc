#include "server/service/status_map.h"

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::service {

std::string CapMessage(std::string_view message, std::size_t max_bytes) {
  if (message.size() <= max_bytes) return std::string(message);
  constexpr std::string_view kEllipsis = "...";
  std::size_t cut = max_bytes > kEllipsis.size() ? max_bytes - kEllipsis.size() : 0;
  // Do not split a UTF-8 sequence: back up over continuation bytes (10xxxxxx).
  while (cut > 0 && (static_cast<unsigned char>(message[cut]) & 0xC0) == 0x80) --cut;
  std::string out(message.substr(0, cut));
  out.append(kEllipsis);
  return out;
}

absl::Status FieldError(std::string_view field, std::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(AbslView(field), ": ", AbslView(what)));
}

grpc::Status ToGrpcStatus(const absl::Status& status, std::size_t max_bytes) {
  if (status.ok()) return grpc::Status::OK;
  const int raw = static_cast<int>(status.code());
  const grpc::StatusCode code =
      raw > 0 && raw <= static_cast<int>(grpc::StatusCode::UNAUTHENTICATED)
          ? static_cast<grpc::StatusCode>(raw)
          : grpc::StatusCode::UNKNOWN;
  return grpc::Status(
      code,
      CapMessage(std::string_view(status.message().data(), status.message().size()), max_bytes));
}

}  // namespace scanclean::service
