// PCL side of outlier_eval_peers.h: the two filters exactly as a PCL user calls them
// (setInputCloud, the two parameters, filter with removed indices extracted).
#include <pcl/filters/radius_outlier_removal.h>
#include <pcl/filters/statistical_outlier_removal.h>
#include <pcl/pcl_config.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include "tests/bench/outlier_eval_peers.h"

namespace scanclean::bench {
namespace {

pcl::PointCloud<pcl::PointXYZ>::Ptr ToCloud(std::span<const float> xyz) {
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  const std::size_t n = xyz.size() / 3;
  cloud->resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    (*cloud)[i] = pcl::PointXYZ(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
  }
  return cloud;
}

std::vector<std::uint8_t> RemovedMask(std::size_t n, const pcl::Indices& removed) {
  std::vector<std::uint8_t> mask(n, 0);
  for (const auto i : removed) mask[static_cast<std::size_t>(i)] = 1;
  return mask;
}

}  // namespace

bool HavePcl() { return true; }
std::string PclVersion() { return "PCL " PCL_VERSION_PRETTY; }

std::vector<std::uint8_t> PclStatisticalRemoved(std::span<const float> xyz, int mean_k,
                                                double stddev_mul) {
  const auto cloud = ToCloud(xyz);
  pcl::StatisticalOutlierRemoval<pcl::PointXYZ> sor(/*extract_removed_indices=*/true);
  sor.setInputCloud(cloud);
  sor.setMeanK(mean_k);
  sor.setStddevMulThresh(stddev_mul);
  pcl::Indices kept;
  sor.filter(kept);
  return RemovedMask(cloud->size(), *sor.getRemovedIndices());
}

std::vector<std::uint8_t> PclRadiusRemoved(std::span<const float> xyz, double radius,
                                           int min_neighbors) {
  const auto cloud = ToCloud(xyz);
  pcl::RadiusOutlierRemoval<pcl::PointXYZ> ror(/*extract_removed_indices=*/true);
  ror.setInputCloud(cloud);
  ror.setRadiusSearch(radius);
  ror.setMinNeighborsInRadius(min_neighbors);
  pcl::Indices kept;
  ror.filter(kept);
  return RemovedMask(cloud->size(), *ror.getRemovedIndices());
}

}  // namespace scanclean::bench
