// Automatic hole filling (paper §5.7) on surfaces with known geometry and on real scans, side
// by side with the peers a user would otherwise reach for: PCL's MovingLeastSquares with
// VOXEL_GRID_DILATION upsampling and Open3D's screened Poisson reconstruction sampled back to
// points, each at its best setting of a grid, in one run.
//
// Every true surface is a triangle mesh with exact distances (MeshSurface of
// tests/bench/eval_family.h): fine tessellations of a sphere, a torus and a bumpy blob, the
// CAD part fandisk.obj (creases and corners) and the Stanford bunny bun_zipper.ply (both from
// ../shared/data/scans, skipped when absent). Points are sampled uniformly by area
// (spacing a = sqrt(area / points)), displaced along the normal by Gaussian noise, and holes of
// known size are cut out: discs (every sample within D/2 of a centre) and irregular unions of
// five smaller balls inside a disc of diameter D. Distances to the truth are exact
// point-to-triangle distances.
//
// Scores, the same for every method: the new points are those a method adds where points are
// missing (ours: the Edit; a peer: its output points at least `gap` spacings from every input
// point, the rule ours follows);
//   coverage  share of the removed true samples with a new point within 1.5 a;
//   distance  of the new points to the true surface: mean, 95th percentile, max (in a);
//   away      share of new points more than 2 a from every removed sample (the bunny's own
//             open base is a hole too: new points there are counted apart and left out).
// Peers at the best setting of their grid: the highest coverage, ties (within half a per cent)
// broken by the lower mean distance.
//
// Modes:
//   shapes    the generated surfaces and the bunny, five holes each (10-40 a across), ours with
//             and without normals, both peers;
//   scan      the real range scan bun000.ply with its occlusion holes, distances to bun_zipper;
//   outliers  a noisy scan with outliers after heavy outlier removal (paper Fig. 17);
//   scale     1M points with five holes 40 a across: time and peak memory of ours alone (run
//             one configuration per process: the peak is the process's);
//   slices    a slice of the distance volume through a hole of the sphere before and after the
//             diffusion (paper Figs. 10-11), written to the PNG named after the mode.
// Flags: --points N (samples per surface, default 60000; scale: 1000000), --seeds a,b,c (sampling,
// noise and hole placement; default: three fresh seeds of the family's reporting range, drawn
// per run and printed; the defaults were chosen on seeds 1 and 2 of the tuning range),
// --threads T (0 = every core), --shared DIR (default ../shared), --no-pcl, --no-open3d,
// --python EXE, --open3d-script FILE, --work DIR (scratch files for Open3D), --depths a,b
// (Open3D's Poisson depths, default 7,8,9,10), --normals 0|1
// (scale), --shapes a,b (subset of sphere,torus,blob,fandisk,bunny).
// Output: markdown tables on stdout, progress on stderr.
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <numbers>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/render/image.h"
#include "client/render/slice_image.h"
#include "server/core/cell_size.h"
#include "server/core/edit.h"
#include "server/core/hash_grid.h"
#include "server/core/io/point_file.h"
#include "server/core/kd_index.h"
#include "server/core/memory.h"
#include "server/core/point_set.h"
#include "server/core/point_view.h"
#include "server/core/sample_scan.h"
#include "server/core/selection.h"
#include "server/core/spacing.h"
#include "server/tools/fill_holes.h"
#include "server/tools/registry.h"
#include "tests/bench/dry_run.h"
#include "tests/bench/eval_family.h"
#include "tests/bench/fill_eval_peers.h"

namespace scanclean::bench {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kPi = std::numbers::pi;
constexpr double kInf = std::numeric_limits<double>::infinity();

double MsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

double ProcessCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return 1e3 * static_cast<double>(t.tv_sec) + 1e-6 * static_cast<double>(t.tv_nsec);
}

void Progress(const std::string& what) { std::fprintf(stderr, "[fill_eval] %s\n", what.c_str()); }

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "fill_eval: %s\n", what.c_str());
  std::exit(1);
}

struct Args {
  std::string mode = "shapes";
  std::vector<std::string> positional;
  std::size_t points = 60000;
  bool points_given = false;
  std::vector<std::uint64_t> seeds;  // empty: three fresh reporting seeds
  int threads = 0;
  std::string shared = "../shared";
  bool pcl = true;
  bool open3d = true;
  std::string python = "/usr/bin/python3";
  std::string open3d_script = "tests/bench/fill_eval_open3d.py";
  std::string work = "";
  std::string depths = "7,8,9,10";  // Open3D's Poisson depths
  int normals = 1;
  std::set<std::string> shapes = {"sphere", "torus", "blob", "fandisk", "bunny"};
};

// ---------------------------------------------------------------------------------------------
// True surfaces as triangle meshes.

struct Mesh {
  std::vector<Eigen::Vector3d> v;
  std::vector<std::array<int, 3>> f;
};

// A true surface: the mesh with exact point-to-triangle distances and area-uniform samples
// (MeshSurface, eval_family.h), and the endpoints of its open boundary edges (the bunny's base)
// where new points are counted apart.
class TrueMesh {
 public:
  explicit TrueMesh(const Mesh& mesh) : surface_(mesh.v, Triangles(mesh)) {
    std::map<std::pair<int, int>, int> edges;
    for (const auto& t : mesh.f) {
      for (int e = 0; e < 3; ++e) {
        const int i = t[e], j = t[(e + 1) % 3];
        ++edges[{std::min(i, j), std::max(i, j)}];
      }
    }
    for (const auto& [e, count] : edges) {
      if (count == 1) {
        boundary_.push_back(mesh.v[e.first].cast<float>());
        boundary_.push_back(mesh.v[e.second].cast<float>());
      }
    }
  }

