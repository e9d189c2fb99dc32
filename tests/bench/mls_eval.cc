// MLS tools on surfaces with known geometry (paper §4.2 MLS projection, §4.3/§5.5 point
// relaxation, §5.4 MLS smoother, §5.6 MLS spray can), side by side with the peers a user would
// otherwise reach for: PCL's pcl::MovingLeastSquares and CGAL's jet_smooth_point_set.
//
// Every cloud comes from server/core/sample_scan.h (sphere, bumpy height field, the stepped
// block with its chamfer) with Gaussian depth noise along the true normal. Distances to the
// true surface are exact: analytic for the sphere, a foot-point iteration on the height
// field's own formula, and point-to-triangle distances for the block's polyhedron. Our tools
// run through the registry (MakeToolRequest / RunTool over a PointView), exactly as the CLI and
// the service call them, so only the tool names and documented keys appear here.
//
// Sections (all by default; --sections family,bunny,smooth,scale,relax,spray picks some):
//   family  the evaluation family (tests/bench/eval_family.h): --members fresh members drawn
//           from --family-seed (default: a fresh seed of the reporting range, printed); ours
//           with no parameters against each peer at the best of a grid per member (PCL MLS
//           radius, CGAL jet k), the crease band, times, then `relax` after the smoothing.
//           --member-points MIN,MAX, --only I,J (members by index), --sweep (ours at a grid of
//           global h too), --no-peers, --peer-cache DIR (peer runs kept per member between
//           tuning runs; their times are then not of the run).
//   bunny   bun000 and bun045 placed by bun.conf against bun_zipper's triangles (--scans DIR,
//           default ../shared/data/scans; skipped when absent).

//   smooth  RMS / maximum distance to the true surface before and after smoothing, time, and
//           the RMS near the block's creases against its flat parts; ours with the default
//           kernel and with the peers' neighbourhood, PCL MLS (degree 2) and CGAL jet
//           smoothing at the same neighbourhood size.
//   scale   full-scope smoothing of a large cloud against PCL MLS (same radius, degree 2, all
//           cores), and the time of one brush application over ~10k points.
//   relax   coefficient of variation of the nearest-neighbour spacing and RMS distance to the
//           surface before and after relaxation, on unevenly sampled surfaces.
//   spray   disc holes of radius 5 spacings: coverage of the true hole area, share of added
//           points outside the hole, their RMS distance to the surface, time per request.
// Flags: --points N (clouds of the accuracy tables, default 50000), --big N (the scale
// section, default 1000000), --neighbours N (the equal neighbourhood, default 32),
// --threads T (0 = every core), --quick (10k / 200k points), --params TOOL "k=v ..." (extra
// parameters for one of our tools, e.g. --params smooth "h_scale=1.5").
// Output: markdown tables on stdout, progress on stderr.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <numbers>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/brush.h"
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
#include "server/core/status_util.h"
#include "server/tools/registry.h"
#include "server/tools/scope.h"
#include "tests/bench/dry_run.h"
#include "tests/bench/eval_family.h"
#include "tests/bench/mls_eval_peers.h"

namespace scanclean::bench {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kPi = std::numbers::pi;
constexpr double kInf = std::numeric_limits<double>::infinity();

double MsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

void Progress(const std::string& what) { std::fprintf(stderr, "[mls_eval] %s\n", what.c_str()); }

// ---------------------------------------------------------------------------------------------
// Clouds and our tools through the registry.

struct Cloud {
  SampleShape shape = SampleShape::kSphere;
  PointSet points;
  HashGrid grid;
  Selection selection;
  SampleScanReport report;
  double diagonal = 1.0;  // of the clean shape's bounding box
  std::unique_ptr<TrueSurface> truth;

  PointView view() const { return PointView{points, grid, selection}; }
  void Reindex() {
    grid = HashGrid(EstimateCellSize(points));
    grid.Build(points);
  }
};

std::unique_ptr<Cloud> MakeCloud(SampleShape shape, std::size_t n, double noise,
                                 double density_variation = 1.0, std::uint64_t seed = 7) {
  SampleScanOptions o;
  o.shape = shape;
  o.points = n;
  o.noise = noise;
  o.density_variation = density_variation;
  o.colors = false;
  o.seed = seed;
  auto cloud = std::make_unique<Cloud>();
  cloud->shape = shape;
  absl::StatusOr<PointSet> set = MakeSampleScan(o, &cloud->report);
  if (!set.ok()) {
    std::fprintf(stderr, "sample scan: %s\n", std::string(set.status().message()).c_str());
    std::exit(1);
  }
  cloud->points = *std::move(set);
  // The generator reports sigma = noise * diagonal; a noise-free cloud gets the diagonal
  // from a tiny noisy twin.
  if (noise > 0) {
    cloud->diagonal = cloud->report.noise_sigma / noise;
  } else {
    SampleScanOptions twin = o;
    twin.points = 1;
    twin.noise = 0.5;
    SampleScanReport r;
    (void)MakeSampleScan(twin, &r);
    cloud->diagonal = r.noise_sigma / 0.5;
  }
  cloud->truth = MakeSampleScanTruth(shape, o.size);
  cloud->Reindex();
  return cloud;
}

std::vector<Eigen::Vector3f> LivePositions(const PointSet& set) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) out.push_back(set.positions()[s]);
  }
  return out;
}

struct ToolRun {
  absl::Status status;
  Edit edit;
  double ms = 0.0;      // wall
  double cpu_ms = 0.0;  // CPU time of the process (every thread) during the call
};

double ProcessCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return 1e3 * static_cast<double>(t.tv_sec) + 1e-6 * static_cast<double>(t.tv_nsec);
}

// Extra key=value parameters per tool from the command line (--params TOOL "k=v ..."), for
// trying settings without a rebuild; keys a section sets itself win.
std::map<std::string, ToolParams>& ExtraParams() {
  static auto* const extra = new std::map<std::string, ToolParams>();
  return *extra;
}

ToolRun RunOurs(const Cloud& cloud, const std::string& tool, ToolParams params) {
  ToolRun run;
  if (auto it = ExtraParams().find(tool); it != ExtraParams().end()) {
    for (const auto& [k, v] : it->second) params.emplace(k, v);
  }
  absl::StatusOr<ToolRequest> request = MakeToolRequest(tool, std::move(params));
  if (!request.ok()) {
    run.status = request.status();
    return run;
  }
  const auto start = Clock::now();
  const double cpu_start = ProcessCpuMs();
  absl::StatusOr<Edit> edit = RunTool(*request, cloud.view());
  run.ms = MsSince(start);
  run.cpu_ms = ProcessCpuMs() - cpu_start;
  if (!edit.ok()) {
    run.status = edit.status();
    return run;
  }
  run.edit = *std::move(edit);
  return run;
}

// Live positions (slot order, as LivePositions) with the edit's changes applied.
std::vector<Eigen::Vector3f> ChangedPositions(const PointSet& set, const Edit& edit) {
  std::vector<Eigen::Vector3f> by_slot(set.positions().begin(), set.positions().end());
  for (std::size_t i = 0; i < edit.changed.ids.size(); ++i) {
    const Slot s = set.SlotOf(edit.changed.ids[i]);
    if (s != kNoSlot) by_slot[s] = edit.changed.positions[i];
  }
  std::vector<Eigen::Vector3f> out;
  out.reserve(set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) out.push_back(by_slot[s]);
  }
  return out;
}

// Applies an edit as a session would (MakeDelta + ApplyDelta) and rebuilds the grid; returns
// the slots of the added points.
absl::StatusOr<std::vector<Slot>> ApplyEdit(Cloud* cloud, const Edit& edit) {
  absl::StatusOr<Delta> delta = MakeDelta(cloud->points, edit);
  if (!delta.ok()) return delta.status();
  if (absl::Status s = ApplyDelta(*delta, &cloud->points); !s.ok()) return s;
  std::vector<Slot> added;
  for (PointId id : delta->added.ids) added.push_back(cloud->points.SlotOf(id));
  cloud->Reindex();
  return added;
}

std::string StatusText(const absl::Status& s) { return std::string(s.message()); }

// ---------------------------------------------------------------------------------------------
// Metrics.

struct ErrorStats {
  double rms = 0.0;
  double max = 0.0;
  std::size_t n = 0;
};

// Distances to the true surface of the points `keep` accepts (by index; all when empty).
ErrorStats SurfaceError(std::span<const Eigen::Vector3f> points, const TrueSurface& truth,
                        const std::function<bool(std::size_t)>& keep = {}) {
  ErrorStats e;
  double sum2 = 0.0;
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (keep && !keep(i)) continue;
    const double d = truth.Distance(points[i].cast<double>());
    sum2 += d * d;
    e.max = std::max(e.max, d);
    ++e.n;
  }
  e.rms = e.n > 0 ? std::sqrt(sum2 / static_cast<double>(e.n)) : 0.0;
  return e;
}

// Nearest-neighbour distance of every point to the others.
std::vector<double> NearestSpacing(std::span<const Eigen::Vector3f> points) {
  KdIndex index;
  std::vector<double> out(points.size(), 0.0);
  if (!index.Build(points).ok()) return out;
  std::vector<Neighbor> nn;
  for (std::size_t i = 0; i < points.size(); ++i) {
    index.Knn(points[i], 2, &nn);
    double d2 = kInf;
    for (const Neighbor& n : nn) {
      if (n.slot != static_cast<Slot>(i)) d2 = std::min<double>(d2, n.dist2);
    }
    out[i] = std::sqrt(d2);
  }
  return out;
}

double CoefficientOfVariation(std::span<const double> v) {
  if (v.empty()) return 0.0;
  double mean = 0.0;
  for (double x : v) mean += x;
  mean /= static_cast<double>(v.size());
  double var = 0.0;
  for (double x : v) var += (x - mean) * (x - mean);
  var /= static_cast<double>(v.size());
  return mean > 0 ? std::sqrt(var) / mean : 0.0;
}

