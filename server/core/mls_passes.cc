// The fused passes of the MLS projection over the gathered samples: the Gaussian weights
// with the reference plane's moments (WeighPass) and the moments of the degree-2 fit
// (PolynomialPass), written once over GCC/Clang vectors of four, eight and sixteen floats,
// with the vector helpers they are built from.
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "server/core/mls_internal.h"

namespace scanclean {
namespace mls_internal {

// Vectors of four (SSE) and eight (AVX2) floats (GCC/Clang vector extension) and their lane
// masks. The fused passes below are written once over the vector type and take eight lanes
// where the processor has AVX2 and FMA (chosen once per process; see MulAdd) and four
// elsewhere, so a process's results never depend on the order or the thread count. The
// helpers are only ever inlined, so the eight-lane ones run with AVX2 enabled; GCC's note
// that a 32-byte vector changes the calling convention without AVX (-Wpsabi) does not apply
// and is silenced for the rest of the file (templates are instantiated at its end).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
using F4 = float __attribute__((vector_size(16)));
using I4 = std::int32_t __attribute__((vector_size(16)));
using F8 = float __attribute__((vector_size(32)));
using I8 = std::int32_t __attribute__((vector_size(32)));
using F16 = float __attribute__((vector_size(64)));
using I16 = std::int32_t __attribute__((vector_size(64)));
template <typename V>
struct MaskOf;
template <>
struct MaskOf<F4> {
  using type = I4;
};
template <>
struct MaskOf<F8> {
  using type = I8;
};
template <>
struct MaskOf<F16> {
  using type = I16;
};
template <typename V>
constexpr std::size_t kLanesOf = sizeof(V) / sizeof(float);

template <typename V>
[[gnu::always_inline]] inline V Splat(float v) {
  return V{} + v;
}
template <typename V>
[[gnu::always_inline]] inline V Load(const float* p) {
  V r;
  std::memcpy(&r, p, sizeof(r));
  return r;
}
template <typename V>
[[gnu::always_inline]] inline void Store(float* p, V v) {
  std::memcpy(p, &v, sizeof(v));
}
// The lanes' sum, by halving: lane i and lane i + half added, then again over the half
// (three vector adds and shuffles for eight lanes instead of seven dependent scalar adds).
// A fixed order, so every call gives the same bits.
[[gnu::always_inline]] inline float Sum(F4 v) {
  v += __builtin_shufflevector(v, v, 2, 3, 0, 1);
  v += __builtin_shufflevector(v, v, 1, 0, 3, 2);
  return v[0];
}
[[gnu::always_inline]] inline float Sum(F8 v) {
  const F4 lo = __builtin_shufflevector(v, v, 0, 1, 2, 3);
  const F4 hi = __builtin_shufflevector(v, v, 4, 5, 6, 7);
  return Sum(F4(lo + hi));
}
[[gnu::always_inline]] inline float Sum(F16 v) {
  const F8 lo = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7);
  const F8 hi = __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
  return Sum(F8(lo + hi));
}
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline V Select(M mask, V v) {
  M bits;
  std::memcpy(&bits, &v, sizeof(bits));
  bits &= mask;
  V r;
  std::memcpy(&r, &bits, sizeof(r));
  return r;
}

// a * b + c per lane: two roundings in the four-lane passes, one (a fused multiply-add) in
// the eight- and sixteen-lane ones, which run only where the processor has FMA and are
// compiled to contract it (this file is built with -ffp-contract=fast, see
// server/core/CMakeLists.txt; the four-lane passes have no FMA to contract into).
template <typename V>
[[gnu::always_inline]] inline V MulAdd(V a, V b, V c) {
  return a * b + c;
}

// exp(x) for x <= 0 per lane (results below exp(-87) flush to about 1e-38): Cody-Waite
// reduction x = k ln 2 + r, |r| <= ln 2 / 2, and Cephes' degree-7 polynomial for exp(r),
// the scheme of Eigen's vectorised exp (relative error about 2e-7). A pure function of x, so
// every call order gives the same bits.
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline V ExpNonPositive(V x) {
  const V lo = Splat<V>(-87.0f);
  x = x < lo ? lo : x;
  const V magic = Splat<V>(12582912.0f);  // 1.5 * 2^23: adding it rounds to an integer
  V k = MulAdd(x, Splat<V>(1.44269504088896341f), magic);
  k = k - magic;
  V r = MulAdd(k, Splat<V>(-0.693359375f), x);
  r = MulAdd(k, Splat<V>(2.12194440e-4f), r);
  V p = Splat<V>(1.9875691500e-4f);
  p = MulAdd(p, r, Splat<V>(1.3981999507e-3f));
  p = MulAdd(p, r, Splat<V>(8.3334519073e-3f));
  p = MulAdd(p, r, Splat<V>(4.1665795894e-2f));
  p = MulAdd(p, r, Splat<V>(1.6666665459e-1f));
  p = MulAdd(p, r, Splat<V>(5.0000001201e-1f));
  const V e = MulAdd(p, r * r, r) + Splat<V>(1.0f);
  const M bits = (__builtin_convertvector(k, M) + 127) << 23;
  V scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return e * scale;
}

// WeighPass over vectors V.
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline PlaneMoments WeighPassOf(const Eigen::Vector3f& o, float cutoff2,
                                                       float neg_inv_h2, Scratch* scratch) {
  constexpr std::size_t kStep = kLanesOf<V>;
  const std::size_t n = scratch->padded();
  scratch->w.resize(n);
  const float* gx = scratch->gx.data();
  const float* gy = scratch->gy.data();
  const float* gz = scratch->gz.data();
  float* wp = scratch->w.data();
  const V ox = Splat<V>(o.x()), oy = Splat<V>(o.y()), oz = Splat<V>(o.z());
  const V c2 = Splat<V>(cutoff2), scale = Splat<V>(neg_inv_h2);
  V sw{}, sx{}, sy{}, sz{}, sxx{}, sxy{}, sxz{}, syy{}, syz{}, szz{};
  M count{};
  for (std::size_t i = 0; i < n; i += kStep) {
    const V dx = Load<V>(gx + i) - ox;
    const V dy = Load<V>(gy + i) - oy;
    const V dz = Load<V>(gz + i) - oz;
    const V d2 = MulAdd(dz, dz, MulAdd(dy, dy, dx * dx));
    const M inside = d2 <= c2;
    const V w = Select(inside, ExpNonPositive(d2 * scale));
    count -= inside;
    Store(wp + i, w);
    const V wx = w * dx, wy = w * dy, wz = w * dz;
    sw += w;
    sx += wx;
    sy += wy;
    sz += wz;
    sxx = MulAdd(wx, dx, sxx);
    sxy = MulAdd(wx, dy, sxy);
    sxz = MulAdd(wx, dz, sxz);
    syy = MulAdd(wy, dy, syy);
    syz = MulAdd(wy, dz, syz);
    szz = MulAdd(wz, dz, szz);
  }
  PlaneMoments m;
  m.w = Sum(sw);
  m.x = Sum(sx);
  m.y = Sum(sy);
  m.z = Sum(sz);
  m.xx = Sum(sxx);
  m.xy = Sum(sxy);
  m.xz = Sum(sxz);
  m.yy = Sum(syy);
  m.yz = Sum(syz);
  m.zz = Sum(szz);
  m.samples = 0;
  for (std::size_t lane = 0; lane < kStep; ++lane) m.samples += count[lane];
  return m;
}

// The moments of the degree-2 fit in one fused pass: with (u, v) = (d . eu, d . ev) / h - (u0,
// v0) and f = d . n - f0 for the offset d of each sample from the weight centre (offset `o`
// from the gather centre), sums of w u^a v^b (a + b <= 4, in `uv`, order 1, u, v, uu, uv, vv,
// uuu, uuv, uvv, vvv, u4, u3v, u2v2, uv3, v4) and of w f u^a v^b (a + b <= 2, in `fuv`, order
// 1, u, v, uu, uv, vv). With kSpread also sum w^2 and sum w f^2 (in `spread`), from which the
// shrunk fit estimates the noise and the variance of the fitted height.
template <typename V, bool kSpread>
[[gnu::always_inline]] inline void PolynomialPassOf(const Eigen::Vector3f& o,
                                                    const Eigen::Vector3f& euh,
                                                    const Eigen::Vector3f& evh,
                                                    const Eigen::Vector3f& nf, float u0, float v0,
                                                    float f0, const Scratch& scratch, double uv[15],
                                                    double fuv[6], double spread[2]) {
  constexpr std::size_t kStep = kLanesOf<V>;
  const std::size_t n = scratch.padded();
  const float* gx = scratch.gx.data();
  const float* gy = scratch.gy.data();
  const float* gz = scratch.gz.data();
  const float* wp = scratch.w.data();
  const V ox = Splat<V>(o.x()), oy = Splat<V>(o.y()), oz = Splat<V>(o.z());
  V s[15] = {};
  V t[6] = {};
  V ww = {}, wff = {};
  for (std::size_t i = 0; i < n; i += kStep) {
    const V dx = Load<V>(gx + i) - ox;
    const V dy = Load<V>(gy + i) - oy;
    const V dz = Load<V>(gz + i) - oz;
    const V w = Load<V>(wp + i);
    const V u = MulAdd(dz, Splat<V>(euh.z()),
                       MulAdd(dy, Splat<V>(euh.y()), MulAdd(dx, Splat<V>(euh.x()), Splat<V>(-u0))));
    const V v = MulAdd(dz, Splat<V>(evh.z()),
                       MulAdd(dy, Splat<V>(evh.y()), MulAdd(dx, Splat<V>(evh.x()), Splat<V>(-v0))));
    const V f = MulAdd(dz, Splat<V>(nf.z()),
                       MulAdd(dy, Splat<V>(nf.y()), MulAdd(dx, Splat<V>(nf.x()), Splat<V>(-f0))));
    const V wu = w * u, wv = w * v;
    const V wuu = wu * u, wuv = wu * v, wvv = wv * v;
    const V uu = u * u, uv2 = u * v, vv = v * v;
    s[0] += w;
    s[1] += wu;
    s[2] += wv;
    s[3] += wuu;
    s[4] += wuv;
    s[5] += wvv;
    s[6] = MulAdd(wuu, u, s[6]);
    s[7] = MulAdd(wuu, v, s[7]);
    s[8] = MulAdd(wuv, v, s[8]);
    s[9] = MulAdd(wvv, v, s[9]);
    s[10] = MulAdd(wuu, uu, s[10]);
    s[11] = MulAdd(wuu, uv2, s[11]);
    s[12] = MulAdd(wuu, vv, s[12]);
    s[13] = MulAdd(wuv, vv, s[13]);
    s[14] = MulAdd(wvv, vv, s[14]);
    t[0] = MulAdd(w, f, t[0]);
    t[1] = MulAdd(wu, f, t[1]);
    t[2] = MulAdd(wv, f, t[2]);
    t[3] = MulAdd(wuu, f, t[3]);
    t[4] = MulAdd(wuv, f, t[4]);
    t[5] = MulAdd(wvv, f, t[5]);
    if constexpr (kSpread) {
      ww = MulAdd(w, w, ww);
      wff = MulAdd(w * f, f, wff);
    }
  }
  for (int j = 0; j < 15; ++j) uv[j] = Sum(s[j]);
  for (int j = 0; j < 6; ++j) fuv[j] = Sum(t[j]);
  if constexpr (kSpread) {
    spread[0] = Sum(ww);
    spread[1] = Sum(wff);
  }
}

[[SCANCLEAN_TARGET_AVX512]] PlaneMoments WeighPass16(const Eigen::Vector3f& o, float cutoff2,
                                                     float neg_inv_h2, Scratch* scratch) {
  return WeighPassOf<F16>(o, cutoff2, neg_inv_h2, scratch);
}
template <bool kSpread>
[[SCANCLEAN_TARGET_AVX512]] void PolynomialPass16(const Eigen::Vector3f& o,
                                                  const Eigen::Vector3f& euh,
                                                  const Eigen::Vector3f& evh,
                                                  const Eigen::Vector3f& nf, float u0, float v0,
                                                  float f0, const Scratch& scratch, double uv[15],
                                                  double fuv[6], double spread[2]) {
  PolynomialPassOf<F16, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}
[[SCANCLEAN_TARGET_AVX2]] PlaneMoments WeighPass8(const Eigen::Vector3f& o, float cutoff2,
                                                  float neg_inv_h2, Scratch* scratch) {
  return WeighPassOf<F8>(o, cutoff2, neg_inv_h2, scratch);
}
PlaneMoments WeighPass4(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2,
                        Scratch* scratch) {
  return WeighPassOf<F4>(o, cutoff2, neg_inv_h2, scratch);
}
template <bool kSpread>
[[SCANCLEAN_TARGET_AVX2]] void PolynomialPass8(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                                               const Eigen::Vector3f& evh,
                                               const Eigen::Vector3f& nf, float u0, float v0,
                                               float f0, const Scratch& scratch, double uv[15],
                                               double fuv[6], double spread[2]) {
  PolynomialPassOf<F8, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}
template <bool kSpread>
void PolynomialPass4(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                     const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0, float v0,
                     float f0, const Scratch& scratch, double uv[15], double fuv[6],
                     double spread[2]) {
  PolynomialPassOf<F4, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}

// One fused pass over the gathered samples for weights centred at x_r (offset `o` from the
// gather centre): scratch w receives the Gaussian weights (0 beyond the cutoff and for pads),
// the result the moments of the reference plane.
PlaneMoments WeighPass(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2,
                       Scratch* scratch) {
  if (kWidestLanes) return WeighPass16(o, cutoff2, neg_inv_h2, scratch);
  return kWideLanes ? WeighPass8(o, cutoff2, neg_inv_h2, scratch)
                    : WeighPass4(o, cutoff2, neg_inv_h2, scratch);
}

// The moments of the degree-2 fit (see PolynomialPassOf).
template <bool kSpread>
void PolynomialPass(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                    const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0, float v0,
                    float f0, const Scratch& scratch, double uv[15], double fuv[6],
                    double spread[2]) {
  if (kWidestLanes) {
    PolynomialPass16<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  } else if (kWideLanes) {
    PolynomialPass8<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  } else {
    PolynomialPass4<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  }
}

template void PolynomialPass<false>(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                                    const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0,
                                    float v0, float f0, const Scratch& scratch, double uv[15],
                                    double fuv[6], double spread[2]);
template void PolynomialPass<true>(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                                   const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0,
                                   float v0, float f0, const Scratch& scratch, double uv[15],
                                   double fuv[6], double spread[2]);

}  // namespace mls_internal
}  // namespace scanclean
