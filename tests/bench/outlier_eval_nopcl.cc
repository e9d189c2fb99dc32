// Stub side of outlier_eval_peers.h when PCL is not installed: the PCL rows are skipped.
#include "tests/bench/outlier_eval_peers.h"

namespace scanclean::bench {

bool HavePcl() { return false; }
std::string PclVersion() { return ""; }
std::vector<std::uint8_t> PclStatisticalRemoved(std::span<const float>, int, double) { return {}; }
std::vector<std::uint8_t> PclRadiusRemoved(std::span<const float>, double, int) { return {}; }

}  // namespace scanclean::bench