// Mean of the CVs within `bins` slabs along x: the evenness that remains once the density
// gradient itself is discounted.
double SlabCoefficientOfVariation(std::span<const Eigen::Vector3f> points,
                                  std::span<const double> spacing, int bins) {
  if (points.empty()) return 0.0;
  float lo = points[0].x(), hi = points[0].x();
  for (const auto& p : points) {
    lo = std::min(lo, p.x());
    hi = std::max(hi, p.x());
  }
  std::vector<std::vector<double>> slabs(bins);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const int b =
        std::clamp(static_cast<int>((points[i].x() - lo) / (hi - lo + 1e-9f) * bins), 0, bins - 1);
    slabs[b].push_back(spacing[i]);
  }
  double sum = 0.0;
  int used = 0;
  for (const auto& s : slabs) {
    if (s.size() < 10) continue;
    sum += CoefficientOfVariation(s);
    ++used;
  }
  return used > 0 ? sum / used : 0.0;
}

// ---------------------------------------------------------------------------------------------
// Output helpers.

std::string Pct(double distance, double diagonal) {
  return absl::StrFormat("%.3f %%", 100.0 * distance / diagonal);
}
std::string Ms(double ms) {
  if (ms >= 10000) return absl::StrFormat("%.1f s", ms / 1000.0);
  if (ms >= 100) return absl::StrFormat("%.0f ms", ms);
  return absl::StrFormat("%.1f ms", ms);
}
std::string Ratio(double a, double b) {
  if (!(b > 0) || !std::isfinite(a)) return "–";
  return absl::StrFormat("%.2f", a / b);
}

struct Options {
  std::size_t points = 50000;
  std::size_t big = 1000000;
  int neighbours = 32;
  int threads = 0;
  // Timed runs of each spray request on the same state (the median is reported; the state
  // advances with the last run's edit, which every run reproduces: the seed derives from it).
  int spray_repeat = 5;
  std::set<std::string> sections = {"family", "bunny", "smooth", "scale", "relax", "spray"};
  // The evaluation family (section family): its seed (none: a fresh reporting seed), the
  // members, their points, the members to run (empty: all), the peers' cache (tuning runs
  // only; empty: none) and whether to run the peers at all.
  std::optional<std::uint64_t> family_seed;
  int members = 30;
  std::size_t member_min = 40000;
  std::size_t member_max = 60000;
  std::vector<int> only;
  std::string peer_cache;
  bool family_peers = true;
  // Our smoother at a grid of global h beside the defaults (section family).
  bool sweep = false;
  // Where the real scans are (section bunny).
  std::string scans = "../shared/data/scans";
};

