// Peer outlier filters for tests/bench/outlier_eval: PCL's StatisticalOutlierRemoval and
// RadiusOutlierRemoval behind a plain interface (no PCL or Eigen types), so that only
// outlier_eval_pcl.cc sees PCL headers. Without PCL the stub reports them unavailable.
#ifndef SCANCLEAN_TESTS_BENCH_OUTLIER_EVAL_PEERS_H_
#define SCANCLEAN_TESTS_BENCH_OUTLIER_EVAL_PEERS_H_

#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace scanclean::bench {

// True when the program was built against PCL.
bool HavePcl();
// "PCL 1.13.0", or "" without PCL.
std::string PclVersion();

// Points as x, y, z triples (3n floats). Each filter returns one byte per point, 1 = removed
// (PCL's "removed indices"); an empty vector without PCL.
std::vector<std::uint8_t> PclStatisticalRemoved(std::span<const float> xyz, int mean_k,
                                                double stddev_mul);
std::vector<std::uint8_t> PclRadiusRemoved(std::span<const float> xyz, double radius,
                                           int min_neighbors);

}  // namespace scanclean::bench

#endif  // SCANCLEAN_TESTS_BENCH_OUTLIER_EVAL_PEERS_H_
