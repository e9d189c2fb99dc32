// The one random-variate source of generated data: variates derived from std::mt19937_64 by
// fixed formulas, so that a seed draws the same scan, member or perturbation with every
// standard library (the std:: distributions are implementation-defined).
#ifndef SCANCLEAN_SERVER_CORE_RANDOM_H_
#define SCANCLEAN_SERVER_CORE_RANDOM_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <random>

namespace scanclean {

class Rng {
 public:
  explicit Rng(std::uint64_t seed) : engine_(seed) {}

  // [0, 1) with 53 random bits.
  double Uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  // Log-uniform in [lo, hi) (lo > 0): scales spread evenly over orders of magnitude.
  double LogUniform(double lo, double hi) { return lo * std::pow(hi / lo, Uniform()); }
  // Integer in [lo, hi].
  int UniformInt(int lo, int hi) {
    const int n = hi - lo + 1;
    return lo + std::min(n - 1, static_cast<int>(Uniform() * n));
  }
  // Standard normal (Box-Muller, both values used).
  double Gaussian() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    const double u1 = 1.0 - Uniform();  // (0, 1]
    const double u2 = Uniform();
    const double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(2.0 * std::numbers::pi * u2);
    has_spare_ = true;
    return r * std::cos(2.0 * std::numbers::pi * u2);
  }
  Eigen::Vector3d Gaussian3() {
    const double x = Gaussian();
    const double y = Gaussian();
    const double z = Gaussian();
    return {x, y, z};
  }
  // Uniform on the unit sphere.
  Eigen::Vector3d UnitVector() {
    const double z = Uniform(-1.0, 1.0);
    const double phi = Uniform(0.0, 2.0 * std::numbers::pi);
    const double r = std::sqrt(std::max(0.0, 1.0 - z * z));
    return {r * std::cos(phi), r * std::sin(phi), z};
  }
  // A uniformly random rotation (a unit quaternion from four Gaussians).
  Eigen::Matrix3d Rotation() {
    const double w = Gaussian();
    const double x = Gaussian();
    const double y = Gaussian();
    const double z = Gaussian();
    return Eigen::Quaterniond(w, x, y, z).normalized().toRotationMatrix();
  }

 private:
  std::mt19937_64 engine_;
  bool has_spare_ = false;
  double spare_ = 0.0;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_RANDOM_H_
