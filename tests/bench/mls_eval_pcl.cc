// pcl::MovingLeastSquares as mls_eval's peer smoother (built only when PCL is installed).
#include <pcl/pcl_config.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/mls.h>

#include <chrono>
#include <exception>

#include "tests/bench/mls_eval_peers.h"

namespace scanclean::bench {

std::string PclVersion() { return PCL_VERSION_PRETTY; }

PeerResult SmoothWithPclMls(std::span<const Eigen::Vector3f> points, double radius, int threads) {
  PeerResult result;
  result.positions.assign(points.begin(), points.end());
  try {
    auto cloud = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
    cloud->resize(points.size());
    for (std::size_t i = 0; i < points.size(); ++i) {
      (*cloud)[i] = pcl::PointXYZ(points[i].x(), points[i].y(), points[i].z());
    }
    const auto start = std::chrono::steady_clock::now();
    pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ> mls;
    mls.setInputCloud(cloud);
    mls.setSearchMethod(pcl::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
    mls.setPolynomialOrder(2);
    mls.setSearchRadius(radius);  // also sets the Gaussian parameter to radius^2
    mls.setComputeNormals(false);
    mls.setUpsamplingMethod(pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ>::NONE);
    mls.setNumberOfThreads(static_cast<unsigned>(threads));
    pcl::PointCloud<pcl::PointXYZ> out;
    mls.process(out);
    result.ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    const pcl::PointIndicesPtr from = mls.getCorrespondingIndices();
    std::vector<bool> seen(points.size(), false);
    for (std::size_t i = 0; i < out.size() && i < from->indices.size(); ++i) {
      const auto j = static_cast<std::size_t>(from->indices[i]);
      result.positions[j] = Eigen::Vector3f(out[i].x, out[i].y, out[i].z);
      seen[j] = true;
    }
    for (bool s : seen) result.dropped += s ? 0 : 1;
    result.ok = true;
  } catch (const std::exception& e) {
    result.error = e.what();
  }
  return result;
}

}  // namespace scanclean::bench
