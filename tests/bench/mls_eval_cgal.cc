// CGAL::jet_smooth_point_set as mls_eval's peer smoother (built only when CGAL is installed).
#include <CGAL/Simple_cartesian.h>
#include <CGAL/jet_smooth_point_set.h>
#include <CGAL/tags.h>
#include <CGAL/version_macros.h>

#include <chrono>
#include <exception>
#include <vector>

#include "tests/bench/mls_eval_peers.h"

namespace scanclean::bench {
namespace {

using Kernel = CGAL::Simple_cartesian<double>;
using Point = Kernel::Point_3;
#ifdef CGAL_LINKED_WITH_TBB
using Concurrency = CGAL::Parallel_tag;
constexpr char kConcurrency[] = "+TBB";
#else
using Concurrency = CGAL::Sequential_tag;
constexpr char kConcurrency[] = "";
#endif

}  // namespace

std::string CgalVersion() { return std::string(CGAL_VERSION_STR) + kConcurrency; }

PeerResult SmoothWithCgalJet(std::span<const Eigen::Vector3f> points, int k) {
  PeerResult result;
  try {
    std::vector<Point> cloud;
    cloud.reserve(points.size());
    for (const Eigen::Vector3f& p : points) cloud.emplace_back(p.x(), p.y(), p.z());
    const auto start = std::chrono::steady_clock::now();
    CGAL::jet_smooth_point_set<Concurrency>(cloud, static_cast<unsigned>(k));
    result.ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    result.positions.reserve(cloud.size());
    for (const Point& p : cloud) {
      result.positions.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()),
                                    static_cast<float>(p.z()));
    }
    result.ok = true;
  } catch (const std::exception& e) {
    result.error = e.what();
  }
  return result;
}

}  // namespace scanclean::bench
