// libFuzzer target for the PLY reader (and the writer on whatever it accepts).
#include <cstddef>
#include <cstdint>

#include "tests/fuzz/fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  return scanclean::fuzz::RunReadTarget(data, size, scanclean::PointFormat::kPly, "fuzz.ply");
}