int Threads(const Options& o) {
  return o.threads > 0 ? o.threads
                       : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

// Radius holding `neighbours` samples on a surface sampled `spacing` apart.
double NeighbourhoodRadius(double spacing, int neighbours) {
  return spacing * std::sqrt(neighbours / kPi);
}

std::string Num(double v) { return absl::StrFormat("%.6g", v); }

// Kernels of the smoother beside its default. Equal support with PCL (radius R): cutoff 1 and
// h = R, PCL's own weights exp(-d^2/R^2) inside R, so both fit the same samples with the same
// weights. Equal support with CGAL (the N nearest): the adaptive h over the N nearest samples,
// h_scale 1.5 and cutoff 1, i.e. a support radius of 1.5x their mean distance, which on a
// surface is the distance of the N-th (the mean of the N nearest distances is about 2/3 of the
// largest), so that each projection weighs about the N samples CGAL fits.
ToolParams RadiusKernel(double radius) { return {{"h", Num(radius)}, {"cutoff", "1"}}; }
ToolParams NeighbourKernel(int neighbours) {
  return {{"k", absl::StrCat(neighbours)}, {"h_scale", "1.5"}, {"cutoff", "1"}};
}

ToolRun OurSmooth(const Cloud& cloud, ToolParams kernel, const std::string& brush = "") {
  kernel["alpha"] = "1";
  if (!brush.empty()) kernel["brush"] = brush;
  return RunOurs(cloud, "smooth", std::move(kernel));
}

// ---------------------------------------------------------------------------------------------
// Section: smoother accuracy.

struct Method {
  std::string name;
  bool ok = false;
  std::string error;
  std::vector<Eigen::Vector3f> positions;
  double ms = 0.0;
  double cpu_ms = 0.0;
};

// Runs a peer and measures the process CPU time around it (every thread of the peer).
PeerResult TimedPeer(const std::function<PeerResult()>& call, double* cpu_ms) {
  const double start = ProcessCpuMs();
  PeerResult r = call();
  *cpu_ms = ProcessCpuMs() - start;
  return r;
}

struct SmoothRow {
  std::string shape;
  double noise = 0.0;
  double diagonal = 1.0;
  double spacing = 0.0;
  ErrorStats before;
  ErrorStats before_crease, before_flat;
  // ours default, ours at PCL's R, PCL, CGAL, ours at CGAL's N; then the three of ours again
  // with shrink=1
  std::vector<Method> methods;
  std::vector<ErrorStats> error;   // per method
  std::vector<ErrorStats> crease;  // per method, near the creases (block only)
  std::vector<ErrorStats> flat;    // per method, away from the creases
};

void SmoothSection(const Options& opt, std::string* out) {
  const int threads = Threads(opt);
  std::vector<SmoothRow> rows;
  const std::vector<SampleShape> shapes = {SampleShape::kSphere, SampleShape::kHeightField,
                                           SampleShape::kBlock};
  for (SampleShape shape : shapes) {
    for (double noise : {0.0025, 0.005, 0.01}) {
      Progress(absl::StrCat("smooth: ", AbslView(SampleShapeName(shape)), " noise ", noise));
      std::unique_ptr<Cloud> cloud = MakeCloud(shape, opt.points, noise);
      SmoothRow row;
      row.shape = std::string(SampleShapeName(shape));
      row.noise = noise;
      row.diagonal = cloud->diagonal;
      row.spacing = cloud->report.spacing;
      const std::vector<Eigen::Vector3f> input = LivePositions(cloud->points);
      const double radius = NeighbourhoodRadius(row.spacing, opt.neighbours);

      auto from_ours = [&](const std::string& name, const ToolParams& kernel) {
        Method m;
        m.name = name;
        ToolRun run = OurSmooth(*cloud, kernel);
        m.ok = run.status.ok();
        m.error = StatusText(run.status);
        m.ms = run.ms;
        m.cpu_ms = run.cpu_ms;
        if (m.ok) m.positions = ChangedPositions(cloud->points, run.edit);
        return m;
      };
      auto from_peer = [&](const std::string& name, const std::function<PeerResult()>& call) {
        Method m;
        m.name = name;
        PeerResult r = TimedPeer(call, &m.cpu_ms);
        m.ok = r.ok;
        m.error = r.error;
        m.ms = r.ms;
        m.positions = std::move(r.positions);
        if (r.dropped > 0) Progress(absl::StrCat("  ", name, " dropped ", r.dropped, " points"));
        return m;
      };
      row.methods.push_back(from_ours("ours (default h)", {}));
      row.methods.push_back(from_ours("ours (h = R)", RadiusKernel(radius)));
      row.methods.push_back(
          from_peer("PCL MLS", [&] { return SmoothWithPclMls(input, radius, threads); }));
      row.methods.push_back(
          from_peer("CGAL jet", [&] { return SmoothWithCgalJet(input, opt.neighbours); }));
      row.methods.push_back(from_ours("ours (k = N)", NeighbourKernel(opt.neighbours)));
      auto shrunk = [](ToolParams kernel) {
        kernel["shrink"] = "1";
        return kernel;
      };
      row.methods.push_back(from_ours("ours (default h)", shrunk({})));
      row.methods.push_back(from_ours("ours (h = R)", shrunk(RadiusKernel(radius))));
      row.methods.push_back(from_ours("ours (k = N)", shrunk(NeighbourKernel(opt.neighbours))));

      // Crease bands of the block: "near" within R of a crease (the kernel straddles it),
      // "flat" farther than 2R.
      std::vector<double> crease_distance(input.size(), kInf);
      if (shape == SampleShape::kBlock) {
        for (std::size_t i = 0; i < input.size(); ++i) {
          crease_distance[i] =
              cloud->truth->CreaseDistance(cloud->truth->Foot(input[i].cast<double>()));
        }
      }
      auto near = [&](std::size_t i) { return crease_distance[i] <= radius; };
      auto flat = [&](std::size_t i) { return crease_distance[i] > 2 * radius; };
      row.before = SurfaceError(input, *cloud->truth);
      if (shape == SampleShape::kBlock) {
        row.before_crease = SurfaceError(input, *cloud->truth, near);
        row.before_flat = SurfaceError(input, *cloud->truth, flat);
      }
      for (const Method& m : row.methods) {
        if (!m.ok) {
          row.error.push_back({kInf, kInf, 0});
          row.crease.push_back({kInf, kInf, 0});
          row.flat.push_back({kInf, kInf, 0});
          Progress(absl::StrCat("  ", m.name, ": ", m.error));
          continue;
        }
        row.error.push_back(SurfaceError(m.positions, *cloud->truth));
        if (shape == SampleShape::kBlock) {
          row.crease.push_back(SurfaceError(m.positions, *cloud->truth, near));
          row.flat.push_back(SurfaceError(m.positions, *cloud->truth, flat));
        }
        Progress(absl::StrFormat("  %s: rms %.3g%% in %s", m.name,
                                 100 * row.error.back().rms / row.diagonal, Ms(m.ms)));
      }
      rows.push_back(std::move(row));
    }
  }
  if (rows.empty()) return;

  auto val = [](const ErrorStats& e, double diag, bool max) {
    return std::isfinite(e.rms) ? Pct(max ? e.max : e.rms, diag) : std::string("n/a");
  };
  absl::StrAppend(out, "### Smoother: distance to the true surface (alpha = 1)\n\n");
  absl::StrAppend(
      out,
      absl::StrFormat(
          "%zu points per cloud; noise sigma and distances in %% of the bounding-box diagonal. "
          "Equal neighbourhood: N = %d samples, R = spacing * sqrt(N / pi); PCL MLS degree 2 with "
          "search radius R (weight exp(-d^2/R^2) inside R) against ours with h = R and cutoff 1 "
          "(the same weights inside the same radius R); CGAL jet smoothing with the k = N nearest "
          "against ours with the adaptive h over the N nearest, h_scale 1.5 and cutoff 1 (a "
          "support of about the N nearest around each point). `ours (default h)` is the tool's "
          "own kernel. Ratios: ours at the peer's support / peer, < 1 means ours is closer. "
          "First the paper's fit, then the same kernels with shrink=1.\n\n",
          opt.points, opt.neighbours));
  // The four tables for the columns `col`: ours default, ours at R, PCL, CGAL, ours at N
  // (indices into SmoothRow::methods).
  auto tables = [&](const std::array<std::size_t, 5>& col) {
    auto header = [&](const std::string& suffix) {
      for (std::size_t c : col) absl::StrAppend(out, " ", rows[0].methods[c].name, suffix, " |");
    };
    auto rule = [&](std::size_t n) {
      absl::StrAppend(out, "\n|");
      for (std::size_t i = 0; i < n; ++i) absl::StrAppend(out, " --- |");
      absl::StrAppend(out, "\n");
    };
    auto lead = [&](const SmoothRow& r) {
      absl::StrAppend(out, "| ", r.shape, " | ", absl::StrFormat("%.2f %%", 100 * r.noise), " |");
    };
    // RMS (with the spacing column) or maximum distance to the true surface, and the ratios.
    auto error_table = [&](bool max) {
      absl::StrAppend(
          out, max ? "| shape | noise | before |" : "| shape | noise | spacing | RMS before |");
      header("");
      absl::StrAppend(out, " ours/PCL | ours/CGAL |");
      rule((max ? 5 : 6) + col.size());
      auto of = [max](const ErrorStats& e) { return max ? e.max : e.rms; };
      for (const SmoothRow& r : rows) {
        lead(r);
        if (!max) absl::StrAppend(out, " ", Pct(r.spacing, r.diagonal), " |");
        absl::StrAppend(out, " ", val(r.before, r.diagonal, max), " |");
        for (std::size_t c : col) absl::StrAppend(out, " ", val(r.error[c], r.diagonal, max), " |");
        absl::StrAppend(out, " ", Ratio(of(r.error[col[1]]), of(r.error[col[2]])), " | ",
                        Ratio(of(r.error[col[4]]), of(r.error[col[3]])), " |\n");
      }
    };
    error_table(/*max=*/false);
    absl::StrAppend(out, "\nMaximum distance to the true surface:\n\n");
    error_table(/*max=*/true);
    absl::StrAppend(
        out,
        absl::StrFormat(
            "\nTime, wall / CPU (%d threads for every method; CPU is the process time of all "
            "threads, the fairer figure on a shared machine; the peers' times include their own "
            "search structures, ours the registry call). Speed-ups are peer CPU / ours CPU at the "
            "peer's support:\n\n| shape | noise |",
            threads));
    header("");
    absl::StrAppend(out, " PCL/ours | CGAL/ours |");
    rule(4 + col.size());
    auto speedup = [&](const Method& peer, const Method& ours) {
      return peer.ok && ours.ok ? absl::StrFormat("%.2fx", peer.cpu_ms / ours.cpu_ms)
                                : std::string("–");
    };
    for (const SmoothRow& r : rows) {
      lead(r);
      for (std::size_t c : col) {
        const Method& m = r.methods[c];
        absl::StrAppend(out, " ", m.ok ? Ms(m.ms) + " / " + Ms(m.cpu_ms) : "n/a", " |");
      }
      absl::StrAppend(out, " ", speedup(r.methods[col[2]], r.methods[col[1]]), " | ",
                      speedup(r.methods[col[3]], r.methods[col[4]]), " |\n");
    }
    absl::StrAppend(out,
                    "\nBlock creases: RMS distance of the points whose true foot point lies "
                    "within R of a crease, and of those farther than 2R (flat):\n\n"
                    "| noise | before crease / flat |");
    header(" crease / flat");
    rule(2 + col.size());
    for (const SmoothRow& r : rows) {
      if (r.crease.empty() || r.shape != "block") continue;
      absl::StrAppend(out, "| ", absl::StrFormat("%.2f %%", 100 * r.noise), " | ",
                      val(r.before_crease, r.diagonal, false), " / ",
                      val(r.before_flat, r.diagonal, false), " |");
      for (std::size_t c : col) {
        absl::StrAppend(out, " ", val(r.crease[c], r.diagonal, false), " / ",
                        val(r.flat[c], r.diagonal, false), " |");
      }
      absl::StrAppend(out, "\n");
    }
    absl::StrAppend(out, "\n");
  };
  tables({0, 1, 2, 3, 4});
  absl::StrAppend(out, "#### The same kernels with shrink=1\n\n");
  tables({5, 6, 2, 3, 7});
}

// ---------------------------------------------------------------------------------------------
// Section: scale (full scope on a large cloud, one brush of ~10k points).

void ScaleSection(const Options& opt, std::string* out) {
  const int threads = Threads(opt);
  Progress(absl::StrCat("scale: generating ", opt.big, " points"));
  // Noise 0.05 % of the diagonal: about 0.8 spacings at 1M points, the regime of the
  // accuracy tables (at 0.5 % the noise would be 8 spacings thick and no kernel of a few
  // spacings would smooth it).
  constexpr double kNoise = 0.0005;
  std::unique_ptr<Cloud> cloud = MakeCloud(SampleShape::kHeightField, opt.big, kNoise);
  const double spacing = cloud->report.spacing;
  const double radius = NeighbourhoodRadius(spacing, opt.neighbours);
  const std::vector<Eigen::Vector3f> input = LivePositions(cloud->points);
  auto error_of = [&](std::span<const Eigen::Vector3f> pts) {
    // Every 10th point is enough for the RMS of a million.
    return SurfaceError(pts, *cloud->truth, [](std::size_t i) { return i % 10 == 0; });
  };
  const ErrorStats before = error_of(input);

  struct Row {
    std::string name;
    bool ok = false;
    std::string error;
    double ms = 0;
    ErrorStats err;
    double cpu_ms = 0;
  };
  std::vector<Row> rows;
  ToolParams radius_shrunk = RadiusKernel(radius);
  radius_shrunk["shrink"] = "1";
  for (const auto& [name, kernel] :
       std::vector<std::pair<std::string, ToolParams>>{{"ours (default h)", {}},
                                                       {"ours (h = R)", RadiusKernel(radius)},
                                                       {"ours (h = R, shrink=1)", radius_shrunk}}) {
    Progress("scale: " + name);
    ToolRun run = OurSmooth(*cloud, kernel);
    Row r{name, run.status.ok(), StatusText(run.status), run.ms, {}, run.cpu_ms};
    if (r.ok) r.err = error_of(ChangedPositions(cloud->points, run.edit));
    rows.push_back(r);
  }
  Progress("scale: PCL MLS");
  {
    double cpu = 0;
    PeerResult p = TimedPeer([&] { return SmoothWithPclMls(input, radius, threads); }, &cpu);
    Row r{"PCL MLS", p.ok, p.error, p.ms, {}, cpu};
    if (r.ok) r.err = error_of(p.positions);
    rows.push_back(r);
  }

  absl::StrAppend(
      out,
      absl::StrFormat(
          "### Smoother at scale: full scope, %zu points\n\nHeight field, noise %.2f %%, alpha = "
          "1, "
          "%d threads; R = spacing * sqrt(%d / pi) = %.4g (spacing %.4g). PCL MLS: degree 2, "
          "search radius R. Target: ours >= 10x faster than PCL.\n\n"
          "| method | wall time | CPU time | PCL / this (wall) | PCL / this (CPU) | RMS before | "
          "RMS after |\n| --- | --- | --- | --- | --- | --- | --- |\n",
          input.size(), 100 * kNoise, threads, opt.neighbours, radius, spacing));
  const Row& pcl = rows.back();
  for (const Row& r : rows) {
    absl::StrAppend(out, "| ", r.name, " | ", r.ok ? Ms(r.ms) : "n/a (" + r.error + ")", " | ",
                    r.ok ? Ms(r.cpu_ms) : "n/a", " | ",
                    r.ok && pcl.ok ? absl::StrFormat("%.1fx", pcl.ms / r.ms) : "–", " | ",
                    r.ok && pcl.ok ? absl::StrFormat("%.1fx", pcl.cpu_ms / r.cpu_ms) : "–", " | ",
                    Pct(before.rms, cloud->diagonal), " | ",
                    r.ok ? Pct(r.err.rms, cloud->diagonal) : "n/a", " |\n");
  }

  // One brush application over ~10k points of the same cloud (the tool's work, without the
  // session's bookkeeping), median of 7.
  const double area = static_cast<double>(input.size()) * spacing * spacing;
  const double half = 0.5 * std::sqrt(10000.0 / static_cast<double>(input.size()) * area);
  const std::unique_ptr<TrueHeightField> field = MakeSampleScanHeightField(1.0);
  const Eigen::Vector3d centre = field->At({-0.45, 0.35});
  Brush brush;
  brush.shape = BrushShape::kBox;
  brush.center = centre;
  brush.half_extents = Eigen::Vector3d(half, half, 0.3);
  const std::string spec = FormatBrush(brush);
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush = brush;
  const std::size_t in_brush = ResolveScope(cloud->view(), scope).size();
  absl::StrAppend(
      out,
      absl::StrFormat(
          "\nOne brush application (`smooth alpha=1 brush=box`, %zu points in the brush, in the "
          "%zu-point cloud; the tool call alone, median and minimum of 7). Target < 15 ms.\n\n"
          "| kernel | median (wall) | min (wall) | median (CPU) | changed |\n"
          "| --- | --- | --- | --- | --- |\n",
          in_brush, input.size()));
  for (const auto& [name, kernel] : std::vector<std::pair<std::string, ToolParams>>{
           {"default h", {}}, {"h = R", RadiusKernel(radius)}}) {
    std::vector<double> times;
    std::vector<double> cpu_times;
    std::size_t changed = 0;
    std::string error;
    for (int i = 0; i < 7; ++i) {
      ToolRun run = OurSmooth(*cloud, kernel, spec);
      if (!run.status.ok()) {
        error = StatusText(run.status);
        break;
      }
      times.push_back(run.ms);
      cpu_times.push_back(run.cpu_ms);
      changed = run.edit.changed.size();
    }
    if (times.empty()) {
      absl::StrAppend(out, "| ", name, " | n/a (", error, ") | | | |\n");
      continue;
    }
    std::sort(times.begin(), times.end());
    std::sort(cpu_times.begin(), cpu_times.end());
    absl::StrAppend(out, "| ", name, " | ", Ms(times[times.size() / 2]), " | ", Ms(times[0]), " | ",
                    Ms(cpu_times[cpu_times.size() / 2]), " | ", changed, " |\n");
  }
  absl::StrAppend(out, "\n");
}

// ---------------------------------------------------------------------------------------------
// Section: relaxation.

void RelaxSection(const Options& opt, std::string* out) {
  const std::size_t n = std::min<std::size_t>(opt.points, 20000);
  absl::StrAppend(
      out,
      absl::StrFormat(
          "### Point relaxation (`relax`, default parameters, scope all)\n\n%zu points, density "
          "falling 4x from -x to +x (`density_variation = 4`, density 4x) or uniform random "
          "(density 1x). CV: coefficient of variation of the "
          "nearest-neighbour spacing over the whole cloud (and the mean of the CVs in 8 slabs "
          "along x, which discounts the density gradient). RMS: distance to the true surface in "
          "%% of the diagonal (interior: the height field without the 5 spacings along its open "
          "border). Targets: CV down >= 50 %%, RMS up <= 10 %%.\n\n"
          "| shape | density | noise | CV before | CV after | CV change | slab CV before / after | "
          "RMS before | RMS after | RMS change | RMS after, interior | time (wall / CPU) |\n| --- "
          "| "
          "--- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
          n));
  for (double density : {4.0, 1.0}) {
    for (SampleShape shape : {SampleShape::kHeightField, SampleShape::kSphere}) {
      for (double noise : {0.0, 0.0025}) {
        Progress(absl::StrCat("relax: ", AbslView(SampleShapeName(shape)), " density ", density,
                              " noise ", noise));
        std::unique_ptr<Cloud> cloud = MakeCloud(shape, n, noise, density);
        const std::vector<Eigen::Vector3f> input = LivePositions(cloud->points);
        const std::vector<double> sp0 = NearestSpacing(input);
        const double cv0 = CoefficientOfVariation(sp0);
        const double slab0 = SlabCoefficientOfVariation(input, sp0, 8);
        const ErrorStats e0 = SurfaceError(input, *cloud->truth);
        ToolRun run = RunOurs(*cloud, "relax", {});
        const std::string head =
            absl::StrCat("| ", AbslView(SampleShapeName(shape)), " | ",
                         absl::StrFormat("%.0fx | %.2f %%", density, 100 * noise), " | ");
        if (!run.status.ok()) {
          absl::StrAppend(out, head, "n/a (", StatusText(run.status), ") | | | | | | | |\n");
          continue;
        }
        const std::vector<Eigen::Vector3f> after = ChangedPositions(cloud->points, run.edit);
        const std::vector<double> sp1 = NearestSpacing(after);
        const double cv1 = CoefficientOfVariation(sp1);
        const double slab1 = SlabCoefficientOfVariation(after, sp1, 8);
        const ErrorStats e1 = SurfaceError(after, *cloud->truth);
        // Noise-free input has only float rounding to start from: the change is then given
        // in spacings rather than as a ratio.
        const double spacing = cloud->report.spacing;
        const std::string rms_change =
            e0.rms > 1e-3 * spacing ? absl::StrFormat("%+.0f %%", 100 * (e1.rms / e0.rms - 1))
                                    : absl::StrFormat("+%.3f spacings", e1.rms / spacing);
        // The height field's open border: points within 5 spacings of the square's edge.
        auto interior = [&](std::size_t i) {
          return shape != SampleShape::kHeightField || (std::abs(after[i].x()) < 1 - 5 * spacing &&
                                                        std::abs(after[i].y()) < 1 - 5 * spacing);
        };
        const ErrorStats e1_interior = SurfaceError(after, *cloud->truth, interior);
        absl::StrAppend(out, head,
                        absl::StrFormat("%.3f | %.3f | %+.0f %% | %.3f / %.3f | ", cv0, cv1,
                                        100 * (cv1 / cv0 - 1), slab0, slab1),
                        Pct(e0.rms, cloud->diagonal), " | ", Pct(e1.rms, cloud->diagonal), " | ",
                        rms_change, " | ", Pct(e1_interior.rms, cloud->diagonal), " | ", Ms(run.ms),
                        " / ", Ms(run.cpu_ms), " |\n");
      }
    }
  }
  absl::StrAppend(out, "\n");
}

// ---------------------------------------------------------------------------------------------
// Section: spray can.

// Hole centres on the true surface, on smooth parts (block: on faces, away from creases).
std::vector<Eigen::Vector3d> HoleCentres(SampleShape shape) {
  switch (shape) {
    case SampleShape::kSphere:
      return {
          Eigen::Vector3d(1, 0.2, 0.3).normalized(), Eigen::Vector3d(-0.3, 1, -0.2).normalized(),
          Eigen::Vector3d(0.1, -0.4, 1).normalized(), Eigen::Vector3d(-1, -0.5, -0.6).normalized()};
    case SampleShape::kHeightField: {
      const std::unique_ptr<TrueHeightField> f = MakeSampleScanHeightField(1.0);
      std::vector<Eigen::Vector3d> c;
      for (const auto& [x, y] : std::vector<std::pair<double, double>>{
               {0.3, -0.2}, {-0.5, 0.4}, {0.55, 0.5}, {-0.45, -0.55}}) {
        c.push_back(f->At({x, y}));
      }
      return c;
    }
    case SampleShape::kBlock:
      return {{-0.4, 0.0, 0.8}, {0.5, 0.1, 0.4}, {0.5, -0.6, 0.2}, {-0.9, 0.0, 0.7}};
    case SampleShape::kTorus:
      break;
  }
  return {};
}

// Where each hole of HoleCentres lies.
std::string HoleSite(SampleShape shape, std::size_t i) {
  static const char* const kBlock[] = {"top face", "step face", "front face", "chamfer"};
  static const char* const kField[] = {"hill", "slope", "wave", "wave"};
  if (shape == SampleShape::kBlock && i < 4) return kBlock[i];
  if (shape == SampleShape::kHeightField && i < 4) return kField[i];
  return "smooth";
}

struct Coverage {
  double by_new = 0.0;  // share of hole samples with a new point within 1.5 spacings
  double by_any = 0.0;  // ... with any point
};

// Samples of the true hole: a grid of step spacing / 4 over the tangent disc at `centre`,
// projected to the surface, kept where the projection lies inside the hole ball.
std::vector<Eigen::Vector3d> HoleSamples(const TrueSurface& truth, const Eigen::Vector3d& centre,
                                         double radius, double spacing) {
  const Eigen::Vector3d n = truth.Normal(centre);
  const Eigen::Vector3d t1 = n.unitOrthogonal();
  const Eigen::Vector3d t2 = n.cross(t1);
  const double step = spacing / 4;
  std::vector<Eigen::Vector3d> out;
  for (double u = -radius; u <= radius; u += step) {
    for (double v = -radius; v <= radius; v += step) {
      if (u * u + v * v > radius * radius) continue;
      const Eigen::Vector3d q = truth.Foot(centre + u * t1 + v * t2);
      if ((q - centre).norm() < radius) out.push_back(q);
    }
  }
  return out;
}

Coverage MeasureCoverage(std::span<const Eigen::Vector3d> samples,
                         std::span<const Eigen::Vector3f> added, const PointSet& all,
                         double reach) {
  Coverage c;
  if (samples.empty()) return c;
  KdIndex fresh;
  KdIndex any;
  const bool has_new = !added.empty() && fresh.Build(added).ok();
  const bool has_any = any.Build(all).ok();
  std::vector<Neighbor> nn;
  std::size_t covered_new = 0;
  std::size_t covered_any = 0;
  const double reach2 = reach * reach;
  for (const Eigen::Vector3d& s : samples) {
    const Eigen::Vector3f q = s.cast<float>();
    if (has_new) {
      fresh.Knn(q, 1, &nn);
      if (!nn.empty() && nn[0].dist2 <= reach2) ++covered_new;
    }
    if (has_any) {
      any.Knn(q, 1, &nn);
      if (!nn.empty() && nn[0].dist2 <= reach2) ++covered_any;
    }
  }
  c.by_new = static_cast<double>(covered_new) / static_cast<double>(samples.size());
  c.by_any = static_cast<double>(covered_any) / static_cast<double>(samples.size());
  return c;
}

void SpraySection(const Options& opt, std::string* out) {
  constexpr int kMaxRequests = 12;
  constexpr double kHoleSpacings = 5.0;
  constexpr double kBrushFactor = 1.5;
  const std::size_t n = std::min<std::size_t>(opt.points, 40000);
  absl::StrAppend(
      out,
      absl::StrFormat(
          "### MLS spray can (`spray`, default parameters)\n\n%zu points, noise 0.25 %%, splat "
          "radii from `radii` first. Four holes per shape: every point within 5 spacings of a "
          "centre on the true surface removed. Each hole gets spray requests with a spherical "
          "brush of %.1fx the hole radius until a request adds nothing or after %d requests. "
          "Coverage: share of the true hole area (a grid of spacing/4 over the tangent disc, "
          "projected to the surface) with a new point within 1.5 spacings (and with any point, "
          "which includes the rim's original points). Outside: share of the added points whose "
          "foot point lies outside the hole. Closest pair: the smallest distance between two added "
          "points, in spacings. RMS of the added points' distance to the true "
          "surface, in spacings (RMS input: the same for the scan's own points). Time per request: "
          "the median of %d timed runs of each request on the same state, wall (mean / max over "
          "the requests) and CPU of the process (all threads, mean). Target: < 10 ms per "
          "request.\n\n"
          "| hole | requests | added | coverage after 1 request | coverage (new) | coverage (any) "
          "| outside | closest pair | RMS added | RMS input | wall ms | CPU ms |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
          n, kBrushFactor, kMaxRequests, std::max(1, opt.spray_repeat)));
  for (SampleShape shape : {SampleShape::kHeightField, SampleShape::kSphere, SampleShape::kBlock}) {
    Progress(absl::StrCat("spray: ", AbslView(SampleShapeName(shape))));
    std::unique_ptr<Cloud> base = MakeCloud(shape, n, 0.0025);
    const double spacing = base->report.spacing;
    const double hole_radius = kHoleSpacings * spacing;
    const std::vector<Eigen::Vector3d> centres = HoleCentres(shape);
    // Cut the holes: a fresh set of the points outside every ball.
    auto cloud = std::make_unique<Cloud>();
    cloud->shape = shape;
    cloud->report = base->report;
    cloud->diagonal = base->diagonal;
    cloud->truth = std::move(base->truth);
    for (Slot s = 0; s < base->points.slot_count(); ++s) {
      const Eigen::Vector3d p = base->points.positions()[s].cast<double>();
      bool inside = false;
      for (const auto& c : centres) inside = inside || (p - c).norm() < hole_radius;
      if (!inside) cloud->points.Add(base->points.positions()[s]);
    }
    cloud->Reindex();
    const ErrorStats input_error = SurfaceError(LivePositions(cloud->points), *cloud->truth);
    const std::string head = absl::StrCat("| ", AbslView(SampleShapeName(shape)), " | ");
    ToolRun radii = RunOurs(*cloud, "radii", {});
    if (!radii.status.ok()) {
      absl::StrAppend(out, head, "n/a (radii: ", StatusText(radii.status), ") |\n");
      continue;
    }
    if (absl::StatusOr<std::vector<Slot>> a = ApplyEdit(cloud.get(), radii.edit); !a.ok()) {
      absl::StrAppend(out, head, "n/a (radii: ", StatusText(a.status()), ") |\n");
      continue;
    }
    for (std::size_t h = 0; h < centres.size(); ++h) {
      const Eigen::Vector3d& centre = centres[h];
      const std::string label =
          absl::StrFormat("| %s %zu (%s) | ", SampleShapeName(shape), h + 1, HoleSite(shape, h));
      const std::vector<Eigen::Vector3d> samples =
          HoleSamples(*cloud->truth, centre, hole_radius, spacing);
      Brush brush;
      brush.shape = BrushShape::kEllipsoid;
      brush.center = centre;
      brush.half_extents = Eigen::Vector3d::Constant(kBrushFactor * hole_radius);
      std::vector<Eigen::Vector3f> added;
      int requests = 0;
      double cov_first = 0, ms_sum = 0, ms_max = 0, cpu_sum = 0;
      std::string error;
      for (int r = 0; r < kMaxRequests; ++r) {
        std::vector<double> wall_runs, cpu_runs;
        ToolRun run;
        for (int t = 0; t < std::max(1, opt.spray_repeat); ++t) {
          run = RunOurs(*cloud, "spray", {{"brush", FormatBrush(brush)}});
          if (!run.status.ok()) break;
          wall_runs.push_back(run.ms);
          cpu_runs.push_back(run.cpu_ms);
        }
        if (!run.status.ok()) {
          error = StatusText(run.status);
          break;
        }
        std::sort(wall_runs.begin(), wall_runs.end());
        std::sort(cpu_runs.begin(), cpu_runs.end());
        const double wall = wall_runs[wall_runs.size() / 2];
        ++requests;
        ms_sum += wall;
        cpu_sum += cpu_runs[cpu_runs.size() / 2];
        ms_max = std::max(ms_max, wall);
        for (const Eigen::Vector3f& p : run.edit.added.positions) added.push_back(p);
        const bool nothing = run.edit.added.empty();
        if (absl::StatusOr<std::vector<Slot>> a = ApplyEdit(cloud.get(), run.edit); !a.ok()) {
          error = StatusText(a.status());
          break;
        }
        if (r == 0)
          cov_first = MeasureCoverage(samples, added, cloud->points, 1.5 * spacing).by_new;
        if (nothing) break;
      }
      if (!error.empty()) {
        absl::StrAppend(out, label, "n/a (spray: ", error, ") |\n");
        continue;
      }
      const Coverage cov = MeasureCoverage(samples, added, cloud->points, 1.5 * spacing);
      double outside = 0, sum2 = 0;
      for (const Eigen::Vector3f& p : added) {
        const Eigen::Vector3d foot = cloud->truth->Foot(p.cast<double>());
        if ((foot - centre).norm() > hole_radius) outside += 1;
        sum2 += (p.cast<double>() - foot).squaredNorm();
      }
      const double n_added = static_cast<double>(added.size());
      double closest = std::numeric_limits<double>::infinity();
      for (std::size_t a = 0; a < added.size(); ++a) {
        for (std::size_t b = a + 1; b < added.size(); ++b) {
          closest = std::min(closest, static_cast<double>((added[a] - added[b]).norm()));
        }
      }
      absl::StrAppend(
          out, label,
          absl::StrFormat("%d | %zu | %.2f | %.2f | %.2f | %.1f %% | %s | %.2f | %.2f | %.1f / "
                          "%.1f | %.1f |\n",
                          requests, added.size(), cov_first, cov.by_new, cov.by_any,
                          n_added > 0 ? 100 * outside / n_added : 0.0,
                          std::isfinite(closest) ? absl::StrFormat("%.2f", closest / spacing)
                                                 : std::string("–"),
                          n_added > 0 ? std::sqrt(sum2 / n_added) / spacing : 0.0,
                          input_error.rms / spacing, requests > 0 ? ms_sum / requests : 0.0, ms_max,
                          requests > 0 ? cpu_sum / requests : 0.0));
    }
  }
  absl::StrAppend(out, "\n");
}

// ---------------------------------------------------------------------------------------------
// Section: the evaluation family (tests/bench/eval_family.h). Ours with no parameters; each
// peer at the best setting of a grid per member.

// Bump when the family generator or the peers' grid changes (cached peer runs become stale).
constexpr int kPeerCacheVersion = 1;

// One setting of a peer on a member.
struct PeerSetting {
  double param = 0.0;  // PCL: radius in spacings; CGAL: k
  bool ok = false;
  ErrorStats error;   // all surface points
  ErrorStats crease;  // points within 2 spacings of a crease
  double ms = 0.0;
  double cpu_ms = 0.0;
};

// A member's surface points as a Cloud for our tools, with its truth and the crease band.
struct MemberCloud {
  FamilyMember member;
  std::string detail;
  std::unique_ptr<Cloud> cloud;
  std::vector<bool> near_crease;  // per surface point: clean position within 2 spacings
  bool has_creases = false;
  double spacing = 0.0;
};

MemberCloud MakeMemberCloud(const FamilyMember& member) {
  absl::StatusOr<FamilyCloud> made = MakeFamilyCloud(member);
  if (!made.ok()) {
    std::fprintf(stderr, "family: %s\n", std::string(made.status().message()).c_str());
    std::exit(1);
  }
  MemberCloud m;
  m.member = member;
  m.detail = made->detail;
  m.spacing = made->spacing;
  m.cloud = std::make_unique<Cloud>();
  m.cloud->points = SurfacePointsOf(*made);
  m.cloud->report.spacing = made->spacing;
  m.cloud->diagonal = made->diagonal;
  m.has_creases = made->truth->HasCreases();
  if (m.has_creases) {
    m.near_crease.resize(made->surface_points());
    for (std::size_t i = 0; i < made->surface_points(); ++i) {
      m.near_crease[i] = made->truth->CreaseDistance(made->clean[i]) <= 2.0 * made->spacing;
    }
  }
  m.cloud->truth = std::move(made->truth);
  m.cloud->Reindex();
  return m;
}

PeerSetting ScoreSetting(const MemberCloud& m, double param, const PeerResult& r, double cpu) {
  PeerSetting s;
  s.param = param;
  s.ok = r.ok;
  s.ms = r.ms;
  s.cpu_ms = cpu;
  if (!r.ok) return s;
  s.error = SurfaceError(r.positions, *m.cloud->truth);
  if (m.has_creases) {
    s.crease =
        SurfaceError(r.positions, *m.cloud->truth, [&](std::size_t i) { return m.near_crease[i]; });
  }
  return s;
}

std::string PeerCachePath(const Options& opt, const MemberCloud& m, const std::string& peer) {
  return absl::StrFormat("%s/v%d-%d-%d-%d-%s.txt", opt.peer_cache, kPeerCacheVersion,
                         m.member.family_seed, m.member.index, m.member.points, peer);
}

std::optional<std::vector<PeerSetting>> ReadPeerCache(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "r");
  if (f == nullptr) return std::nullopt;
  std::vector<PeerSetting> out;
  PeerSetting s;
  int ok = 0;
  while (std::fscanf(f, "%lf %d %lf %lf %zu %lf %lf %zu %lf %lf", &s.param, &ok, &s.error.rms,
                     &s.error.max, &s.error.n, &s.crease.rms, &s.crease.max, &s.crease.n, &s.ms,
                     &s.cpu_ms) == 10) {
    s.ok = ok != 0;
    out.push_back(s);
  }
  std::fclose(f);
  if (out.empty()) return std::nullopt;
  return out;
}

