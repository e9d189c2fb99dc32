// pcl::MovingLeastSquares with VOXEL_GRID_DILATION upsampling as fill_eval's peer (built only
// when PCL is installed).
#include <pcl/pcl_config.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/mls.h>

#include <chrono>
#include <exception>

#include "tests/bench/fill_eval_peers.h"

namespace scanclean::bench {

std::string PclVersion() { return PCL_VERSION_PRETTY; }

PeerCloud UpsampleWithPclMls(std::span<const Eigen::Vector3f> points, double radius, double voxel,
                             int iterations, int threads) {
  PeerCloud result;
  try {
    auto cloud = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
    cloud->resize(points.size());
    for (std::size_t i = 0; i < points.size(); ++i) {
      (*cloud)[i] = pcl::PointXYZ(points[i].x(), points[i].y(), points[i].z());
    }
    const auto start = std::chrono::steady_clock::now();
    using Mls = pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ>;
    Mls mls;
    mls.setInputCloud(cloud);
    mls.setSearchMethod(pcl::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
    mls.setPolynomialOrder(2);
    mls.setSearchRadius(radius);  // also sets the Gaussian parameter to radius^2
    mls.setComputeNormals(false);
    mls.setUpsamplingMethod(Mls::VOXEL_GRID_DILATION);
    mls.setDilationVoxelSize(static_cast<float>(voxel));
    mls.setDilationIterations(iterations);
    mls.setNumberOfThreads(static_cast<unsigned>(threads));
    pcl::PointCloud<pcl::PointXYZ> out;
    mls.process(out);
    result.ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    result.points.reserve(out.size());
    for (const pcl::PointXYZ& p : out) {
      const Eigen::Vector3f q(p.x, p.y, p.z);
      if (q.allFinite()) result.points.push_back(q);
    }
    result.ok = true;
  } catch (const std::exception& e) {
    result.error = e.what();
  }
  return result;
}

}  // namespace scanclean::bench