  double area() const { return surface_.Area(); }
  std::span<const Eigen::Vector3f> boundary() const { return boundary_; }
  double Distance(const Eigen::Vector3d& p) const { return surface_.Distance(p); }
  // A point uniform by area and its triangle's normal.
  std::pair<Eigen::Vector3d, Eigen::Vector3d> Sample(std::mt19937_64& rng) const {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double pick = u(rng), r1 = u(rng), r2 = u(rng);
    return surface_.SampleAt(pick, r1, r2);
  }

 private:
  static std::vector<MeshSurface::Triangle> Triangles(const Mesh& mesh) {
    std::vector<MeshSurface::Triangle> out;
    out.reserve(mesh.f.size());
    for (const auto& t : mesh.f) {
      out.push_back({static_cast<std::uint32_t>(t[0]), static_cast<std::uint32_t>(t[1]),
                     static_cast<std::uint32_t>(t[2])});
    }
    return out;
  }

  MeshSurface surface_;
  std::vector<Eigen::Vector3f> boundary_;
};

// An icosahedron subdivided `levels` times, on the unit sphere, each vertex moved to
// radius(direction).
Mesh Icosphere(int levels, const std::function<double(const Eigen::Vector3d&)>& radius) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  Mesh m;
  m.v = {{-1, t, 0},  {1, t, 0},  {-1, -t, 0}, {1, -t, 0}, {0, -1, t},  {0, 1, t},
         {0, -1, -t}, {0, 1, -t}, {t, 0, -1},  {t, 0, 1},  {-t, 0, -1}, {-t, 0, 1}};
  for (auto& p : m.v) p.normalize();
  m.f = {{0, 11, 5},  {0, 5, 1},  {0, 1, 7},  {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
         {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
         {3, 8, 9},   {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  for (int l = 0; l < levels; ++l) {
    std::map<std::pair<int, int>, int> mid;
    auto middle = [&](int a, int b) {
      const auto key = std::make_pair(std::min(a, b), std::max(a, b));
      if (auto it = mid.find(key); it != mid.end()) return it->second;
      m.v.push_back((m.v[a] + m.v[b]).normalized());
      return mid[key] = static_cast<int>(m.v.size() - 1);
    };
    std::vector<std::array<int, 3>> next;
    for (const auto& f : m.f) {
      const int a = middle(f[0], f[1]), b = middle(f[1], f[2]), c = middle(f[2], f[0]);
      next.push_back({f[0], a, c});
      next.push_back({f[1], b, a});
      next.push_back({f[2], c, b});
      next.push_back({a, b, c});
    }
    m.f = std::move(next);
  }
  for (auto& p : m.v) p *= radius(p);
  return m;
}

Mesh Torus(double major, double minor, int nu, int nv) {
  Mesh m;
  for (int i = 0; i < nu; ++i) {
    const double u = 2 * kPi * i / nu;
    for (int j = 0; j < nv; ++j) {
      const double w = 2 * kPi * j / nv;
      m.v.emplace_back((major + minor * std::cos(w)) * std::cos(u),
                       (major + minor * std::cos(w)) * std::sin(u), minor * std::sin(w));
    }
  }
  auto at = [&](int i, int j) { return ((i + nu) % nu) * nv + (j + nv) % nv; };
  for (int i = 0; i < nu; ++i) {
    for (int j = 0; j < nv; ++j) {
      m.f.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.f.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
  }
  return m;
}

// Vertices and faces of an OBJ file (v and f lines; polygons fanned).
std::optional<Mesh> ReadObj(const std::string& path) {
  std::ifstream in(path);
  if (!in) return std::nullopt;
  Mesh m;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string tag;
    s >> tag;
    if (tag == "v") {
      Eigen::Vector3d p;
      s >> p.x() >> p.y() >> p.z();
      m.v.push_back(p);
    } else if (tag == "f") {
      std::vector<int> idx;
      std::string tok;
      while (s >> tok) idx.push_back(std::stoi(tok.substr(0, tok.find('/'))) - 1);
      for (std::size_t k = 2; k < idx.size(); ++k) m.f.push_back({idx[0], idx[k - 1], idx[k]});
    }
  }
  return m;
}

// The triangles of a PLY mesh (ReadPlyMesh, eval_family.h) as a Mesh.
std::optional<Mesh> ReadPly(const std::string& path) {
  absl::StatusOr<std::unique_ptr<MeshSurface>> read = ReadPlyMesh(path);
  if (!read.ok()) return std::nullopt;
  Mesh m;
  m.v = (*read)->vertices();
  for (const MeshSurface::Triangle& t : (*read)->triangle_list()) {
    m.f.push_back({static_cast<int>(t[0]), static_cast<int>(t[1]), static_cast<int>(t[2])});
  }
  return m;
}

// Closes the open boundary loops of `mesh` (the bunny's base) with a fan of triangles around
// each loop's centroid, so that the truth has no holes of its own.
Mesh CloseBoundaries(Mesh mesh) {
  std::map<std::pair<int, int>, int> count;
  for (const auto& t : mesh.f) {
    for (int e = 0; e < 3; ++e)
      ++count[{std::min(t[e], t[(e + 1) % 3]), std::max(t[e], t[(e + 1) % 3])}];
  }
  // Directed boundary edges as the triangles traverse them; a loop follows them.
  std::map<int, int> next;
  for (const auto& t : mesh.f) {
    for (int e = 0; e < 3; ++e) {
      const int i = t[e], j = t[(e + 1) % 3];
      if (count[{std::min(i, j), std::max(i, j)}] == 1) next[j] = i;  // reversed: fan faces out
    }
  }
  std::set<int> done;
  for (const auto& [start, unused] : next) {
    if (done.count(start) > 0) continue;
    std::vector<int> loop;
    for (int v = start; done.insert(v).second; v = next.count(v) > 0 ? next[v] : start) {
      loop.push_back(v);
    }
    if (loop.size() < 3) continue;
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int v : loop) c += mesh.v[v];
    mesh.v.push_back(c / static_cast<double>(loop.size()));
    const int centre = static_cast<int>(mesh.v.size() - 1);
    for (std::size_t k = 0; k < loop.size(); ++k) {
      mesh.f.push_back({loop[k], loop[(k + 1) % loop.size()], centre});
    }
  }
  return mesh;
}

// ---------------------------------------------------------------------------------------------
// Clouds with holes of known size.

struct Case {
  std::string name;
  PointSet points;                       // input (local frame = world, origin 0)
  std::vector<Eigen::Vector3f> removed;  // true samples cut out
  std::vector<Eigen::Vector3f> natural;  // boundary of the true surface (open holes of its own)
  double spacing = 0.0;                  // a
  std::size_t holes = 0;
  const TrueMesh* truth = nullptr;
};

struct HoleSpec {
  double diameter;  // in a
  bool irregular;
};

const std::vector<HoleSpec>& Holes() {
  static const std::vector<HoleSpec> holes = {
      {10, false}, {20, true}, {30, false}, {40, true}, {40, false}};
  return holes;
}

// `n` samples of `truth` with noise `noise` (in a along the normal), then the holes cut out.
Case MakeCase(std::string name, const TrueMesh& truth, std::size_t n, double noise,
              const std::vector<HoleSpec>& holes, std::uint64_t seed, bool normals) {
  Case c;
  c.name = std::move(name);
  c.truth = &truth;
  c.spacing = std::sqrt(truth.area() / static_cast<double>(n));
  const double a = c.spacing;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::vector<Eigen::Vector3f> pos(n), nor(n);
  for (std::size_t i = 0; i < n; ++i) {
    const auto [p, q] = truth.Sample(rng);
    pos[i] = (p + noise * a * gauss(rng) * q).cast<float>();
    nor[i] = q.cast<float>();
  }
  KdIndex index;
  if (!index.Build(pos).ok()) Die("index");
  // Geodesic distances over the graph of the 10 nearest samples: a hole is a patch of the
  // surface, not a ball that would cut through a thin part (the bunny's ears) on both sides.
  constexpr int kGraphK = 10;
  std::vector<std::vector<Neighbor>> graph(n);
  for (std::size_t i = 0; i < n; ++i) index.Knn(pos[i], kGraphK + 1, &graph[i]);
  auto geodesic = [&](std::size_t from, double limit) {
    std::vector<std::pair<std::size_t, double>> reached;
    std::map<std::size_t, double> best;
    using Item = std::pair<double, std::size_t>;
    std::vector<Item> heap = {{0.0, from}};
    best[from] = 0.0;
    while (!heap.empty()) {
      std::pop_heap(heap.begin(), heap.end(), std::greater<Item>());
      const auto [d, i] = heap.back();
      heap.pop_back();
      if (d > best[i]) continue;
      reached.emplace_back(i, d);
      for (const Neighbor& m : graph[i]) {
        const double nd = d + std::sqrt(static_cast<double>(m.dist2));
        if (nd > limit) continue;
        auto it = best.find(m.slot);
        if (it != best.end() && it->second <= nd) continue;
        best[m.slot] = nd;
        heap.emplace_back(nd, m.slot);
        std::push_heap(heap.begin(), heap.end(), std::greater<Item>());
      }
    }
    return reached;
  };
  std::vector<std::uint8_t> cut(n, 0);
  std::vector<std::pair<Eigen::Vector3f, double>> placed;
  std::uniform_int_distribution<std::size_t> pick(0, n - 1);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (const HoleSpec& h : holes) {
    const double r = 0.5 * h.diameter * a;
    for (int attempt = 0; attempt < 1000; ++attempt) {
      const std::size_t centre = pick(rng);
      bool clear = true;
      for (const auto& [q, rq] : placed) {
        if ((q - pos[centre]).norm() < r + rq + 8 * a) clear = false;
      }
      if (!clear) continue;
      placed.emplace_back(pos[centre], r);
      if (!h.irregular) {
        for (const auto& [i, d] : geodesic(centre, r)) cut[i] = 1;
      } else {
        // Five smaller geodesic discs whose centres lie within r - r_k of the hole's centre:
        // the union stays within the diameter D.
        for (int k = 0; k < 5; ++k) {
          const double rk = (0.2 + 0.15 * u(rng)) * h.diameter * a;
          const auto around = geodesic(centre, r - rk);
          const std::size_t at =
              around[static_cast<std::size_t>(u(rng) * around.size()) % around.size()].first;
          for (const auto& [i, d] : geodesic(at, rk)) cut[i] = 1;
        }
      }
      ++c.holes;
      break;
    }
  }
  c.points = PointSet();
  if (normals) c.points.EnableNormals();
  for (std::size_t i = 0; i < n; ++i) {
    if (cut[i] != 0) {
      c.removed.push_back(pos[i]);
      continue;
    }
    const Slot s = c.points.Add(pos[i]);
    if (normals) c.points.mutable_normals()[s] = nor[i];
  }
  c.natural.assign(truth.boundary().begin(), truth.boundary().end());
  return c;
}

// ---------------------------------------------------------------------------------------------
// Scores.

struct Score {
  bool ok = false;
  std::string error;
  std::string setting;
  std::size_t added = 0;
  std::size_t natural = 0;  // new points in the true surface's own open holes (left out)
  double coverage = 0.0;
  double mean = 0.0, p95 = 0.0, max = 0.0;  // in a
  double away = 0.0;
  double mean_in = 0.0;  // mean distance of the new points within 2 a of a removed sample
  double ms = 0.0, cpu_ms = 0.0;
  std::size_t filled = 0;  // holes our tool filled
};

// The points of `out` at least gap * a from every input point: where the method added points.
std::vector<Eigen::Vector3f> NewPoints(const Case& c, std::span<const Eigen::Vector3f> out) {
  KdIndex index;
  if (!index.Build(c.points).ok()) Die("index");
  const double gap = FillHolesOptions{}.gap * c.spacing;
  std::vector<Eigen::Vector3f> fresh;
  std::vector<Neighbor> nn;
  for (const Eigen::Vector3f& p : out) {
    index.Knn(p, 1, &nn);
    if (!nn.empty() && std::sqrt(nn[0].dist2) >= gap) fresh.push_back(p);
  }
  return fresh;
}

// With FILL_EVAL_DUMP=DIR in the environment, the input, the removed samples and every
// method's new points of each case are written there as PLY files (for pictures and debugging).
void Dump(const Case& c, const std::string& what, std::span<const Eigen::Vector3f> pts) {
  const char* dir = std::getenv("FILL_EVAL_DUMP");
  if (dir == nullptr) return;
  PointSet set;
  for (const Eigen::Vector3f& p : pts) set.Add(p);
  std::string name = absl::StrCat(dir, "/", c.name, "_", what, ".ply");
  std::replace(name.begin(), name.end(), ' ', '_');
  std::replace(name.begin(), name.end(), '#', 's');
  (void)WritePointFile(set, name);
}

Score Evaluate(const Case& c, std::vector<Eigen::Vector3f> fresh) {
  Score s;
  s.ok = true;
  const double a = c.spacing;
  std::vector<Neighbor> nn;
  if (!c.natural.empty()) {
    KdIndex natural;
    if (!natural.Build(c.natural).ok()) Die("index");
    std::vector<Eigen::Vector3f> kept;
    for (const Eigen::Vector3f& p : fresh) {
      natural.Knn(p, 1, &nn);
      if (!nn.empty() && std::sqrt(nn[0].dist2) < 13 * a) {
        ++s.natural;
      } else {
        kept.push_back(p);
      }
    }
    fresh = std::move(kept);
  }
  s.added = fresh.size();
  if (fresh.empty()) return s;
  KdIndex fresh_index, removed_index;
  if (!fresh_index.Build(fresh).ok()) Die("index");
  const bool any_removed = !c.removed.empty();
  if (any_removed && !removed_index.Build(c.removed).ok()) Die("index");
  std::size_t covered = 0;
  for (const Eigen::Vector3f& r : c.removed) {
    fresh_index.Knn(r, 1, &nn);
    if (!nn.empty() && std::sqrt(nn[0].dist2) <= 1.5 * a) ++covered;
  }
  s.coverage = any_removed ? static_cast<double>(covered) / c.removed.size() : 0.0;
  std::vector<double> d(fresh.size());
  std::size_t away = 0;
  double sum_in = 0.0;
  for (std::size_t i = 0; i < fresh.size(); ++i) {
    d[i] = c.truth->Distance(fresh[i].cast<double>()) / a;
    bool in_hole = !any_removed;
    if (any_removed) {
      removed_index.Knn(fresh[i], 1, &nn);
      in_hole = !nn.empty() && std::sqrt(nn[0].dist2) <= 2.0 * a;
      if (!in_hole) ++away;
    }
    if (in_hole) sum_in += d[i];
  }
  const std::size_t in = fresh.size() - away;
  s.mean_in = in > 0 ? sum_in / static_cast<double>(in) : kInf;
  std::sort(d.begin(), d.end());
  double sum = 0.0;
  for (double x : d) sum += x;
  s.mean = sum / d.size();
  s.p95 = d[static_cast<std::size_t>(0.95 * static_cast<double>(d.size() - 1))];
  s.max = d.back();
  s.away = any_removed ? static_cast<double>(away) / fresh.size() : 0.0;
  return s;
}

// Ours at defaults through the tool's entry point.
Score RunOurs(const Case& c, int threads, const FillHolesOptions& base = {}) {
  HashGrid grid(2.0f * EstimateCellSize(c.points));
  grid.Build(c.points);
  Selection selection;
  const PointView view{c.points, grid, selection};
  FillHolesOptions options = base;
  options.threads = threads;
  FillHolesReport report;
  const auto start = Clock::now();
  const double cpu = ProcessCpuMs();
  absl::StatusOr<Edit> edit = FillHolesByDiffusion(view, {}, options, nullptr, &report);
  const double ms = MsSince(start), cpu_ms = ProcessCpuMs() - cpu;
  if (!edit.ok()) {
    Score s;
    s.error = std::string(edit.status().message());
    return s;
  }
  if (const char* dir = std::getenv("FILL_EVAL_DUMP"); dir != nullptr) {
    std::string name = absl::StrCat(dir, "/", c.name, "_input.ply");
    std::replace(name.begin(), name.end(), ' ', '_');
    std::replace(name.begin(), name.end(), '#', 's');
    (void)WritePointFile(c.points, name);
  }
  Dump(c, "removed", c.removed);
  Dump(c, c.points.has_normals() ? "ours" : "ours_no_normals", edit->added.positions);
  Score s = Evaluate(c, edit->added.positions);
  s.ms = ms;
  s.cpu_ms = cpu_ms;
  s.filled = report.filled;
  s.setting = "defaults";
  return s;
}

bool Better(const Score& a, const Score& b) {
  if (!b.ok) return a.ok;
  if (!a.ok) return false;
  if (std::abs(a.coverage - b.coverage) > 0.005) return a.coverage > b.coverage;
  return a.mean < b.mean;
}

Score RunPcl(const Case& c, int threads) {
  Score best;
  best.error = "no setting ran";
  std::vector<Eigen::Vector3f> input(c.points.positions().begin(), c.points.positions().end());
  for (double radius : {3.0, 6.0}) {
    for (int iterations : {3, 10}) {
      const double voxel = 1.0;
      Progress(absl::StrFormat("  PCL MLS r=%ga voxel=%ga dilation=%d", radius, voxel, iterations));
      const double cpu = ProcessCpuMs();
      PeerCloud out =
          UpsampleWithPclMls(input, radius * c.spacing, voxel * c.spacing, iterations, threads);
      const double cpu_ms = ProcessCpuMs() - cpu;
      if (!out.ok) {
        best.error = out.error;
        continue;
      }
      Score s = Evaluate(c, NewPoints(c, out.points));
      s.ms = out.ms;
      s.cpu_ms = cpu_ms;
      s.setting = absl::StrFormat("r=%ga v=%ga n=%d", radius, voxel, iterations);
      if (Better(s, best)) best = s;
    }
  }
  return best;
}

Score RunOpen3d(const Case& c, const Args& args, bool estimate_normals) {
  Score best;
  best.error = "Open3D did not run";
  const std::string dir =
      args.work.empty() ? std::filesystem::temp_directory_path().string() : args.work;
  const std::string tag = absl::StrCat(dir, "/fill_eval_", ::getpid(), "_", c.name);
  const std::string ply = tag + ".ply";
  if (!WritePointFile(c.points, ply).ok()) {
    best.error = "cannot write " + ply;
    return best;
  }
  const std::string& depths = args.depths;
  const std::string trims = "0,0.02";
  const std::string command = absl::StrCat("'", args.python, "' '", args.open3d_script, "' '", ply,
                                           "' '", tag, "' ", absl::StrFormat("%.9g", c.spacing),
                                           " ", depths, " ", trims, " ", estimate_normals ? 16 : 0);
  Progress("  Open3D Poisson " + depths + " x trim " + trims);
  FILE* pipe = ::popen(command.c_str(), "r");
  std::string json;
  if (pipe != nullptr) {
    char buf[4096];
    while (std::fgets(buf, sizeof buf, pipe) != nullptr) json += buf;
    if (::pclose(pipe) != 0) json.clear();
  }
  std::filesystem::remove(ply);
  if (json.empty()) {
    best.error = "Open3D run failed: " + command;
    return best;
  }
  const nlohmann::json parsed = nlohmann::json::parse(json);
  std::size_t i = 0;
  for (const auto& setting : parsed["settings"]) {
    const std::string bin = absl::StrCat(tag, "_", i++, ".bin");
    std::vector<float> xyz;
    {
      std::ifstream in(bin, std::ios::binary | std::ios::ate);
      const std::streamsize bytes = in.tellg();
      in.seekg(0);
      xyz.resize(static_cast<std::size_t>(std::max<std::streamsize>(bytes, 0)) / sizeof(float));
      in.read(reinterpret_cast<char*>(xyz.data()),
              static_cast<std::streamsize>(xyz.size() * sizeof(float)));
    }
    std::filesystem::remove(bin);
    std::vector<Eigen::Vector3f> pts(xyz.size() / 3);
    for (std::size_t k = 0; k < pts.size(); ++k) {
      pts[k] = Eigen::Vector3f(xyz[3 * k], xyz[3 * k + 1], xyz[3 * k + 2]);
    }
    Score s = Evaluate(c, NewPoints(c, pts));
    s.ms = setting[2].get<double>();
    s.cpu_ms = kInf;  // a separate process
    s.setting =
        absl::StrFormat("depth %d trim %g", setting[0].get<int>(), setting[1].get<double>());
    if (Better(s, best)) best = s;
  }
  return best;
}

// ---------------------------------------------------------------------------------------------
// Tables.

std::string Cell(double v, int digits = 3) {
  return std::isfinite(v) ? absl::StrFormat("%.*f", digits, v) : "n/a";
}

void PrintHeader() {
  std::printf(
      "| cloud | method | setting | holes filled | new points | coverage | mean | p95 | max | "
      "away | mean in holes | wall ms | CPU ms |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
}

void PrintRow(const Case& c, const std::string& method, const Score& s) {
  if (!s.ok) {
    std::printf("| %s | %s | %s | | | | | | | | | | |\n", c.name.c_str(), method.c_str(),
                s.error.c_str());
    return;
  }
  std::printf("| %s | %s | %s | %s | %zu%s | %s | %s | %s | %s | %s %% | %s | %.0f | %s |\n",
              c.name.c_str(), method.c_str(), s.setting.c_str(),
              s.filled > 0 || method.rfind("ours", 0) == 0
                  ? absl::StrFormat("%zu / %zu", s.filled, c.holes).c_str()
                  : "",
              s.added, s.natural > 0 ? absl::StrFormat(" (+%zu base)", s.natural).c_str() : "",
              Cell(s.coverage, 4).c_str(), Cell(s.mean).c_str(), Cell(s.p95).c_str(),
              Cell(s.max).c_str(), Cell(100.0 * s.away, 2).c_str(), Cell(s.mean_in).c_str(), s.ms,
              std::isfinite(s.cpu_ms) ? absl::StrFormat("%.0f", s.cpu_ms).c_str() : "n/a");
  std::fflush(stdout);
}

struct Tally {
  // Worst values of ours over the clouds, and the rows where a peer beat us.
  double coverage = 1.0, mean = 0.0, p95 = 0.0, away = 0.0;
  std::vector<std::string> peer_wins;
};

void Account(Tally* t, const Case& c, const Score& ours,
             const std::vector<std::pair<std::string, Score>>& peers) {
  if (!ours.ok) return;
  t->coverage = std::min(t->coverage, ours.coverage);
  t->mean = std::max(t->mean, ours.mean);
  t->p95 = std::max(t->p95, ours.p95);
  t->away = std::max(t->away, ours.away);
  for (const auto& [name, p] : peers) {
    if (!p.ok) continue;
    if (p.coverage > ours.coverage + 1e-9 || p.mean < ours.mean || p.mean_in < ours.mean_in) {
      t->peer_wins.push_back(absl::StrFormat(
          "%s: %s (coverage %.4f vs ours %.4f, mean %.3f vs %.3f, in holes %.3f vs %.3f)", c.name,
          name, p.coverage, ours.coverage, p.mean, ours.mean, p.mean_in, ours.mean_in));
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Modes.

int Shapes(const Args& args) {
  std::vector<std::pair<std::string, std::unique_ptr<TrueMesh>>> surfaces;
  auto want = [&](const std::string& s) { return args.shapes.count(s) > 0; };
  if (want("sphere")) {
    surfaces.emplace_back("sphere", std::make_unique<TrueMesh>(
                                        Icosphere(7, [](const Eigen::Vector3d&) { return 1.0; })));
  }
  if (want("torus")) {
    surfaces.emplace_back("torus", std::make_unique<TrueMesh>(Torus(1.0, 0.35, 900, 300)));
  }
  if (want("blob")) {
    surfaces.emplace_back("blob",
                          std::make_unique<TrueMesh>(Icosphere(7, [](const Eigen::Vector3d& d) {
                            return 1.0 + 0.12 * std::sin(3 * d.x() + 0.5) * std::sin(4 * d.y()) +
                                   0.08 * std::sin(5 * d.z() + 1.0);
                          })));
  }
  const std::string scans = args.shared + "/data/scans";
  if (want("fandisk")) {
    if (std::optional<Mesh> m = ReadObj(scans + "/fandisk.obj"); m.has_value() && !m->f.empty()) {
      surfaces.emplace_back("fandisk", std::make_unique<TrueMesh>(*std::move(m)));
    } else {
      Progress("fandisk.obj not found: skipped");
    }
  }
  if (want("bunny")) {
    if (std::optional<Mesh> m = ReadPly(scans + "/bun_zipper.ply");
        m.has_value() && !m->f.empty()) {
      // Its five holes in the base closed by flat fans: a truth without holes of its own.
      surfaces.emplace_back("bunny", std::make_unique<TrueMesh>(CloseBoundaries(*std::move(m))));
    } else {
      Progress("bun_zipper.ply not found: skipped");
    }
  }
  std::printf(
      "### Generated surfaces and the bunny: %zu samples each, noise 0.1 a, five holes "
      "(10, 20, 30, 40, 40 a across; the second and fourth irregular)\n\n",
      args.points);
  std::printf("Seeds %s; PCL %s; distances and sizes in spacings a.\n\n",
              absl::StrJoin(args.seeds, ",").c_str(),
              PclVersion().empty() ? "not found" : PclVersion().c_str());
  PrintHeader();
  Tally with_normals, without_normals;
  for (const auto& [name, truth] : surfaces) {
    for (std::uint64_t seed : args.seeds) {
      for (bool normals : {true, false}) {
        Case c = MakeCase(absl::StrCat(name, " #", seed), *truth, args.points, 0.1, Holes(), seed,
                          normals);
        Progress(absl::StrFormat("%s, %s: %zu points, %zu removed, a = %.5g", c.name,
                                 normals ? "normals" : "no normals", c.points.size(),
                                 c.removed.size(), c.spacing));
        const Score ours = RunOurs(c, args.threads);
        PrintRow(c, normals ? "ours" : "ours, no normals", ours);
        std::vector<std::pair<std::string, Score>> peers;
        if (args.pcl && normals) {
          peers.emplace_back("PCL MLS", RunPcl(c, args.threads));
          PrintRow(c, "PCL MLS voxel-grid dilation", peers.back().second);
        }
        if (args.open3d) {
          peers.emplace_back("Open3D Poisson", RunOpen3d(c, args, !normals));
          PrintRow(c, normals ? "Open3D Poisson" : "Open3D Poisson, estimated normals",
                   peers.back().second);
        }
        Account(normals ? &with_normals : &without_normals, c, ours, peers);
      }
    }
  }
  std::printf("\n| ours, worst over the clouds | coverage | mean | p95 | away |\n");
  std::printf("| --- | --- | --- | --- | --- |\n");
  for (const auto& [label, t] :
       {std::pair<const char*, const Tally*>{"with normals", &with_normals},
        {"without normals", &without_normals}}) {
    std::printf("| %s | %.4f | %.3f | %.3f | %.2f %% |\n", label, t->coverage, t->mean, t->p95,
                100.0 * t->away);
  }
  std::printf("\nPeers ahead of ours on a cloud (coverage or mean distance):%s\n",
              with_normals.peer_wins.empty() && without_normals.peer_wins.empty() ? " none" : "");
  for (const Tally* t : {&with_normals, &without_normals}) {
    for (const std::string& w : t->peer_wins) std::printf("- %s\n", w.c_str());
  }
  return 0;
}

// The real scan bun000 with its occlusion holes; the truth is bun_zipper.
int Scan(const Args& args) {
  const std::string scans = args.shared + "/data/scans";
  std::optional<Mesh> zipper = ReadPly(scans + "/bun_zipper.ply");
  absl::StatusOr<PointSet> scan = ReadPointFile(scans + "/bun000.ply");
  if (!zipper.has_value() || zipper->f.empty() || !scan.ok()) {
    std::printf("(bun000.ply or bun_zipper.ply not found: skipped)\n");
    return 0;
  }
  const TrueMesh truth(*std::move(zipper));
  Case c;
  c.name = "bun000";
  c.points = PointSet();
  for (Slot s = 0; s < scan->slot_count(); ++s) {
    if (scan->is_live(s)) c.points.Add((scan->ToWorld(scan->positions()[s])).cast<float>());
  }
  c.truth = &truth;
  // The scan's own spacing (mean of sqrt(area per point) over its 8-neighbourhoods).
  {
    HashGrid grid(2.0f * EstimateCellSize(c.points));
    grid.Build(c.points);
    std::vector<Slot> all;
    for (Slot s = 0; s < c.points.slot_count(); ++s) all.push_back(s);
    c.spacing = EstimateSampleSpacing(c.points, grid, all, args.threads, nullptr).value_or(0.0);
  }
  std::printf(
      "### The real range scan bun000.ply (%zu points, a = %.3g mm) with its occlusion "
      "holes; distances to bun_zipper.ply\n\n",
      c.points.size(), 1000.0 * c.spacing);
  std::printf("| method | setting | holes filled | new points | mean | p95 | max | wall ms |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
  auto row = [&](const std::string& method, const Score& s) {
    if (!s.ok) {
      std::printf("| %s | %s | | | | | | |\n", method.c_str(), s.error.c_str());
      return;
    }
    std::printf("| %s | %s | %s | %zu | %s | %s | %s | %.0f |\n", method.c_str(), s.setting.c_str(),
                method == "ours" ? absl::StrCat(s.filled).c_str() : "", s.added,
                Cell(s.mean).c_str(), Cell(s.p95).c_str(), Cell(s.max).c_str(), s.ms);
  };
  row("ours", RunOurs(c, args.threads));
  if (args.pcl) row("PCL MLS voxel-grid dilation", RunPcl(c, args.threads));
  if (args.open3d) row("Open3D Poisson, estimated normals", RunOpen3d(c, args, true));
  return 0;
}

// A noisy sphere with scattered and clustered outliers, cleaned by heavy outlier removal
// (the paper's Fig. 17): the surface samples the removal took are the holes.
int Outliers(const Args& args) {
  const TrueMesh truth(Icosphere(7, [](const Eigen::Vector3d&) { return 1.0; }));
  std::printf(
      "### A noisy scan after heavy outlier removal (sphere, %zu samples, noise 0.3 a, "
      "10 %% scattered and 5 %% clustered outliers; `outliers percent=40`)\n\n",
      args.points);
  PrintHeader();
  for (std::uint64_t seed : args.seeds) {
    SampleScanOptions o;
    o.shape = SampleShape::kSphere;
    o.points = args.points;
    o.uniform_outliers = 0.10;
    o.clustered_outliers = 0.05;
    o.seed = seed;
    SampleScanReport report;
    // noise: 0.3 a as a fraction of the bounding-box diagonal (2 sqrt 3).
    const double a = std::sqrt(4 * kPi / static_cast<double>(args.points));
    o.noise = 0.3 * a / (2.0 * std::sqrt(3.0));
    o.colors = false;
    absl::StatusOr<PointSet> raw = MakeSampleScan(o, &report);
    if (!raw.ok()) Die(std::string(raw.status().message()));
    HashGrid grid(2.0f * EstimateCellSize(*raw));
    grid.Build(*raw);
    Selection selection;
    absl::StatusOr<ToolRequest> request = MakeToolRequest("outliers", {{"percent", "40"}});
    if (!request.ok()) Die(std::string(request.status().message()));
    absl::StatusOr<Edit> cleaned = RunTool(*request, PointView{*raw, grid, selection});
    if (!cleaned.ok()) Die(std::string(cleaned.status().message()));
    std::set<PointId> gone(cleaned->removed.begin(), cleaned->removed.end());
    const int label = raw->FindAttribute(kSampleLabelAttribute);
    Case c;
    c.name = absl::StrCat("sphere #", seed);
    c.truth = &truth;
    c.spacing = report.spacing;
    c.points = PointSet();
    std::size_t outliers_left = 0;
    for (Slot s = 0; s < raw->slot_count(); ++s) {
      if (!raw->is_live(s)) continue;
      const Eigen::Vector3f p = raw->ToWorld(raw->positions()[s]).cast<float>();
      const bool surface = raw->attribute(label)[s] == static_cast<double>(kLabelSurface);
      if (gone.count(raw->id(s)) > 0) {
        if (surface) c.removed.push_back(p);
        continue;
      }
      if (!surface) ++outliers_left;
      c.points.Add(p);
    }
    Progress(absl::StrFormat("%s: %zu kept (%zu outliers left), %zu surface samples removed",
                             c.name, c.points.size(), outliers_left, c.removed.size()));
    const Score ours = RunOurs(c, args.threads);
    PrintRow(c, "ours, no normals", ours);
    if (args.pcl) PrintRow(c, "PCL MLS voxel-grid dilation", RunPcl(c, args.threads));
    if (args.open3d) PrintRow(c, "Open3D Poisson, estimated normals", RunOpen3d(c, args, true));
  }
  return 0;
}

int Scale(const Args& args) {
  const std::size_t n = args.points_given ? args.points : 1000000;
  const bool normals = args.normals != 0;
  const TrueMesh truth(Icosphere(8, [](const Eigen::Vector3d&) { return 1.0; }));
  const std::vector<HoleSpec> holes(5, HoleSpec{40, false});
  Case c = MakeCase("sphere", truth, n, 0.1, holes, args.seeds.front(), normals);
  Progress(absl::StrFormat("scale: %zu points, %zu removed", c.points.size(), c.removed.size()));
  rusage before{};
  getrusage(RUSAGE_SELF, &before);
  const Score ours = RunOurs(c, args.threads);
  rusage after{};
  getrusage(RUSAGE_SELF, &after);
  std::printf(
      "| %zu points, %s | %zu / %zu holes | %zu new | coverage %.4f | mean %.3f a | "
      "p95 %.3f a | %.0f ms wall | %.0f ms CPU | peak RSS %.0f MiB (%.0f MiB before) |\n",
      c.points.size(), normals ? "normals" : "no normals", ours.filled, c.holes, ours.added,
      ours.coverage, ours.mean, ours.p95, ours.ms, ours.cpu_ms,
      static_cast<double>(after.ru_maxrss) / 1024.0,
      static_cast<double>(before.ru_maxrss) / 1024.0);
  return 0;
}

// Paper Figs. 10-11: a slice of the distance volume through a hole of the sphere, the narrow
// band before the diffusion and the field after it, side by side as a PNG (`--out`).
int Slices(const Args& args) {
  const TrueMesh truth(Icosphere(6, [](const Eigen::Vector3d&) { return 1.0; }));
  Case c =
      MakeCase("sphere", truth, args.points, 0.1, {HoleSpec{30, false}}, args.seeds.front(), true);
  HashGrid grid(2.0f * EstimateCellSize(c.points));
  grid.Build(c.points);
  Selection selection;
  absl::StatusOr<FillHolesPreview> preview =
      PreviewFillHoles(PointView{c.points, grid, selection}, {}, FillHolesOptions{});
  if (!preview.ok()) Die(std::string(preview.status().message()));
  if (preview->groups.empty()) Die("no hole found");
  const FillHolesPreview::Group& g = preview->groups.front();
  auto panel = [&](const VolumeSlice& v, bool unknown_values) {
    render::DistanceSlice d;
    d.width = v.width;
    d.height = v.height;
    d.values = v.values;
    d.state = v.state;
    d.band = static_cast<float>(FillHolesOptions{}.band) * v.voxel;
    render::SliceStyle style;
    style.pixels_per_voxel = 4;
    style.unknown_values = unknown_values;
    return render::RenderDistanceSlice(d, style);
  };
  const render::Image image =
      render::ComposeSideBySide({panel(g.band, false), panel(g.diffused, true)},
                                {"narrow band", "diffused"}, Rgba{255, 255, 255, 255});
  const std::string out = args.positional.empty() ? "fill-holes-slices.png" : args.positional[0];
  if (absl::Status st = render::WritePng(image, out); !st.ok()) Die(std::string(st.message()));
  std::printf("%s: %d x %d voxels, seed %llu, %zu points, hole 30 a across\n", out.c_str(),
              g.band.width, g.band.height, static_cast<unsigned long long>(args.seeds.front()),
              c.points.size());
  return 0;
}

Args Parse(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    const std::string s = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) Die("missing value after " + s);
      return argv[++i];
    };
    if (s == "--points") {
      a.points = std::stoul(value());
      a.points_given = true;
    } else if (s == "--seeds") {
      a.seeds.clear();
      for (absl::string_view v : absl::StrSplit(value(), ','))
        a.seeds.push_back(std::stoull(std::string(v)));
    } else if (s == "--threads") {
      a.threads = std::stoi(value());
    } else if (s == "--shared") {
      a.shared = value();
    } else if (s == "--no-pcl") {
      a.pcl = false;
    } else if (s == "--no-open3d") {
      a.open3d = false;
    } else if (s == "--python") {
      a.python = value();
    } else if (s == "--open3d-script") {
      a.open3d_script = value();
    } else if (s == "--depths") {
      a.depths = value();
    } else if (s == "--work") {
      a.work = value();
    } else if (s == "--normals") {
      a.normals = std::stoi(value());
    } else if (s == "--shapes") {
      a.shapes.clear();
      for (absl::string_view v : absl::StrSplit(value(), ',')) a.shapes.insert(std::string(v));
    } else if (!s.empty() && s[0] == '-') {
      Die("unknown flag " + s);
    } else if (a.positional.empty() && a.mode == "shapes" &&
               (s == "shapes" || s == "scan" || s == "outliers" || s == "scale" || s == "slices")) {
      a.mode = s;
    } else {
      a.positional.push_back(s);
    }
  }
  if (a.seeds.empty()) {
    for (int i = 0; i < 3; ++i) a.seeds.push_back(FreshReportingSeed());
  }
  for (std::uint64_t seed : a.seeds) {
    if (IsTuningSeed(seed)) Progress(absl::StrCat("seed ", seed, " is in the tuning range"));
  }
  if (PclVersion().empty()) a.pcl = false;
  if (a.open3d && !std::filesystem::exists(a.open3d_script)) {
    Progress("Open3D script " + a.open3d_script + " not found: Open3D rows skipped");
    a.open3d = false;
  }
  return a;
}

int Main(int argc, char** argv) {
  KeepFreedMemory();
  const Args args = Parse(argc, argv);
  StopIfDryRun("fill_eval", "mode " + args.mode);
  if (args.mode == "scan") return Scan(args);
  if (args.mode == "outliers") return Outliers(args);
  if (args.mode == "scale") return Scale(args);
  if (args.mode == "slices") return Slices(args);
  return Shapes(args);
}

}  // namespace
}  // namespace scanclean::bench

int main(int argc, char** argv) { return scanclean::bench::Main(argc, argv); }