void WritePeerCache(const std::string& path, const std::vector<PeerSetting>& settings) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (f == nullptr) return;
  for (const PeerSetting& s : settings) {
    std::fprintf(f, "%.17g %d %.17g %.17g %zu %.17g %.17g %zu %.17g %.17g\n", s.param, s.ok ? 1 : 0,
                 s.error.rms, s.error.max, s.error.n, s.crease.rms, s.crease.max, s.crease.n, s.ms,
                 s.cpu_ms);
  }
  std::fclose(f);
}

// The index of the most accurate successful setting, or -1.
int BestSetting(const std::vector<PeerSetting>& settings) {
  int best = -1;
  for (std::size_t i = 0; i < settings.size(); ++i) {
    if (!settings[i].ok) continue;
    if (best < 0 || settings[i].error.rms < settings[best].error.rms) best = static_cast<int>(i);
  }
  return best;
}

// A peer over its grid; where the best setting lies on an end of the grid, the grid is
// extended past it (by `step`, at most twice upwards and once downwards), so that the best
// setting is inside it unless the run hits those limits.
std::vector<PeerSetting> RunPeerGrid(const Options& opt, const MemberCloud& m,
                                     const std::string& name, std::vector<double> grid, double step,
                                     double floor, const std::function<PeerResult(double)>& call) {
  const std::string path = opt.peer_cache.empty() ? "" : PeerCachePath(opt, m, name);
  if (!path.empty()) {
    if (std::optional<std::vector<PeerSetting>> cached = ReadPeerCache(path)) return *cached;
  }
  std::vector<PeerSetting> settings;
  auto run = [&](double param) {
    double cpu = 0.0;
    PeerResult r = TimedPeer([&] { return call(param); }, &cpu);
    PeerSetting s = ScoreSetting(m, param, r, cpu);
    Progress(absl::StrFormat(
        "  %s %g: %s", name, param,
        s.ok ? absl::StrFormat("rms %.4f spacings in %s", s.error.rms / m.spacing, Ms(s.ms))
             : r.error));
    return s;
  };
  for (double p : grid) settings.push_back(run(p));
  for (int up = 0; up < 2; ++up) {
    const int best = BestSetting(settings);
    if (best != static_cast<int>(settings.size()) - 1) break;
    settings.push_back(run(settings.back().param * step));
  }
  if (BestSetting(settings) == 0 && settings[0].param / step >= floor) {
    settings.insert(settings.begin(), run(settings[0].param / step));
  }
  if (!path.empty()) WritePeerCache(path, settings);
  return settings;
}

