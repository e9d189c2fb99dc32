// The peer implementations mls_eval compares against, behind a header free of PCL and CGAL
// types (those stay in mls_eval_pcl.cc and mls_eval_cgal.cc, compiled only when the
// libraries are installed). Peers are benchmark references only and never linked into the
// product.
#ifndef SCANCLEAN_TESTS_BENCH_MLS_EVAL_PEERS_H_
#define SCANCLEAN_TESTS_BENCH_MLS_EVAL_PEERS_H_

#include <Eigen/Core>
#include <span>
#include <string>
#include <vector>

namespace scanclean::bench {

// Smoothed positions, one per input point in input order (a point the peer dropped keeps
// its input position and is counted in `dropped`).
struct PeerResult {
  bool ok = false;
  std::string error;
  std::vector<Eigen::Vector3f> positions;
  std::size_t dropped = 0;
  double ms = 0.0;  // wall time of the peer call, search structure included
};

// pcl::MovingLeastSquares, polynomial of degree 2, projection of each input point onto its
// own fit (upsampling off), Gaussian weight exp(-d^2 / radius^2) within `radius` (PCL's
// default for the Gaussian parameter), `threads` threads.
PeerResult SmoothWithPclMls(std::span<const Eigen::Vector3f> points, double radius, int threads);
// A version string, empty when PCL was not found at configure time.
std::string PclVersion();

// CGAL::jet_smooth_point_set with `k` neighbours (jet fitting and Monge degrees 2, CGAL's
// defaults), CGAL::Parallel_tag when CGAL was built with TBB, else Sequential_tag.
PeerResult SmoothWithCgalJet(std::span<const Eigen::Vector3f> points, int k);
// A version string (with "+TBB" when parallel), empty when CGAL was not found.
std::string CgalVersion();

}  // namespace scanclean::bench

#endif  // SCANCLEAN_TESTS_BENCH_MLS_EVAL_PEERS_H_
