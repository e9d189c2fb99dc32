// Stand-in for the PCL peer of fill_eval when PCL was not found at configure time.
#include "tests/bench/fill_eval_peers.h"

namespace scanclean::bench {

std::string PclVersion() { return ""; }
PeerCloud UpsampleWithPclMls(std::span<const Eigen::Vector3f>, double, double, int, int) {
  PeerCloud r;
  r.error = "PCL not found at configure time";
  return r;
}

}  // namespace scanclean::bench
