#include "server/core/types.h"

#include <array>

namespace scanclean {
namespace {

struct TypeInfo {
  ScalarType type;
  int size;
  std::string_view name;
};

constexpr std::array<TypeInfo, 10> kTypes = {{
    {ScalarType::kInt8, 1, "int8"},
    {ScalarType::kUInt8, 1, "uint8"},
    {ScalarType::kInt16, 2, "int16"},
    {ScalarType::kUInt16, 2, "uint16"},
    {ScalarType::kInt32, 4, "int32"},
    {ScalarType::kUInt32, 4, "uint32"},
    {ScalarType::kInt64, 8, "int64"},
    {ScalarType::kUInt64, 8, "uint64"},
    {ScalarType::kFloat32, 4, "float32"},
    {ScalarType::kFloat64, 8, "float64"},
}};

}  // namespace

int ScalarTypeSize(ScalarType type) { return kTypes[static_cast<int>(type)].size; }

std::string_view ScalarTypeName(ScalarType type) { return kTypes[static_cast<int>(type)].name; }

bool ParseScalarTypeName(std::string_view name, ScalarType* type) {
  for (const TypeInfo& info : kTypes) {
    if (info.name == name) {
      *type = info.type;
      return true;
    }
  }
  return false;
}

}  // namespace scanclean