// The statistics of our Edit that say what the tool chose (keys other than the outcome
// counts), as "key value" pairs.
std::string ChosenStats(const Edit& edit, double spacing) {
  std::string out;
  for (const auto& [key, value] : edit.stats) {
    if (key == "projected" || key == "not_converged" || key == "plane_fallback" ||
        key == "unchanged" || key == "moved" || key == "attenuated") {
      continue;
    }
    // Lengths (keys starting with h or noise) in spacings.
    const bool length = key.rfind("h_", 0) == 0 || key.rfind("noise", 0) == 0;
    absl::StrAppend(&out, out.empty() ? "" : ", ", key, " ",
                    absl::StrFormat("%.3g", length ? value / spacing : value));
  }
  return out;
}

struct MemberResult {
  FamilyMember member;
  std::string detail;
  double spacing = 0.0;
  bool has_creases = false;
  ErrorStats before;
  ErrorStats before_crease;
  bool ours_ok = false;
  std::string ours_error;
  ErrorStats ours;
  ErrorStats ours_crease;
  double ours_ms = 0.0, ours_cpu = 0.0;
  double not_converged = 0.0;
  std::string chosen;
  std::vector<PeerSetting> pcl, cgal;
  std::vector<std::pair<double, double>> sweep;  // global h in spacings, RMS in spacings
  // Relaxation after our smoothing.
  bool relax_ok = false;
  double cv_smoothed = 0.0, cv_relaxed = 0.0;
  double rms_smoothed = 0.0, rms_relaxed = 0.0;
  double relax_ms = 0.0, relax_cpu = 0.0;
  std::string relax_chosen;
};

