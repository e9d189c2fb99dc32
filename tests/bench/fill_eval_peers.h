// The peers fill_eval compares against, behind a header free of PCL types (those stay in
// fill_eval_pcl.cc, compiled only when PCL is installed; Open3D runs as a Python script).
// Peers are benchmark references only and never linked into the product.
#ifndef SCANCLEAN_TESTS_BENCH_FILL_EVAL_PEERS_H_
#define SCANCLEAN_TESTS_BENCH_FILL_EVAL_PEERS_H_

#include <Eigen/Core>
#include <span>
#include <string>
#include <vector>

namespace scanclean::bench {

struct PeerCloud {
  bool ok = false;
  std::string error;
  std::vector<Eigen::Vector3f> points;  // the peer's whole output
  double ms = 0.0;                      // wall time of the peer call, search structure included
};

// pcl::MovingLeastSquares (degree 2, Gaussian weights within `radius`) with the upsampling method
// VOXEL_GRID_DILATION: a voxel grid of `voxel` over the input, dilated `iterations` times, every
// voxel centre projected onto the MLS surface; `threads` threads.
PeerCloud UpsampleWithPclMls(std::span<const Eigen::Vector3f> points, double radius, double voxel,
                             int iterations, int threads);
// A version string, empty when PCL was not found at configure time.
std::string PclVersion();

}  // namespace scanclean::bench

#endif  // SCANCLEAN_TESTS_BENCH_FILL_EVAL_PEERS_H_
