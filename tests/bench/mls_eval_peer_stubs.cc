// Stand-ins for the peers that were not found at configure time.
#include "tests/bench/mls_eval_peers.h"

namespace scanclean::bench {

#ifndef SCANCLEAN_HAVE_PCL
std::string PclVersion() { return ""; }
PeerResult SmoothWithPclMls(std::span<const Eigen::Vector3f>, double, int) {
  PeerResult r;
  r.error = "PCL not found at configure time";
  return r;
}
#endif

#ifndef SCANCLEAN_HAVE_CGAL
std::string CgalVersion() { return ""; }
PeerResult SmoothWithCgalJet(std::span<const Eigen::Vector3f>, int) {
  PeerResult r;
  r.error = "CGAL not found at configure time";
  return r;
}
#endif

}  // namespace scanclean::bench