// The best peer setting of a member over both peers: (peer name, setting), or null.
std::pair<std::string, const PeerSetting*> BestPeer(const MemberResult& r) {
  const int p = BestSetting(r.pcl);
  const int c = BestSetting(r.cgal);
  if (p < 0 && c < 0) return {"", nullptr};
  if (c < 0 || (p >= 0 && r.pcl[p].error.rms <= r.cgal[c].error.rms)) {
    return {"PCL", &r.pcl[p]};
  }
  return {"CGAL", &r.cgal[c]};
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

MemberResult RunMember(const Options& opt, const FamilyMember& member) {
  const int threads = Threads(opt);
  MemberCloud m = MakeMemberCloud(member);
  Progress(absl::StrCat("family: ", member.Describe(), "; ", m.detail));
  MemberResult r;
  r.member = member;
  r.detail = m.detail;
  r.spacing = m.spacing;
  r.has_creases = m.has_creases;
  const std::vector<Eigen::Vector3f> input = LivePositions(m.cloud->points);
  const TrueSurface& truth = *m.cloud->truth;
  auto crease = [&](std::size_t i) { return m.near_crease[i]; };
  r.before = SurfaceError(input, truth);
  if (m.has_creases) r.before_crease = SurfaceError(input, truth, crease);

  // Ours, no parameters.
  ToolRun run = RunOurs(*m.cloud, "smooth", {});
  r.ours_ok = run.status.ok();
  r.ours_error = StatusText(run.status);
  std::vector<Eigen::Vector3f> smoothed;
  if (r.ours_ok) {
    smoothed = ChangedPositions(m.cloud->points, run.edit);
    r.ours = SurfaceError(smoothed, truth);
    if (m.has_creases) r.ours_crease = SurfaceError(smoothed, truth, crease);
    r.ours_ms = run.ms;
    r.ours_cpu = run.cpu_ms;
    const auto nc = run.edit.stats.find("not_converged");
    r.not_converged = nc != run.edit.stats.end() ? nc->second / input.size() : 0.0;
    r.chosen = ChosenStats(run.edit, m.spacing);
    Progress(absl::StrFormat("  ours: rms %.4f spacings (before %.4f) in %s; %s",
                             r.ours.rms / m.spacing, r.before.rms / m.spacing, Ms(run.ms),
                             r.chosen));
  } else {
    Progress("  ours: " + r.ours_error);
  }

  if (opt.sweep) {
    for (double c : {1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 16.0}) {
      ToolRun g = RunOurs(*m.cloud, "smooth", {{"h", Num(c * m.spacing)}});
      const double rms =
          g.status.ok() ? SurfaceError(ChangedPositions(m.cloud->points, g.edit), truth).rms : kInf;
      r.sweep.push_back({c, rms / m.spacing});
    }
  }

  if (opt.family_peers) {
    r.pcl = RunPeerGrid(opt, m, "pcl", {2, 3, 4, 6, 8, 12}, 1.5, 1.4, [&](double radius) {
      return SmoothWithPclMls(input, radius * m.spacing, threads);
    });
    r.cgal = RunPeerGrid(opt, m, "cgal", {12, 24, 48, 96, 192}, 2.0, 8,
                         [&](double k) { return SmoothWithCgalJet(input, static_cast<int>(k)); });
  }

  // Relaxation (defaults) after our smoothing, on the smoothed points.
  if (r.ours_ok) {
    Cloud smoothed_cloud;
    smoothed_cloud.points = m.cloud->points;
    if (absl::StatusOr<std::vector<Slot>> a = ApplyEdit(&smoothed_cloud, run.edit); a.ok()) {
      const std::vector<double> sp0 = NearestSpacing(smoothed);
      ToolRun relaxed = RunOurs(smoothed_cloud, "relax", {});
      if (relaxed.status.ok()) {
        const std::vector<Eigen::Vector3f> after =
            ChangedPositions(smoothed_cloud.points, relaxed.edit);
        r.relax_ok = true;
        r.cv_smoothed = CoefficientOfVariation(sp0);
        r.cv_relaxed = CoefficientOfVariation(NearestSpacing(after));
        r.rms_smoothed = r.ours.rms;
        r.rms_relaxed = SurfaceError(after, truth).rms;
        r.relax_ms = relaxed.ms;
        r.relax_cpu = relaxed.cpu_ms;
        r.relax_chosen = ChosenStats(relaxed.edit, m.spacing);
        Progress(absl::StrFormat("  relax: CV %.3f -> %.3f, rms %.4f -> %.4f spacings in %s",
                                 r.cv_smoothed, r.cv_relaxed, r.rms_smoothed / m.spacing,
                                 r.rms_relaxed / m.spacing, Ms(relaxed.ms)));
      }
    }
  }
  return r;
}

std::string ShortMember(const FamilyMember& m) {
  return absl::StrFormat("%d %s", m.index, FamilyShapeName(m.shape));
}

void FamilySection(const Options& opt, std::string* out) {
  const std::uint64_t family = opt.family_seed.value_or(FreshReportingSeed());
  const bool tuning = IsTuningSeed(family);
  FamilyOptions fo;
  fo.min_points = opt.member_min;
  fo.max_points = opt.member_max;
  std::vector<int> indices = opt.only;
  if (indices.empty()) {
    for (int i = 0; i < opt.members; ++i) indices.push_back(i);
  }
  Progress(absl::StrFormat("family: seed %d (%s range), %zu members", family,
                           tuning ? "tuning" : "reporting", indices.size()));
  std::vector<MemberResult> results;
  for (int i : indices) results.push_back(RunMember(opt, DrawFamilyMember(family, i, fo)));

  absl::StrAppend(
      out,
      absl::StrFormat(
          "### Smoother on the evaluation family (family seed %d, %s range)\n\n"
          "`mls_eval --sections family --family-seed %d --members %d --member-points %d,%d`%s. "
          "%zu members drawn from the seed (tests/bench/eval_family.h): shape class, geometry, "
          "noise (sigma in local or mean spacings, isotropic or along the normal), density "
          "ratio, points; only the surface points (outliers dropped). Ours: `smooth` with no "
          "parameters. Peers at the best of a grid per member (the grid extended past its end "
          "when the best lies there): PCL MLS (degree 2) radius r in spacings "
          "{2, 3, 4, 6, 8, 12}, CGAL jet smoothing k {12, 24, 48, 96, 192}. RMS distance to the "
          "true surface in mean spacings; crease: RMS of the points within 2 spacings of a "
          "crease, ours / the best peer's at its best setting. Time wall / CPU (%d threads), the "
          "peer at its best setting.\n\n",
          family, tuning ? "tuning" : "reporting", family, opt.members, opt.member_min,
          opt.member_max,
          opt.peer_cache.empty() ? ""
                                 : " (peer runs from the cache: times not "
                                   "of this run)",
          indices.size(), Threads(opt)));
  absl::StrAppend(out,
                  "| member | points | noise | density | RMS before | ours | PCL best (r) | "
                  "CGAL best (k) | ours / best | crease ours / peer | ours time | peer time | "
                  "chosen |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | "
                  "--- | --- |\n");
  std::vector<double> ratios;
  std::vector<std::string> losses, misses, crease_misses;
  double worst = 0.0;
  std::string worst_member;
  for (const MemberResult& r : results) {
    const double s = r.spacing;
    const int p = BestSetting(r.pcl), c = BestSetting(r.cgal);
    const auto [peer_name, peer] = BestPeer(r);
    auto setting = [&](const std::vector<PeerSetting>& v, int i, const char* fmt) {
      return i < 0 ? std::string("–")
                   : absl::StrFormat("%.4f (", v[i].error.rms / s) +
                         absl::StrFormat(fmt, v[i].param) + ")";
    };
    std::string ratio = "–", crease = "–", peer_time = "–";
    if (r.ours_ok && peer != nullptr) {
      const double q = r.ours.rms / peer->error.rms;
      ratios.push_back(q);
      ratio = absl::StrFormat("%.3f", q);
      if (q > worst) {
        worst = q;
        worst_member = ShortMember(r.member);
      }
      if (q > 1.0) losses.push_back(absl::StrFormat("%s (%.3f)", ShortMember(r.member), q));
      const double target = r.member.noise >= 0.2 ? 0.9 : 1.05;
      if (q > target) {
        misses.push_back(absl::StrFormat("%s (noise %.2f: %.3f > %.2f)", ShortMember(r.member),
                                         r.member.noise, q, target));
      }
      if (r.has_creases && peer->crease.n > 0) {
        const double cq = r.ours_crease.rms / peer->crease.rms;
        crease = absl::StrFormat("%.4f / %.4f", r.ours_crease.rms / s, peer->crease.rms / s);
        if (cq > 1.0) {
          crease_misses.push_back(absl::StrFormat("%s (%.3f)", ShortMember(r.member), cq));
        }
      }
      peer_time = absl::StrCat(peer_name, " ", Ms(peer->ms), " / ", Ms(peer->cpu_ms));
    }
    absl::StrAppend(
        out, "| ", ShortMember(r.member), " | ", r.member.points, " | ",
        absl::StrFormat("%.2f %s%s", r.member.noise, r.member.isotropic_noise ? "iso" : "normal",
                        r.member.noise_follows_spacing ? "" : ", mean s"),
        " | ", absl::StrFormat("%.1f", r.member.density_ratio), " | ",
        absl::StrFormat("%.4f", r.before.rms / s), " | ",
        r.ours_ok ? absl::StrFormat("%.4f", r.ours.rms / s) : "n/a (" + r.ours_error + ")", " | ",
        setting(r.pcl, p, "%g"), " | ", setting(r.cgal, c, "%g"), " | ", ratio, " | ", crease,
        " | ", r.ours_ok ? Ms(r.ours_ms) + " / " + Ms(r.ours_cpu) : "–", " | ", peer_time, " | ",
        r.chosen, " |\n");
  }
  absl::StrAppend(
      out, absl::StrFormat(
               "\nOurs / best peer: median %.3f, worst %.3f (%s) over %zu members. Ours loses "
               "(ratio > 1) on: %s. Target (<= 0.9 at noise >= 0.2 spacings, <= 1.05 below) "
               "missed on: %s. Crease band worse than the peer's on: %s.\n\n",
               Median(ratios), worst, worst_member, ratios.size(),
               losses.empty() ? "none" : absl::StrJoin(losses, ", "),
               misses.empty() ? "none" : absl::StrJoin(misses, ", "),
               crease_misses.empty() ? "none" : absl::StrJoin(crease_misses, ", ")));
  for (const MemberResult& r : results) {
    absl::StrAppend(out, "- ", r.member.Describe(), "; ", r.detail, "\n");
  }
  absl::StrAppend(out, "\n");

  if (opt.sweep) {
    absl::StrAppend(out,
                    "Ours at a global h (in mean spacings, default cutoff) beside the defaults, "
                    "RMS in spacings:\n\n| member | defaults |");
    for (const auto& [c, rms] : results[0].sweep) absl::StrAppend(out, " h = ", Num(c), " |");
    absl::StrAppend(out, "\n| --- | --- |");
    for (std::size_t i = 0; i < results[0].sweep.size(); ++i) absl::StrAppend(out, " --- |");
    absl::StrAppend(out, "\n");
    for (const MemberResult& r : results) {
      absl::StrAppend(out, "| ", ShortMember(r.member), " | ",
                      absl::StrFormat("%.4f", r.ours.rms / r.spacing), " |");
      for (const auto& [c, rms] : r.sweep) absl::StrAppend(out, absl::StrFormat(" %.4f |", rms));
      absl::StrAppend(out, "\n");
    }
    absl::StrAppend(out, "\n");
  }

  // Relaxation after the smoothing.
  absl::StrAppend(out,
                  "### Relaxation on the evaluation family (after `smooth`, both with no "
                  "parameters)\n\nCV of the nearest-neighbour spacing of the smoothed points and "
                  "after `relax`; RMS distance to the true surface in mean spacings. Targets: CV "
                  "-50 %, RMS at most +10 %.\n\n"
                  "| member | density | CV smoothed | CV relaxed | CV change | RMS smoothed | RMS "
                  "relaxed | RMS change | time | chosen |\n| --- | --- | --- | --- | --- | --- | "
                  "--- | --- | --- | --- |\n");
  std::vector<double> cv_changes, rms_changes;
  std::vector<std::string> relax_misses;
  for (const MemberResult& r : results) {
    if (!r.relax_ok) continue;
    const double cv = r.cv_relaxed / r.cv_smoothed - 1.0;
    const double rms = r.rms_relaxed / r.rms_smoothed - 1.0;
    cv_changes.push_back(cv);
    rms_changes.push_back(rms);
    if (cv > -0.5 || rms > 0.1) {
      relax_misses.push_back(absl::StrFormat("%s (CV %+.0f %%, RMS %+.0f %%)",
                                             ShortMember(r.member), 100 * cv, 100 * rms));
    }
    absl::StrAppend(
        out, "| ", ShortMember(r.member), " | ", absl::StrFormat("%.1f", r.member.density_ratio),
        " | ",
        absl::StrFormat("%.3f | %.3f | %+.0f %% | %.4f | %.4f | %+.0f %% | ", r.cv_smoothed,
                        r.cv_relaxed, 100 * cv, r.rms_smoothed / r.spacing,
                        r.rms_relaxed / r.spacing, 100 * rms),
        Ms(r.relax_ms), " / ", Ms(r.relax_cpu), " | ", r.relax_chosen, " |\n");
  }
  absl::StrAppend(
      out, absl::StrFormat("\nCV change: median %+.0f %%; RMS change: median %+.0f "
                           "%%, worst %+.0f %%. Targets missed on: %s.\n\n",
                           100 * Median(cv_changes), 100 * Median(rms_changes),
                           rms_changes.empty()
                               ? 0.0
                               : 100 * *std::max_element(rms_changes.begin(), rms_changes.end()),
                           relax_misses.empty() ? "none" : absl::StrJoin(relax_misses, ", ")));
}

// ---------------------------------------------------------------------------------------------
// Section: the bunny's range scans against its reconstruction (exact point-to-triangle
// distances), ours with no parameters and the peers at the best of their grids.

// The pose of `scan` in bun.conf ("bmesh NAME tx ty tz qx qy qz qw"): p' = R(q)^T p + t.
std::optional<std::pair<Eigen::Quaterniond, Eigen::Vector3d>> BunnyPose(const std::string& conf,
                                                                        const std::string& scan) {
  std::FILE* f = std::fopen(conf.c_str(), "r");
  if (f == nullptr) return std::nullopt;
  char line[512];
  std::optional<std::pair<Eigen::Quaterniond, Eigen::Vector3d>> pose;
  while (std::fgets(line, sizeof line, f) != nullptr) {
    char name[256];
    double t[3], q[4];
    if (std::sscanf(line, "bmesh %255s %lf %lf %lf %lf %lf %lf %lf", name, &t[0], &t[1], &t[2],
                    &q[0], &q[1], &q[2], &q[3]) == 8 &&
        scan == name) {
      pose = {Eigen::Quaterniond(q[3], q[0], q[1], q[2]).normalized(),
              Eigen::Vector3d(t[0], t[1], t[2])};
    }
  }
  std::fclose(f);
  return pose;
}

void BunnySection(const Options& opt, std::string* out) {
  const std::string mesh_path = opt.scans + "/bun_zipper.ply";
  absl::StatusOr<std::unique_ptr<MeshSurface>> mesh = ReadPlyMesh(mesh_path);
  if (!mesh.ok()) {
    Progress(absl::StrCat("bunny: skipped (", mesh.status().message(), ")"));
    return;
  }
  const int threads = Threads(opt);
  absl::StrAppend(
      out,
      "### Smoother on real range scans: the bunny against its reconstruction\n\n"
      "bun000 and bun045 (Stanford, Cyberware 3030MS) placed by bun.conf (p' = R(q)^T p + t), "
      "distances exact to the triangles of bun_zipper.ply (which was reconstructed from these "
      "scans: a consistent reference, not an independent one). RMS / mean distance in mm; "
      "spacing s from the 8 nearest neighbours. Ours with no parameters; PCL MLS at radius "
      "{1.5, 2, 3, 4, 6} s and CGAL jet at k {12, 24, 48, 96}, each at its best.\n\n"
      "| scan | points | s (mm) | before RMS / mean | ours | PCL best (r) | CGAL best (k) | "
      "ours / best | ours time | peer time |\n| --- | --- | --- | --- | --- | --- | --- | --- "
      "| --- | --- |\n");
  for (const std::string scan : {"bun000.ply", "bun045.ply"}) {
    absl::StatusOr<PointSet> read = ReadPointFile(opt.scans + "/" + scan);
    std::optional<std::pair<Eigen::Quaterniond, Eigen::Vector3d>> pose =
        BunnyPose(opt.scans + "/bun.conf", scan);
    if (!read.ok() || !pose.has_value()) {
      Progress(absl::StrCat("bunny: ", scan, " skipped"));
      continue;
    }
    Progress("bunny: " + scan);
    auto cloud = std::make_unique<Cloud>();
    const Eigen::Matrix3d rt = pose->first.toRotationMatrix().transpose();
    for (Slot s = 0; s < read->slot_count(); ++s) {
      if (!read->is_live(s)) continue;
      const Eigen::Vector3d p = read->ToWorld(read->positions()[s]);
      cloud->points.Add((rt * p + pose->second).cast<float>());
    }
    cloud->Reindex();
    // Spacing: sqrt(mean pi d_8^2 / 8) over the points.
    const std::vector<Eigen::Vector3f> input = LivePositions(cloud->points);
    KdIndex index;
    (void)index.Build(input);
    double area = 0.0;
    std::vector<Neighbor> nn;
    for (const Eigen::Vector3f& p : input) {
      index.Knn(p, 9, &nn);
      area += kPi * nn.back().dist2 / 8.0;
    }
    const double spacing = std::sqrt(area / static_cast<double>(input.size()));
    cloud->report.spacing = spacing;
    const TrueSurface& truth = **mesh;
    auto mean_distance = [&](std::span<const Eigen::Vector3f> pts) {
      double sum = 0.0;
      for (const Eigen::Vector3f& p : pts) sum += truth.Distance(p.cast<double>());
      return sum / static_cast<double>(pts.size());
    };
    const ErrorStats before = SurfaceError(input, truth);
    const double before_mean = mean_distance(input);
    ToolRun run = RunOurs(*cloud, "smooth", {});
    ErrorStats ours;
    double ours_mean = 0.0;
    if (run.status.ok()) {
      const std::vector<Eigen::Vector3f> after = ChangedPositions(cloud->points, run.edit);
      ours = SurfaceError(after, truth);
      ours_mean = mean_distance(after);
    }
    MemberCloud m;
    m.spacing = spacing;
    m.cloud = std::move(cloud);
    std::vector<PeerSetting> pcl, cgal;
    for (double r : {1.5, 2.0, 3.0, 4.0, 6.0}) {
      double cpu = 0.0;
      PeerResult res =
          TimedPeer([&] { return SmoothWithPclMls(input, r * spacing, threads); }, &cpu);
      pcl.push_back(ScoreSetting(m, r, res, cpu));
    }
    for (int k : {12, 24, 48, 96}) {
      double cpu = 0.0;
      PeerResult res = TimedPeer([&] { return SmoothWithCgalJet(input, k); }, &cpu);
      cgal.push_back(ScoreSetting(m, k, res, cpu));
    }
    const int p = BestSetting(pcl), c = BestSetting(cgal);
    const PeerSetting* best = nullptr;
    if (p >= 0) best = &pcl[p];
    if (c >= 0 && (best == nullptr || cgal[c].error.rms < best->error.rms)) best = &cgal[c];
    constexpr double kMm = 1000.0;
    auto cell = [&](const std::vector<PeerSetting>& v, int i) {
      return i < 0 ? std::string("–")
                   : absl::StrFormat("%.4f (%g)", kMm * v[i].error.rms, v[i].param);
    };
    absl::StrAppend(
        out, "| ", scan, " | ", input.size(), " | ", absl::StrFormat("%.3f", kMm * spacing), " | ",
        absl::StrFormat("%.4f / %.4f", kMm * before.rms, kMm * before_mean), " | ",
        run.status.ok() ? absl::StrFormat("%.4f / %.4f", kMm * ours.rms, kMm * ours_mean)
                        : "n/a (" + StatusText(run.status) + ")",
        " | ", cell(pcl, p), " | ", cell(cgal, c), " | ",
        best != nullptr && run.status.ok() ? absl::StrFormat("%.3f", ours.rms / best->error.rms)
                                           : "–",
        " | ", run.status.ok() ? Ms(run.ms) + " / " + Ms(run.cpu_ms) : "–", " | ",
        best != nullptr ? Ms(best->ms) + " / " + Ms(best->cpu_ms) : "–", " |\n");
    if (run.status.ok()) {
      absl::StrAppend(out, "\n", scan, ": ", ChosenStats(run.edit, spacing), "\n\n");
    }
  }
  absl::StrAppend(out, "\n");
}

int Main(int argc, char** argv) {
  KeepFreedMemory();  // as the server and the command line, for ours and the peers alike
  Options opt;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--points") {
      opt.points = std::stoul(value());
    } else if (a == "--big") {
      opt.big = std::stoul(value());
    } else if (a == "--neighbours") {
      opt.neighbours = std::stoi(value());
    } else if (a == "--threads") {
      opt.threads = std::stoi(value());
    } else if (a == "--params") {
      const std::string tool = value();
      for (absl::string_view kv : absl::StrSplit(value(), ' ', absl::SkipEmpty())) {
        std::pair<std::string, std::string> pair = absl::StrSplit(kv, absl::MaxSplits('=', 1));
        ExtraParams()[tool][pair.first] = pair.second;
      }
    } else if (a == "--family-seed") {
      opt.family_seed = std::stoull(value());
    } else if (a == "--members") {
      opt.members = std::stoi(value());
    } else if (a == "--member-points") {
      std::vector<std::string> range = absl::StrSplit(value(), ',');
      opt.member_min = std::stoul(range[0]);
      opt.member_max = range.size() > 1 ? std::stoul(range[1]) : opt.member_min;
    } else if (a == "--only") {
      for (absl::string_view m : absl::StrSplit(value(), ',')) {
        opt.only.push_back(std::stoi(std::string(m)));
      }
    } else if (a == "--peer-cache") {
      opt.peer_cache = value();
    } else if (a == "--no-peers") {
      opt.family_peers = false;
    } else if (a == "--sweep") {
      opt.sweep = true;
    } else if (a == "--scans") {
      opt.scans = value();
    } else if (a == "--spray-repeat") {
      opt.spray_repeat = std::stoi(value());
    } else if (a == "--quick") {
      opt.points = 10000;
      opt.big = 200000;
      opt.members = 5;
      opt.member_min = 10000;
      opt.member_max = 15000;
    } else if (a == "--sections") {
      opt.sections.clear();
      for (absl::string_view s : absl::StrSplit(value(), ',')) opt.sections.insert(std::string(s));
    } else {
      std::fprintf(stderr,
                   "usage: mls_eval [--points N] [--big N] [--neighbours N] [--threads T] "
                   "[--quick] [--sections family,bunny,smooth,scale,relax,spray] [--params TOOL "
                   "\"k=v ...\"] [--spray-repeat N] [--family-seed S] [--members N] "
                   "[--member-points MIN,MAX] [--only I,J,...] [--peer-cache DIR] [--no-peers] "
                   "[--sweep] [--scans DIR]\n");
      return 2;
    }
  }
  const std::set<std::string> sections = {"family", "bunny", "smooth", "scale", "relax", "spray"};
  for (const std::string& s : opt.sections) {
    if (sections.count(s) == 0) {
      std::fprintf(stderr, "mls_eval: unknown section %s\n", s.c_str());
      return 2;
    }
  }
  StopIfDryRun("mls_eval", absl::StrCat("sections ", absl::StrJoin(opt.sections, ",")));
  std::string out;
  const std::string pcl = PclVersion();
  const std::string cgal = CgalVersion();
  absl::StrAppend(&out, absl::StrFormat("Peers: PCL %s, CGAL %s; %d threads.\n\n",
                                        pcl.empty() ? "not found" : pcl,
                                        cgal.empty() ? "not found" : cgal, Threads(opt)));
  for (const auto& [tool, params] : ExtraParams()) {
    absl::StrAppend(&out, "Extra parameters for `", tool, "`:");
    for (const auto& [k, v] : params) absl::StrAppend(&out, " ", k, "=", v);
    absl::StrAppend(&out, "\n\n");
  }
  // Each section's tables go out as soon as they are complete.
  auto flush = [&out] {
    std::fputs(out.c_str(), stdout);
    std::fflush(stdout);
    out.clear();
  };
  flush();
  if (opt.sections.count("family")) FamilySection(opt, &out), flush();
  if (opt.sections.count("bunny")) BunnySection(opt, &out), flush();
  if (opt.sections.count("smooth")) SmoothSection(opt, &out), flush();
  if (opt.sections.count("scale")) ScaleSection(opt, &out), flush();
  if (opt.sections.count("relax")) RelaxSection(opt, &out), flush();
  if (opt.sections.count("spray")) SpraySection(opt, &out), flush();
  return 0;
}

}  // namespace
}  // namespace scanclean::bench

int main(int argc, char** argv) { return scanclean::bench::Main(argc, argv); }
