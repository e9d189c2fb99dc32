// Outlier-removal evaluation (paper §5.3, §6): our criteria and their combinations against
// PCL's StatisticalOutlierRemoval / RadiusOutlierRemoval and Open3D's
// remove_statistical_outlier, scored against known labels. A plain program, not a test; the
// driver is scripts/eval-outliers.sh, the results are in docs/benchmarks.md.
//
// Modes (first argument):
//   synthetic   labelled generated scans (server/core/sample_scan.h plus a thin fin): one
//               markdown table per set with precision, recall, F1 at each method's best cut,
//               ROC AUC, clustered-outlier recall, the error 1 - F1 and its ratio to the best
//               peer's error; then a summary against the targets.
//   family      members of the evaluation family (tests/bench/eval_family.h): --members N
//               (default 30) from --first I (default 0) of --family-seed S (default a fresh
//               seed of the reporting range, >= 1000, printed); ours with no parameters beside
//               each peer at the best setting of its grid per member, as ratios of the error
//               1 - F1; the median and worst ratio and the members where ours loses.
//               --peer-cache DIR keeps the peers' results per member between runs; --ours
//               k=v,... replaces our defaults (experiments, tuning seeds < 1000 only);
//               --shapes a,b keeps only the members of those shape classes (cad, sheets, ...);
//               --dump DIR writes each member's criteria as the synthetic mode does;
//               --no-peers runs ours alone.
//   real FILE GROUND
//               an airborne LiDAR tile and its reference ground subset; low outliers are
//               labelled by the rule in LabelLowOutliers (documented in the output).
//   speed       1M points: ours at defaults (every choice from the data, all four criteria)
//               and with skip 0, vs PCL's and Open3D's statistical removal (k = 16), alternating.
//   clean FILE OUTDIR
//               a scan without gross outliers: the share our defaults remove, and a copy with
//               the attribute "label" (1 = removed) for `scanclean render --color-by label`.
//   fig15 FILE OUTDIR
//               the paper's Fig. 15 on a real scan: each criterion alone thresholded to remove
//               7 %, one PLY per panel (attribute "label": 1 = removed) for `scanclean render`,
//               and where the removed points lie (borders, creases, elsewhere).
//
// Options: --points N (surface points per synthetic set, default 100000), --work DIR (PLY and
// mask files for the Open3D runs, default a temporary directory), --sets a,b (synthetic sets
// by name), --python EXE (default
// /usr/bin/python3), --dump DIR (raw score columns and labels per set, see g_dump_dir),
// --open3d-script FILE (default tests/bench/outlier_eval_open3d.py of the
// source tree), --no-open3d, --repeats N (speed mode, default 3), --camera-frame (fig15 and
// clean: the scan is in a camera frame with y down; the copies are turned upright).
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <numeric>
#include <optional>
#include <random>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/io/point_file.h"
#include "server/core/knn_graph.h"
#include "server/core/memory.h"
#include "server/core/parallel.h"
#include "server/core/plane_fit.h"
#include "server/core/sample_scan.h"
#include "server/core/selection.h"
#include "server/tools/outliers/outliers.h"
#include "tests/bench/dry_run.h"
#include "tests/bench/eval_family.h"
#include "tests/bench/outlier_eval_peers.h"

#ifndef SCANCLEAN_OUTLIER_EVAL_SCRIPT
#define SCANCLEAN_OUTLIER_EVAL_SCRIPT "tests/bench/outlier_eval_open3d.py"
#endif

namespace scanclean::bench {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "outlier_eval: %s\n", what.c_str());
  std::exit(1);
}

template <typename T>
T Check(absl::StatusOr<T> v, const std::string& what) {
  if (!v.ok()) Die(absl::StrCat(what, ": ", v.status().message()));
  return *std::move(v);
}

struct Args {
  std::string mode;
  std::vector<std::string> positional;
  std::size_t points = 100000;
  std::string work;
  std::string python = "/usr/bin/python3";
  std::string open3d_script = SCANCLEAN_OUTLIER_EVAL_SCRIPT;
  bool open3d = true;
  int repeats = 3;
  bool camera_frame = false;   // fig15: the scan is in a camera frame (y down)
  std::set<std::string> sets;  // synthetic sets to run (empty: all)
  std::string dump;            // when set: raw score columns and labels are written here
  // family mode: the family seed (none: a fresh one of the reporting range, printed), the
  // number of members and the first member's index.
  std::optional<std::uint64_t> family_seed;
  int members = 30;
  int first = 0;
  // family mode: `outliers` parameters for ours instead of the defaults (key=value,...), for
  // experiments on the tuning range only.
  OptionValues ours;
  // family mode: peer results kept per member in this directory between runs (the grids and
  // the family generator are fixed; delete the directory when either changes).
  std::string peer_cache;
  // family mode: only the members of these shape classes (FamilyShapeName; empty: all).
  std::set<std::string> shapes;
  // family mode: ours only (tuning: the criteria's distributions, with --dump).
  bool peers = true;
};

// Set by --dump: each classification writes DIR/NAME.lSKIP.bin (uint64 n, n label bytes, then
// the plane, miniball, reciprocity and statistical columns as n floats each, then n xyz
// positions as floats), for analysis of
// combinations outside this program.
std::string g_dump_dir;

// ---------------------------------------------------------------------------------------------
// Labelled sets.

// A point set with one label per slot (SampleLabel values) and what it is.
struct LabelledSet {
  std::string name;
  std::string description;
  PointSet points;
  std::vector<std::uint8_t> label;  // per slot: 0 surface, 1 scattered, 2 clustered outlier
  int cluster_max = 0;              // largest outlier cluster (points), 0 if unknown
};

std::vector<std::uint8_t> LabelsOf(const PointSet& set) {
  const int index = set.FindAttribute(kSampleLabelAttribute);
  std::vector<std::uint8_t> out(set.slot_count(), 0);
  if (index < 0) return out;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    out[s] = static_cast<std::uint8_t>(std::lround(set.attribute(index)[s]));
  }
  return out;
}

// The outlier mix every synthetic set shares: Gaussian noise along the normal, 5 % uniform
// outliers in the padded bounding box, 1 % in clusters of 5-10 points.
SampleScanOptions BaseOptions(SampleShape shape, std::size_t points, std::uint64_t seed) {
  SampleScanOptions o;
  o.shape = shape;
  o.points = points;
  o.noise = 0.001;
  o.uniform_outliers = 0.05;
  o.clustered_outliers = 0.01;
  o.cluster_min = 5;
  o.cluster_max = 10;
  o.colors = false;
  o.seed = seed;
  return o;
}

LabelledSet FromSample(std::string name, const SampleScanOptions& o) {
  SampleScanReport report;
  LabelledSet set;
  set.points = Check(MakeSampleScan(o, &report), name);
  set.label = LabelsOf(set.points);
  set.name = std::move(name);
  set.cluster_max = o.cluster_max;
  set.description = absl::StrFormat(
      "%s, %d surface points, noise sigma %.2f spacings, density variation %gx, %d scattered + "
      "%d clustered outliers (%d clusters of %d-%d points hovering %g-%g spacings off the "
      "surface)",
      SampleShapeName(o.shape), report.surface, report.noise_sigma / report.spacing,
      o.density_variation, report.scattered_outliers, report.clustered_outliers, report.clusters,
      o.cluster_min, o.cluster_max, o.hover_min, o.hover_max);
  return set;
}

// A square base plate with a thin vertical fin (two faces 2 spacings apart, a top strip and
// two end strips): sharp edges and a feature thinner than a k = 16 neighbourhood. Same
// outlier mix as BaseOptions. Deterministic (mt19937_64 bits mapped by hand).
LabelledSet MakeFinSet(std::size_t points, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  auto uniform = [&rng] { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };
  auto gauss = [&] {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  };
  struct Rect {
    Eigen::Vector3d origin, u, v, normal;
    double area() const { return u.cross(v).norm(); }
  };
  const double base = 1.0, fin_half_length = 0.7, fin_height = 0.5;
  // Spacing of the base plate alone sets the fin thickness (2 spacings).
  const double area_estimate = 4.0 * base * base + 2.0 * 2.0 * fin_half_length * fin_height;
  const double spacing = std::sqrt(area_estimate / static_cast<double>(points));
  const double t = 2.0 * spacing;
  const std::vector<Rect> rects = {
      {{-base, -base, 0}, {2 * base, 0, 0}, {0, 2 * base, 0}, {0, 0, 1}},
      {{-fin_half_length, -t / 2, 0}, {2 * fin_half_length, 0, 0}, {0, 0, fin_height}, {0, -1, 0}},
      {{-fin_half_length, t / 2, 0}, {2 * fin_half_length, 0, 0}, {0, 0, fin_height}, {0, 1, 0}},
      {{-fin_half_length, -t / 2, fin_height}, {2 * fin_half_length, 0, 0}, {0, t, 0}, {0, 0, 1}},
      {{-fin_half_length, -t / 2, 0}, {0, t, 0}, {0, 0, fin_height}, {-1, 0, 0}},
      {{fin_half_length, -t / 2, 0}, {0, t, 0}, {0, 0, fin_height}, {1, 0, 0}},
  };
  std::vector<double> cumulative;
  double total = 0.0;
  for (const Rect& r : rects) cumulative.push_back(total += r.area());
  const Eigen::Vector3d lo(-base, -base, 0.0), hi(base, base, fin_height);
  const double noise_sigma = 0.001 * (hi - lo).norm();
  auto sample = [&](Eigen::Vector3d* p, Eigen::Vector3d* n) {
    const double a = uniform() * total;
    const std::size_t i = std::min<std::size_t>(
        rects.size() - 1,
        std::lower_bound(cumulative.begin(), cumulative.end(), a) - cumulative.begin());
    const Rect& r = rects[i];
    *p = r.origin + uniform() * r.u + uniform() * r.v;
    *n = r.normal;
  };
  LabelledSet set;
  set.name = "fin";
  set.cluster_max = 10;
  int label_index = -1;
  (void)set.points.AddAttribute({std::string(kSampleLabelAttribute), ScalarType::kUInt8},
                                &label_index);
  auto add = [&](const Eigen::Vector3d& p, std::uint8_t label) {
    set.points.Add(p.cast<float>());
    set.label.push_back(label);
  };
  for (std::size_t i = 0; i < points; ++i) {
    Eigen::Vector3d p, n;
    sample(&p, &n);
    add(p + n * (noise_sigma * gauss()), kLabelSurface);
  }
  const Eigen::Vector3d pad = 0.05 * (hi - lo);
  const std::size_t scattered = static_cast<std::size_t>(std::llround(0.05 * points));
  for (std::size_t i = 0; i < scattered; ++i) {
    const Eigen::Vector3d q =
        lo - pad + Eigen::Vector3d(uniform(), uniform(), uniform()).cwiseProduct(hi - lo + 2 * pad);
    add(q, kLabelScatteredOutlier);
  }
  const std::size_t clustered = static_cast<std::size_t>(std::llround(0.01 * points));
  std::size_t made = 0, clusters = 0;
  while (made < clustered) {
    const std::size_t size = std::min<std::size_t>(clustered - made, 5 + rng() % 6);
    Eigen::Vector3d p, n;
    sample(&p, &n);
    const Eigen::Vector3d c = p + n * (spacing * (3.0 + 5.0 * uniform()));
    for (std::size_t j = 0; j < size; ++j) {
      add(c + Eigen::Vector3d(gauss(), gauss(), gauss()) * (0.7 * spacing), kLabelClusteredOutlier);
    }
    made += size;
    ++clusters;
  }
  for (Slot s = 0; s < set.points.slot_count(); ++s)
    set.points.mutable_attribute(label_index)[s] = set.label[s];
  set.description = absl::StrFormat(
      "base plate 2 x 2 with a vertical fin 1.4 long, 0.5 high and 2 spacings thick; %d surface "
      "points, noise sigma %.2f spacings, %d scattered + %d clustered outliers (%d clusters of "
      "5-10 points hovering 3-8 spacings off the surface)",
      points, noise_sigma / spacing, scattered, made, clusters);
  return set;
}

std::vector<float> Xyz(const PointSet& set) {
  std::vector<float> xyz;
  xyz.reserve(3 * set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    const Eigen::Vector3f& p = set.positions()[s];
    xyz.insert(xyz.end(), {p.x(), p.y(), p.z()});
  }
  return xyz;
}

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> slots;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) slots.push_back(s);
  }
  return slots;
}

// Median distance from a point to its nearest neighbour (sets the peers' radius grid).
double MedianNearestDistance(const PointSet& set) {
  KnnGraphOptions o;
  o.k = 1;
  const KnnGraph g = Check(BuildKnnGraph(set, AllSlots(set), o), "nearest neighbours");
  std::vector<float> d;
  for (std::size_t i = 0; i < g.size(); ++i) {
    if (g.Count(i) > 0) d.push_back(std::sqrt(g.Dist2(i)[0]));
  }
  if (d.empty()) return 1.0;
  std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
  return d[d.size() / 2];
}

// With --dump: DIR/STEM.bin as g_dump_dir describes, for `scores` over `points` (`label` per
// entry of `scores`).
void WriteScoreDump(const std::string& stem, const OutlierScores& scores,
                    std::span<const std::uint8_t> label, const PointSet& points) {
  std::ofstream out(std::filesystem::path(g_dump_dir) / absl::StrCat(stem, ".bin"),
                    std::ios::binary);
  const std::uint64_t count = scores.size();
  out.write(reinterpret_cast<const char*>(&count), sizeof(count));
  out.write(reinterpret_cast<const char*>(label.data()), static_cast<std::streamsize>(count));
  for (const std::vector<float>* c :
       {&scores.plane, &scores.miniball, &scores.reciprocity, &scores.statistical}) {
    out.write(reinterpret_cast<const char*>(c->data()),
              static_cast<std::streamsize>(count * sizeof(float)));
  }
  for (Slot slot : scores.slots) {
    out.write(reinterpret_cast<const char*>(points.positions()[slot].data()), 3 * sizeof(float));
  }
  if (!out) Die("cannot write the score dump in " + g_dump_dir);
}

// ---------------------------------------------------------------------------------------------
// Scores.

struct Metrics {
  double precision = 0, recall = 0, f1 = 0;
  double auc = std::nan("");
  bool auc_from_yes_no = false;  // a filter's single operating point: (TPR + TNR) / 2
  double clustered_recall = std::nan("");
  double scattered_recall = std::nan("");
  std::size_t removed = 0;
  double cut = std::nan("");  // best cut of a score: remove chi >= cut
};

struct Truth {
  std::size_t n = 0, positives = 0, scattered = 0, clustered = 0;
};

Truth TruthOf(std::span<const std::uint8_t> label) {
  Truth t;
  t.n = label.size();
  for (std::uint8_t l : label) {
    t.positives += l != 0;
    t.scattered += l == kLabelScatteredOutlier;
    t.clustered += l == kLabelClusteredOutlier;
  }
  return t;
}

double SafeDiv(double a, double b) { return b > 0 ? a / b : std::nan(""); }

void Finish(Metrics* m, const Truth& t, std::size_t tp, std::size_t fp, std::size_t tp_scattered,
            std::size_t tp_clustered) {
  m->removed = tp + fp;
  m->precision = tp + fp > 0 ? static_cast<double>(tp) / static_cast<double>(tp + fp) : 0.0;
  m->recall = SafeDiv(static_cast<double>(tp), static_cast<double>(t.positives));
  m->f1 = t.positives + tp + fp > 0
              ? 2.0 * static_cast<double>(tp) / static_cast<double>(t.positives + tp + fp)
              : 0.0;
  m->scattered_recall =
      SafeDiv(static_cast<double>(tp_scattered), static_cast<double>(t.scattered));
  m->clustered_recall =
      SafeDiv(static_cast<double>(tp_clustered), static_cast<double>(t.clustered));
}

// Metrics of a yes/no filter (removed[i] = 1 when point i is removed).
Metrics ScoreMask(std::span<const std::uint8_t> removed, std::span<const std::uint8_t> label) {
  const Truth t = TruthOf(label);
  std::size_t tp = 0, fp = 0, ts = 0, tc = 0;
  for (std::size_t i = 0; i < label.size(); ++i) {
    if (!removed[i]) continue;
    if (label[i] != 0) {
      ++tp;
      ts += label[i] == kLabelScatteredOutlier;
      tc += label[i] == kLabelClusteredOutlier;
    } else {
      ++fp;
    }
  }
  Metrics m;
  Finish(&m, t, tp, fp, ts, tc);
  const double tpr = m.recall;
  const double tnr =
      SafeDiv(static_cast<double>(t.n - t.positives - fp), static_cast<double>(t.n - t.positives));
  m.auc = 0.5 * (tpr + tnr);
  m.auc_from_yes_no = true;
  return m;
}

// Metrics of a score at its best cut (maximum F1 over every "remove chi >= c"), with the ROC
// AUC of the score (ties count half).
Metrics ScoreAtBestCut(std::span<const float> score, std::span<const std::uint8_t> label) {
  const Truth t = TruthOf(label);
  std::vector<std::uint32_t> order(score.size());
  std::iota(order.begin(), order.end(), 0u);
  std::sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) {
    return score[a] > score[b] || (score[a] == score[b] && a < b);
  });
  Metrics best;
  Finish(&best, t, 0, 0, 0, 0);
  best.cut = 1.0;
  std::size_t tp = 0, fp = 0, ts = 0, tc = 0;
  double wins = 0.0;  // AUC: for each positive, the negatives ranked below it
  const double negatives = static_cast<double>(t.n - t.positives);
  for (std::size_t i = 0; i < order.size();) {
    std::size_t j = i;
    std::size_t group_pos = 0, group_neg = 0;
    while (j < order.size() && score[order[j]] == score[order[i]]) {
      const std::uint8_t l = label[order[j]];
      if (l != 0) {
        ++group_pos;
        ts += l == kLabelScatteredOutlier;
        tc += l == kLabelClusteredOutlier;
      } else {
        ++group_neg;
      }
      ++j;
    }
    const double neg_above = static_cast<double>(fp);
    wins +=
        static_cast<double>(group_pos) * (negatives - neg_above - static_cast<double>(group_neg) +
                                          0.5 * static_cast<double>(group_neg));
    tp += group_pos;
    fp += group_neg;
    Metrics m;
    Finish(&m, t, tp, fp, ts, tc);
    if (m.f1 > best.f1) {
      best = m;
      best.cut = score[order[i]];
    }
    i = j;
  }
  best.auc = SafeDiv(wins, static_cast<double>(t.positives) * negatives);
  return best;
}

// ---------------------------------------------------------------------------------------------
// Methods.

enum class Kind { kPeer, kCriterion, kCombined };

struct Row {
  std::string method;
  std::string setting;
  Metrics metrics;
  Kind kind = Kind::kCombined;
  bool primary = false;  // the combination the targets are checked on
  double ms = std::nan("");
};

std::string WeightsText(const OutlierCombination& c) {
  return absl::StrFormat("w = (%g, %g, %g, %g)", c.w_plane, c.w_miniball, c.w_reciprocity,
                         c.w_statistical);
}

OutlierCombination Weights(double pl, double mb, double bi, double st, OutlierCombineMode mode) {
  OutlierCombination c;
  c.w_plane = pl;
  c.w_miniball = mb;
  c.w_reciprocity = bi;
  c.w_statistical = st;
  c.mode = mode;
  return c;
}

// The choices of our defaults in a few words, from the tool's stats: the skip and the
// criteria the calibration weighted down ("k 16, l 18, pl 0.85 bi 0.00").
std::string StatsBrief(const std::map<std::string, double>& s) {
  auto get = [&](const std::string& key) { return s.count(key) ? s.at(key) : std::nan(""); };
  std::string calibrated;
  static constexpr const char* kNames[4] = {"plane", "miniball", "reciprocity", "statistical"};
  static constexpr const char* kShort[4] = {"pl", "mb", "bi", "st"};
  for (int c = 0; c < 4; ++c) {
    const double f = get(absl::StrCat("calibration_", kNames[c]));
    if (f != 1.0) {
      absl::StrAppend(&calibrated, calibrated.empty() ? "" : " ", kShort[c], " ",
                      absl::StrFormat("%.2f", f));
    }
  }
  return absl::StrFormat("k %g, l %g%s%s", get("k"), get("skip"), calibrated.empty() ? "" : ", ",
                         calibrated);
}

// Our criteria and combinations with skips 0 and `cluster_skip`.
std::vector<Row> EvaluateOurs(const LabelledSet& set, int cluster_skip,
                              std::vector<double>* ms_out) {
  std::vector<Row> rows;
  HashGrid grid(EstimateCellSize(set.points));
  grid.Build(set.points);
  Selection selection;
  const PointView view{set.points, grid, selection};
  const std::vector<Slot> slots = AllSlots(set.points);
  {
    // What a user gets with no parameters: the skip, the calibration and the cut from the data.
    const auto start = Clock::now();
    const Edit edit = Check(RemoveOutliers(view, slots, OutlierOptions{}), "RemoveOutliers");
    const double ms = MsSince(start);
    std::vector<std::uint8_t> removed, label;
    for (Slot s : slots) {
      removed.push_back(
          std::binary_search(edit.removed.begin(), edit.removed.end(), set.points.id(s)));
      label.push_back(set.label[s]);
    }
    if (!g_dump_dir.empty()) {
      const OutlierScores scores =
          Check(ClassifyOutliers(view, slots, OutlierOptions{}), "ClassifyOutliers");
      WriteScoreDump(absl::StrCat(set.name, ".defaults"), scores, label, set.points);
      std::ofstream(std::filesystem::path(g_dump_dir) / absl::StrCat(set.name, ".defaults.json"))
          << nlohmann::json(edit.stats).dump() << "\n";
    }
    Row row{"ours, defaults", absl::StrCat("no parameters: ", StatsBrief(edit.stats)),
            ScoreMask(removed, label), Kind::kCombined};
    row.primary = true;
    row.ms = ms;
    rows.push_back(row);
  }
  std::vector<int> skips = {0};
  if (cluster_skip > 0) skips.push_back(cluster_skip);
  for (int skip : skips) {
    OutlierOptions options;
    options.k = 16;
    options.skip = skip;
    const auto start = Clock::now();
    const OutlierScores scores = Check(ClassifyOutliers(view, slots, options), "ClassifyOutliers");
    if (ms_out != nullptr) ms_out->push_back(MsSince(start));
    // The paper's plane fit (eq. 3, local noise scale); the other columns are the same.
    OutlierOptions paper_options = options;
    paper_options.plane_scale = OutlierPlaneScale::kLocal;
    const OutlierScores paper =
        Check(ClassifyOutliers(view, slots, paper_options), "ClassifyOutliers (local scale)");
    // The neighbourhood noise scale (the default before the consensus scale).
    OutlierOptions pooled_options = options;
    pooled_options.plane_scale = OutlierPlaneScale::kNeighbourhood;
    const OutlierScores pooled = Check(ClassifyOutliers(view, slots, pooled_options),
                                       "ClassifyOutliers (neighbourhood scale)");
    std::vector<std::uint8_t> label(scores.size());
    for (std::size_t i = 0; i < scores.size(); ++i) label[i] = set.label[scores.slots[i]];
    if (!g_dump_dir.empty()) {
      WriteScoreDump(absl::StrCat(set.name, ".l", skip), scores, label, set.points);
    }
    const std::string l = absl::StrCat("l = ", skip);
    const std::pair<const char*, const std::vector<float>*> columns[] = {
        {"plane fit (eq. 3)", &paper.plane},
        {"plane fit, neighbourhood scale", &pooled.plane},
        {"plane fit, consensus scale", &scores.plane},
        {"miniball (eq. 4)", &scores.miniball},
        {"reciprocity (eq. 5)", &scores.reciprocity},
        {"statistical", &scores.statistical}};
    for (const auto& [name, column] : columns) {
      Row row{name, l, ScoreAtBestCut(*column, label), Kind::kCriterion};
      rows.push_back(row);
    }
    const OutlierCombination defaults;
    // Rows on the paper's columns (eq. 3 plane fit), the neighbourhood scale, then the default
    // (consensus scale).
    const std::vector<std::tuple<std::string, OutlierCombination, const OutlierScores*>> combos = {
        {"eq. 6 linear", Weights(1, 1, 1, 0, OutlierCombineMode::kLinear), &paper},
        {"eq. 6 linear", Weights(1, 1, 1, 1, OutlierCombineMode::kLinear), &paper},
        {"eq. 6 linear", Weights(1, 0, 0, 1, OutlierCombineMode::kLinear), &paper},
        {"max", Weights(1, 0, 0, 1, OutlierCombineMode::kMax), &paper},
        {"max, plane_scale = local", defaults, &paper},
        {"max, plane_scale = neighbourhood", defaults, &pooled},
        {"max, equal weights", Weights(1, 1, 1, 1, OutlierCombineMode::kMax), &scores},
        {absl::StrCat(std::string(OutlierCombineModeName(defaults.mode)), " (default weights)"),
         defaults, &scores},
    };
    for (const auto& [name, combo, source] : combos) {
      const std::vector<float> combined = CombineScores(*source, combo);
      Row row{name, absl::StrCat(l, ", ", WeightsText(combo)), ScoreAtBestCut(combined, label),
              Kind::kCombined};
      rows.push_back(row);
      if (&combo == &std::get<1>(combos.back())) {
        // The same at the fixed default threshold: what a user gets without tuning.
        std::vector<std::uint8_t> removed(combined.size());
        for (std::size_t i = 0; i < combined.size(); ++i) {
          removed[i] = combined[i] > OutlierOptions::kDefaultThreshold;
        }
        Row fixed{absl::StrCat(name, ", fixed cut"),
                  absl::StrCat(l, ", chi > ", OutlierOptions::kDefaultThreshold),
                  ScoreMask(removed, label), Kind::kCombined};
        rows.push_back(fixed);
      }
    }
  }
  return rows;
}

// Keeps the row with the highest F1 (ties: the first).
void KeepBest(std::optional<Row>* best, Row row) {
  if (!best->has_value() || row.metrics.f1 > (*best)->metrics.f1) *best = std::move(row);
}

// Peer grids: wide enough that the best setting lies inside them on every set.
constexpr int kSorMeanK[] = {8, 16, 32, 64};
constexpr double kSorStddev[] = {0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0};
constexpr double kRorRadius[] = {2.0, 3.0, 4.0, 6.0, 8.0};  // times the median NN distance
constexpr int kRorMinNeighbors[] = {2, 4, 8, 16, 24, 32};

std::string JoinNumbers(std::span<const double> v) {
  std::string s;
  for (double x : v) absl::StrAppend(&s, s.empty() ? "" : ",", x);
  return s;
}

void WritePlyXyz(const std::string& path, std::span<const float> xyz) {
  std::ofstream out(path, std::ios::binary);
  out << "ply\nformat binary_little_endian 1.0\nelement vertex " << xyz.size() / 3
      << "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  out.write(reinterpret_cast<const char*>(xyz.data()),
            static_cast<std::streamsize>(xyz.size() * sizeof(float)));
  if (!out) Die("cannot write " + path);
}

// The three peers at their best grid settings (one row each; none when a peer is missing).
std::vector<Row> EvaluatePeers(const LabelledSet& set, const Args& args) {
  std::vector<Row> rows;
  const std::vector<float> xyz = Xyz(set.points);
  std::vector<std::uint8_t> label;
  for (Slot s = 0; s < set.points.slot_count(); ++s) {
    if (set.points.is_live(s)) label.push_back(set.label[s]);
  }
  if (HavePcl()) {
    std::optional<Row> best;
    for (int k : kSorMeanK) {
      for (double m : kSorStddev) {
        const auto start = Clock::now();
        const std::vector<std::uint8_t> removed = PclStatisticalRemoved(xyz, k, m);
        Row row{"PCL StatisticalOutlierRemoval",
                absl::StrFormat("mean_k = %d, stddev_mul = %g", k, m), ScoreMask(removed, label),
                Kind::kPeer};
        row.ms = MsSince(start);
        KeepBest(&best, std::move(row));
      }
    }
    rows.push_back(*best);
    best.reset();
    const double h = MedianNearestDistance(set.points);
    for (double r : kRorRadius) {
      for (int m : kRorMinNeighbors) {
        const auto start = Clock::now();
        const std::vector<std::uint8_t> removed = PclRadiusRemoved(xyz, r * h, m);
        Row row{"PCL RadiusOutlierRemoval",
                absl::StrFormat("radius = %g h (%.4g), min_neighbors = %d", r, r * h, m),
                ScoreMask(removed, label), Kind::kPeer};
        row.ms = MsSince(start);
        KeepBest(&best, std::move(row));
      }
    }
    rows.push_back(*best);
  }
  if (args.open3d) {
    const std::string ply = (std::filesystem::path(args.work) / (set.name + ".ply")).string();
    const std::string masks = (std::filesystem::path(args.work) / (set.name + ".o3d.bin")).string();
    const std::string json_path =
        (std::filesystem::path(args.work) / (set.name + ".o3d.json")).string();
    WritePlyXyz(ply, xyz);
    std::vector<double> nb(std::begin(kSorMeanK), std::end(kSorMeanK));
    const std::vector<double> stds(std::begin(kSorStddev), std::end(kSorStddev));
    const std::string command =
        absl::StrCat("'", args.python, "' '", args.open3d_script, "' '", ply, "' '", masks, "' ",
                     JoinNumbers(nb), " ", JoinNumbers(stds), " > '", json_path, "'");
    if (std::system(command.c_str()) != 0) Die("Open3D run failed: " + command);
    std::ifstream json_in(json_path);
    const nlohmann::json info = nlohmann::json::parse(json_in);
    std::ifstream mask_in(masks, std::ios::binary);
    std::vector<std::uint8_t> removed(label.size());
    std::optional<Row> best;
    for (const auto& s : info["settings"]) {
      mask_in.read(reinterpret_cast<char*>(removed.data()),
                   static_cast<std::streamsize>(removed.size()));
      if (!mask_in) Die("short Open3D mask file " + masks);
      Row row{
          absl::StrCat("Open3D ", info["version"].get<std::string>(),
                       " remove_statistical_outlier"),
          absl::StrFormat("nb_neighbors = %d, std_ratio = %g", s[0].get<int>(), s[1].get<double>()),
          ScoreMask(removed, label), Kind::kPeer};
      row.ms = s[2].get<double>();
      KeepBest(&best, std::move(row));
    }
    if (best.has_value()) rows.push_back(*best);
    std::filesystem::remove(ply);
    std::filesystem::remove(masks);
    std::filesystem::remove(json_path);
  }
  return rows;
}

// ---------------------------------------------------------------------------------------------
// Output.

std::string Num(double v, int digits = 3) {
  if (std::isnan(v)) return "–";
  return absl::StrFormat("%.*f", digits, v);
}

struct SetSummary {
  std::string name;
  bool harder = false;
  double best_peer_error = std::nan("");
  std::string best_peer;
  double primary_error = std::nan("");
  double primary_clustered_recall = std::nan("");
  double best_combined_error = std::nan("");
  std::string best_combined;
};

SetSummary PrintTable(const LabelledSet& set, const std::vector<Row>& rows, bool harder) {
  SetSummary summary;
  summary.name = set.name;
  summary.harder = harder;
  for (const Row& r : rows) {
    const double e = 1.0 - r.metrics.f1;
    if (r.kind == Kind::kPeer && !(e >= summary.best_peer_error)) {
      summary.best_peer_error = e;
      summary.best_peer = r.method;
    }
    if (r.kind == Kind::kCombined && !(e >= summary.best_combined_error)) {
      summary.best_combined_error = e;
      summary.best_combined = absl::StrCat(r.method, ", ", r.setting);
    }
    if (r.primary) {
      summary.primary_error = e;
      summary.primary_clustered_recall = r.metrics.clustered_recall;
    }
  }
  absl::PrintF("\n### %s%s\n\n%s.\n\n", set.name.c_str(), harder ? " (harder)" : "",
               set.description.c_str());
  absl::PrintF(
      "| method | best setting | P | R | F1 | AUC | R clustered | error 1-F1 | / best peer |\n");
  absl::PrintF("| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
  for (const Row& r : rows) {
    const double e = 1.0 - r.metrics.f1;
    std::string setting = r.setting;
    if (!std::isnan(r.metrics.cut)) absl::StrAppend(&setting, ", cut chi >= ", Num(r.metrics.cut));
    const std::string auc = absl::StrCat(Num(r.metrics.auc), r.metrics.auc_from_yes_no ? "*" : "");
    const std::string name = r.primary ? absl::StrCat("**", r.method, "**") : r.method;
    absl::PrintF("| %s | %s | %s | %s | %s | %s | %s | %s | %s |\n", name.c_str(), setting.c_str(),
                 Num(r.metrics.precision).c_str(), Num(r.metrics.recall).c_str(),
                 Num(r.metrics.f1).c_str(), auc.c_str(), Num(r.metrics.clustered_recall).c_str(),
                 Num(e).c_str(), Num(SafeDiv(e, summary.best_peer_error), 2).c_str());
  }
  std::fflush(stdout);
  return summary;
}

void PrintLegend() {
  absl::PrintF(
      "P, R, F1 at each method's best setting (filters: best point of the parameter grid; our "
      "scores: best cut over all thresholds). AUC: ROC area of the score; `*` = a yes/no filter, "
      "whose single operating point gives (TPR + TNR) / 2. R clustered: share of the clustered "
      "outliers removed at that setting. Error = 1 - F1; \"/ best peer\" divides it by the "
      "lowest peer error of the set. Bold: ours with no parameters (skip, calibration and cut "
      "chosen from the data: a yes/no removal, the targets below); the other rows of ours at "
      "the skip they name and their best cut. k = 16 for all our rows.\n");
}

// ---------------------------------------------------------------------------------------------
// Modes.

int RunSynthetic(const Args& args) {
  const std::size_t n = args.points;
  std::vector<std::pair<LabelledSet, bool>> sets;
  sets.push_back({FromSample("sphere", BaseOptions(SampleShape::kSphere, n, 11)), false});
  sets.push_back({FromSample("torus", BaseOptions(SampleShape::kTorus, n, 12)), false});
  sets.push_back({FromSample("heightfield", BaseOptions(SampleShape::kHeightField, n, 13)), false});
  sets.push_back({FromSample("block", BaseOptions(SampleShape::kBlock, n, 14)), false});
  {
    SampleScanOptions o = BaseOptions(SampleShape::kHeightField, n, 21);
    o.density_variation = 10.0;
    sets.push_back({FromSample("density-10x", o), true});
  }
  {
    SampleScanOptions o = BaseOptions(SampleShape::kSphere, n, 22);
    o.hover_min = 1.5;
    o.hover_max = 5.0;
    sets.push_back({FromSample("hovering", o), true});
  }
  sets.push_back({MakeFinSet(n, 23), true});

  absl::PrintF("## Outlier removal on labelled synthetic scans\n\n");
  absl::PrintF(
      "Machine: %u hardware threads; our classifier uses all of them (threads = 0). %s\n\n",
      std::thread::hardware_concurrency(),
      HavePcl() ? PclVersion().c_str() : "PCL not found: PCL rows skipped.");
  PrintLegend();
  std::vector<SetSummary> summaries;
  for (auto& [set, harder] : sets) {
    if (!args.sets.empty() && args.sets.count(set.name) == 0) continue;
    std::vector<Row> rows = EvaluatePeers(set, args);
    std::vector<Row> ours = EvaluateOurs(set, set.cluster_max, nullptr);
    rows.insert(rows.end(), ours.begin(), ours.end());
    summaries.push_back(PrintTable(set, rows, harder));
  }
  absl::PrintF("\n### Targets\n\n");
  absl::PrintF(
      "| set | best peer | its error | ours (defaults) error | ratio (target <= 0.5) | R "
      "clustered (target >= 0.9) | best combined of ours | its error |\n");
  absl::PrintF("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
  int misses = 0;
  for (const SetSummary& s : summaries) {
    const double ratio = SafeDiv(s.primary_error, s.best_peer_error);
    const bool ok_ratio = ratio <= 0.5;
    const bool ok_recall = s.primary_clustered_recall >= 0.9;
    if (s.harder && !ok_ratio) ++misses;
    if (!ok_recall) ++misses;
    absl::PrintF("| %s%s | %s | %s | %s | %s%s | %s%s | %s | %s |\n", s.name.c_str(),
                 s.harder ? " (harder)" : "", s.best_peer.c_str(), Num(s.best_peer_error).c_str(),
                 Num(s.primary_error).c_str(), Num(ratio, 2).c_str(),
                 s.harder ? (ok_ratio ? " ok" : " **missed**") : "",
                 Num(s.primary_clustered_recall).c_str(), ok_recall ? " ok" : " **missed**",
                 s.best_combined.c_str(), Num(s.best_combined_error).c_str());
  }
  absl::PrintF("\n%d target(s) missed (error ratio on the harder sets, clustered recall on all).\n",
               misses);
  return 0;
}

// Reads a point file; dies on error.
PointSet Load(const std::string& path) {
  ReadOptions options;
  options.drop_invalid_points = true;
  return Check(ReadPointFile(path, options), path);
}

// Labels the low outliers of an airborne LiDAR tile. Rule: a point is a low outlier when it is
// not in the reference ground subset (exact coordinates) and lies more than `depth_m` below
// the local ground minimum, the lowest of the `neighbours` reference-ground points nearest to
// it horizontally (ties by height). The minimum, not the median: on a steep slope (samp11) the
// median of the nearest ground points stands above many points of the slope that are no
// outliers. Returns labels per slot of `all` (0 or kLabelScatteredOutlier) and the number of
// ground points matched.
std::vector<std::uint8_t> LabelLowOutliers(const PointSet& all, const PointSet& ground,
                                           double depth_m, int neighbours, std::size_t* matched) {
  std::set<std::tuple<double, double, double>> ground_keys;
  std::vector<Eigen::Vector3d> g;
  for (Slot s = 0; s < ground.slot_count(); ++s) {
    if (!ground.is_live(s)) continue;
    const Eigen::Vector3d w = ground.ToWorld(ground.positions()[s]);
    ground_keys.insert({w.x(), w.y(), w.z()});
    g.push_back(w);
  }
  std::vector<std::uint8_t> label(all.slot_count(), 0);
  *matched = 0;
  std::vector<std::pair<double, double>> d;  // (horizontal distance^2, z)
  for (Slot s = 0; s < all.slot_count(); ++s) {
    if (!all.is_live(s)) continue;
    const Eigen::Vector3d p = all.ToWorld(all.positions()[s]);
    const bool is_ground = ground_keys.count({p.x(), p.y(), p.z()}) > 0;
    *matched += is_ground;
    if (is_ground) continue;
    d.clear();
    for (const Eigen::Vector3d& q : g) {
      d.push_back({(q.head<2>() - p.head<2>()).squaredNorm(), q.z()});
    }
    const std::size_t m = std::min<std::size_t>(neighbours, d.size());
    if (m == 0) continue;
    std::partial_sort(d.begin(), d.begin() + m, d.end());
    double lowest = d[0].second;
    for (std::size_t i = 1; i < m; ++i) lowest = std::min(lowest, d[i].second);
    if (p.z() < lowest - depth_m) label[s] = kLabelScatteredOutlier;
  }
  return label;
}

int RunReal(const Args& args) {
  if (args.positional.size() != 2) Die("real: expected FILE GROUND");
  LabelledSet set;
  set.points = Load(args.positional[0]);
  const PointSet ground = Load(args.positional[1]);
  std::size_t matched = 0;
  constexpr double kDepth = 1.0;
  constexpr int kNeighbours = 8;
  set.label = LabelLowOutliers(set.points, ground, kDepth, kNeighbours, &matched);
  set.name = std::filesystem::path(args.positional[0]).filename().string();
  set.cluster_max = 10;
  const Truth t = TruthOf(set.label);
  // Depth histogram of the labelled points, for the record.
  set.description = absl::StrFormat(
      "%d points, %d of them in the reference ground subset; labelled outliers: %d points that "
      "are not ground and lie more than %g m below the lowest of their %d horizontally nearest "
      "ground points",
      set.points.size(), matched, t.positives, kDepth, kNeighbours);
  absl::PrintF("## Outlier removal on a real airborne scan\n\n");
  PrintLegend();
  std::vector<Row> rows = EvaluatePeers(set, args);
  std::vector<Row> ours = EvaluateOurs(set, set.cluster_max, nullptr);
  rows.insert(rows.end(), ours.begin(), ours.end());
  const SetSummary s = PrintTable(set, rows, false);
  absl::PrintF("\nOurs (defaults) error %s vs best peer (%s) %s: ratio %s.\n",
               Num(s.primary_error).c_str(), s.best_peer.c_str(), Num(s.best_peer_error).c_str(),
               Num(SafeDiv(s.primary_error, s.best_peer_error), 2).c_str());
  return 0;
}

// Open3D's remove_statistical_outlier(nb_neighbors = 16, std_ratio = 1) on `xyz`, timed inside
// the script around the call alone (wall and process CPU, ms); {nan, nan} without Open3D.
std::pair<double, double> TimeOpen3dSor(const Args& args, std::span<const float> xyz) {
  if (!args.open3d) return {std::nan(""), std::nan("")};
  const std::filesystem::path work(args.work);
  const std::string ply = (work / "speed.ply").string();
  const std::string masks = (work / "speed.o3d.bin").string();
  const std::string json_path = (work / "speed.o3d.json").string();
  static bool written = false;  // the same points for every repeat
  if (!written) WritePlyXyz(ply, xyz);
  written = true;
  const std::string command = absl::StrCat("'", args.python, "' '", args.open3d_script, "' '", ply,
                                           "' '", masks, "' 16 1 > '", json_path, "'");
  if (std::system(command.c_str()) != 0) Die("Open3D run failed: " + command);
  std::ifstream json_in(json_path);
  const nlohmann::json info = nlohmann::json::parse(json_in);
  const auto& setting = info["settings"][0];
  return {setting[2].get<double>(), setting[3].get<double>()};
}

int RunSpeed(const Args& args) {
  SampleScanOptions o = BaseOptions(SampleShape::kHeightField, 1000000, 31);
  SampleScanReport report;
  const PointSet points = Check(MakeSampleScan(o, &report), "1M scan");
  HashGrid grid(EstimateCellSize(points));
  grid.Build(points);
  Selection selection;
  const PointView view{points, grid, selection};
  const std::vector<Slot> slots = AllSlots(points);
  const std::vector<float> xyz = Xyz(points);
  const OutlierOptions defaults;
  OutlierOptions no_skip;  // the paper's neighbourhood (the previous default)
  no_skip.skip = 0;
  struct Series {
    std::string name;
    std::vector<double> wall, cpu;
  };
  std::vector<Series> series = {
      {"ours at defaults: RemoveOutliers with no parameters (the skip chosen from the data, all "
       "four criteria, calibration, cut; kNN rows included)",
       {},
       {}},
      {"ours, skip = 0 (the paper's neighbourhood), otherwise the same", {}, {}},
      {absl::StrCat(PclVersion(),
                    " StatisticalOutlierRemoval, mean_k = 16 (k-d tree build "
                    "included)"),
       {},
       {}},
      {"Open3D remove_statistical_outlier, nb_neighbors = 16, std_ratio = 1 (KD tree build "
       "included)",
       {},
       {}},
  };
  // Process CPU time (all threads) in ms, next to the wall time: the machine may be shared.
  auto cpu_ms = [] { return 1000.0 * static_cast<double>(std::clock()) / CLOCKS_PER_SEC; };
  std::map<std::string, double> chosen;
  for (int r = 0; r < args.repeats; ++r) {
    for (int which = 0; which < 2; ++which) {
      const auto start = Clock::now();
      const double cpu_start = cpu_ms();
      const Edit edit =
          Check(RemoveOutliers(view, slots, which == 0 ? defaults : no_skip), "RemoveOutliers");
      series[which].wall.push_back(MsSince(start));
      series[which].cpu.push_back(cpu_ms() - cpu_start);
      if (which == 0) chosen = edit.stats;
    }
    if (HavePcl()) {
      const auto start = Clock::now();
      const double cpu_start = cpu_ms();
      const std::vector<std::uint8_t> removed = PclStatisticalRemoved(xyz, 16, 1.0);
      series[2].wall.push_back(MsSince(start));
      series[2].cpu.push_back(cpu_ms() - cpu_start);
      if (removed.size() != points.size()) Die("short PCL mask");
    }
    const auto [wall, cpu] = TimeOpen3dSor(args, xyz);
    if (std::isfinite(wall)) {
      series[3].wall.push_back(wall);
      series[3].cpu.push_back(cpu);
    }
  }
  auto best = [](const std::vector<double>& v) {
    return v.empty() ? std::nan("") : *std::min_element(v.begin(), v.end());
  };
  auto text = [](std::vector<double> v) {
    if (v.empty()) return std::string("–");
    std::sort(v.begin(), v.end());
    return absl::StrFormat("%.0f ms (median %.0f ms)", v.front(), v[v.size() / 2]);
  };
  absl::PrintF(
      "## Speed: %d points (bumpy height field with 5 %% + 1 %% outliers, generation order)\n\n",
      points.size());
  absl::PrintF(
      "%u hardware threads; ours with threads = 0 (%d workers); %d repeats, alternating. Ours at "
      "defaults chose %s.\n\n",
      std::thread::hardware_concurrency(), ResolveThreads(0), args.repeats,
      StatsBrief(chosen).c_str());
  absl::PrintF("| method | best wall time | process CPU time |\n| --- | --- | --- |\n");
  for (const Series& s : series) {
    if (s.wall.empty()) continue;
    absl::PrintF("| %s | %s | %s |\n", s.name.c_str(), text(s.wall).c_str(), text(s.cpu).c_str());
  }
  absl::PrintF(
      "\nRatio ours at defaults / Open3D SOR (best runs): %s wall, %s CPU (target <= 1); / PCL "
      "SOR: %s wall.\n",
      Num(best(series[0].wall) / best(series[3].wall), 2).c_str(),
      Num(best(series[0].cpu) / best(series[3].cpu), 2).c_str(),
      Num(best(series[0].wall) / best(series[2].wall), 2).c_str());
  return 0;
}

// Our defaults on one labelled set: the removal mask, its time and what was chosen.
struct DefaultRun {
  Metrics metrics;
  double ms = 0.0;
  double removed_share = 0.0;
  std::vector<std::uint8_t> removed_mask;  // per live slot, ascending
  std::map<std::string, double> stats;
};

DefaultRun RunDefaults(const LabelledSet& set, const OptionValues& params = {}) {
  HashGrid grid(EstimateCellSize(set.points));
  grid.Build(set.points);
  Selection selection;
  const PointView view{set.points, grid, selection};
  const std::vector<Slot> slots = AllSlots(set.points);
  const OutlierOptions defaults = Check(ParseOutlierOptions(params), "--ours");
  DefaultRun run;
  const auto start = Clock::now();
  const Edit edit = Check(RemoveOutliers(view, slots, defaults), "RemoveOutliers");
  run.ms = MsSince(start);
  std::vector<std::uint8_t> removed, label;
  for (Slot s : slots) {
    removed.push_back(
        std::binary_search(edit.removed.begin(), edit.removed.end(), set.points.id(s)));
    label.push_back(set.label[s]);
  }
  run.metrics = ScoreMask(removed, label);
  run.removed_mask = removed;
  run.removed_share = static_cast<double>(edit.removed.size()) / static_cast<double>(slots.size());
  run.stats = edit.stats;
  return run;
}

// A scan without gross outliers: the share our defaults remove, and a copy of the scan with
// the attribute "label" (1 = removed) for `scanclean render --color-by label` (before/after
// pictures in docs/tools/outliers.md). --camera-frame turns a camera-frame scan upright.
int RunClean(const Args& args) {
  if (args.positional.size() != 2) Die("clean: expected FILE OUTDIR");
  const std::string input = args.positional[0];
  const std::filesystem::path out_dir = args.positional[1];
  std::filesystem::create_directories(out_dir);
  LabelledSet set;
  set.points = Load(input);
  set.label.assign(set.points.slot_count(), 0);
  set.name = std::filesystem::path(input).stem().string();
  const DefaultRun ours = RunDefaults(set);
  absl::PrintF("| %s | %d | %.2f %% (%d points) | %.0f ms | %s |\n",
               std::filesystem::path(input).filename().string().c_str(), set.points.size(),
               100.0 * ours.removed_share,
               static_cast<std::size_t>(std::llround(ours.removed_share * set.points.size())),
               ours.ms, StatsBrief(ours.stats).c_str());
  PointSet copy = set.points;
  if (args.camera_frame) {
    for (Eigen::Vector3f& p : copy.mutable_positions()) p = Eigen::Vector3f(-p.x(), -p.y(), p.z());
  }
  int index = -1;
  if (!copy.AddAttribute({"label", ScalarType::kUInt8}, &index).ok()) Die("label attribute");
  const std::vector<Slot> slots = AllSlots(set.points);
  for (std::size_t i = 0; i < slots.size(); ++i) {
    copy.mutable_attribute(index)[slots[i]] = ours.removed_mask[i];
  }
  const std::string path = (out_dir / (set.name + ".removed.ply")).string();
  if (absl::Status st = WritePointFile(copy, path); !st.ok()) Die(std::string(st.message()));
  return 0;
}

// Fig. 15: the removal of 7 % by each criterion alone, and where the removed points lie.
int RunFig15(const Args& args) {
  if (args.positional.size() != 2) Die("fig15: expected FILE OUTDIR");
  const std::string input = args.positional[0];
  const std::filesystem::path out_dir = args.positional[1];
  std::filesystem::create_directories(out_dir);
  const PointSet points = Load(input);
  HashGrid grid(EstimateCellSize(points));
  grid.Build(points);
  Selection selection;
  const PointView view{points, grid, selection};
  const std::vector<Slot> slots = AllSlots(points);
  OutlierOptions options;
  options.k = 16;
  options.plane_scale = OutlierPlaneScale::kLocal;  // the paper's criteria as printed
  const OutlierScores scores = Check(ClassifyOutliers(view, slots, options), "ClassifyOutliers");
  const std::size_t n = scores.size();

  // Regions from the k = 16 neighbourhood of each point (p excluded), independent of the
  // criteria: "border" when the neighbours, projected into their least-squares plane, leave an
  // angular gap above 90 degrees around p; "crease" when not border and the surface variation
  // lambda_0 / (lambda_0 + lambda_1 + lambda_2) exceeds kCreaseVariation; "isolated" when the
  // nearest neighbour is farther than 3 median nearest-neighbour distances (these are region
  // "other" for the shares, but counted separately).
  constexpr double kCreaseVariation = 0.05;
  KnnGraphOptions go;
  go.k = 16;
  const KnnGraph graph = Check(BuildKnnGraph(points, scores.slots, go), "graph");
  const double h = MedianNearestDistance(points);
  enum Region : std::uint8_t { kOther = 0, kBorder = 1, kCrease = 2 };
  std::vector<std::uint8_t> region(n, kOther);
  std::vector<std::uint8_t> isolated(n, 0);
  const auto positions = points.positions();
  for (std::size_t i = 0; i < n; ++i) {
    const auto nb = graph.Neighbors(i);
    if (nb.size() < 3) continue;
    const Eigen::Vector3d p = positions[scores.slots[i]].cast<double>();
    std::vector<Eigen::Vector3d> local;
    for (Slot q : nb) local.push_back(positions[q].cast<double>() - p);
    isolated[i] = std::sqrt(graph.Dist2(i)[0]) > 3.0 * h;
    const PlaneFit fit = FitPlane(local);
    const Eigen::Vector3d u = fit.major_axis;
    const Eigen::Vector3d v = fit.normal.cross(u).normalized();
    std::vector<double> angles;
    for (const Eigen::Vector3d& q : local) {
      const Eigen::Vector3d t = q - fit.normal * fit.normal.dot(q);
      if (t.squaredNorm() > 0) angles.push_back(std::atan2(t.dot(v), t.dot(u)));
    }
    std::sort(angles.begin(), angles.end());
    double gap = angles.empty() ? 2 * M_PI : angles.front() + 2 * M_PI - angles.back();
    for (std::size_t j = 1; j < angles.size(); ++j) gap = std::max(gap, angles[j] - angles[j - 1]);
    const double sum = fit.eigenvalues.sum();
    if (gap > M_PI / 2) {
      region[i] = kBorder;
    } else if (sum > 0 && fit.eigenvalues[0] / sum > kCreaseVariation) {
      region[i] = kCrease;
    }
  }
  auto share = [&](std::span<const std::uint8_t> removed) {
    std::array<std::size_t, 4> c{};  // border, crease, other, isolated
    std::size_t total = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (!removed[i]) continue;
      ++total;
      ++c[region[i] == kBorder ? 0 : region[i] == kCrease ? 1 : 2];
      c[3] += isolated[i];
    }
    return std::make_pair(c, total);
  };
  // Writes a copy of the scan with attribute "label" (`values` per score row).
  auto write_panel = [&](const std::string& name, std::span<const std::uint8_t> values) {
    PointSet copy = points;
    if (args.camera_frame) {
      // Camera frame (y down, z forward): a half turn about the optical axis puts up on +y for
      // `scanclean render --up y`, without mirroring.
      for (Eigen::Vector3f& p : copy.mutable_positions())
        p = Eigen::Vector3f(-p.x(), -p.y(), p.z());
    }
    int index = -1;
    if (!copy.AddAttribute({"label", ScalarType::kUInt8}, &index).ok()) Die("label attribute");
    for (std::size_t i = 0; i < n; ++i) copy.mutable_attribute(index)[scores.slots[i]] = values[i];
    const std::string path = (out_dir / (name + ".ply")).string();
    if (absl::Status s = WritePointFile(copy, path); !s.ok()) Die(std::string(s.message()));
  };
  std::vector<std::uint8_t> region_panel(n);
  for (std::size_t i = 0; i < n; ++i)
    region_panel[i] = region[i] == kBorder ? 4 : region[i] == kCrease ? 3 : 0;
  write_panel("regions", region_panel);
  std::vector<std::uint8_t> all(n, 1);
  const auto [base_counts, base_total] = share(all);
  absl::PrintF("## Fig. 15 on %s\n\n", std::filesystem::path(input).filename().string().c_str());
  absl::PrintF(
      "%d points, k = 16, l = 0; each criterion alone (its weight 1, the others 0) with "
      "percent = 7 removes %d points. Regions: border = angular gap > 90 deg of the "
      "neighbours in their plane; crease = surface variation > %g (not border); "
      "isolated = nearest neighbour > 3 x the median NN distance (%.4g).\n\n",
      n, static_cast<std::size_t>(std::llround(0.07 * static_cast<double>(n))), kCreaseVariation,
      h);
  absl::PrintF(
      "| removed by | points | at borders | at creases | elsewhere | isolated | "
      "also in the statistical criterion's 7 %% |\n| --- | --- | --- | --- | --- | --- | --- |\n");
  auto pct = [](std::size_t a, std::size_t b) {
    return absl::StrFormat("%.1f %%", 100.0 * static_cast<double>(a) /
                                          static_cast<double>(std::max<std::size_t>(b, 1)));
  };
  absl::PrintF("| (whole scan) | %d | %s | %s | %s | %s | – |\n", base_total,
               pct(base_counts[0], base_total).c_str(), pct(base_counts[1], base_total).c_str(),
               pct(base_counts[2], base_total).c_str(), pct(base_counts[3], base_total).c_str());
  const std::array<std::pair<const char*, OutlierCombination>, 4> criteria = {{
      {"miniball", Weights(0, 1, 0, 0, OutlierCombineMode::kLinear)},
      {"plane", Weights(1, 0, 0, 0, OutlierCombineMode::kLinear)},
      {"reciprocity", Weights(0, 0, 1, 0, OutlierCombineMode::kLinear)},
      {"statistical", Weights(0, 0, 0, 1, OutlierCombineMode::kLinear)},
  }};
  std::vector<std::vector<std::uint8_t>> masks;
  for (const auto& [name, combo] : criteria) {
    OutlierOptions o = options;
    o.combination = combo;
    o.percent = 7.0;
    const std::vector<float> combined = CombineScores(scores, combo);
    const std::vector<PointId> ids = SelectOutliers(scores, combined, o);
    std::vector<std::uint8_t> removed(n, 0);
    for (std::size_t i = 0; i < n; ++i)
      removed[i] = std::binary_search(ids.begin(), ids.end(), scores.ids[i]);
    masks.push_back(removed);
  }
  for (std::size_t c = 0; c < criteria.size(); ++c) {
    const auto [counts, total] = share(masks[c]);
    std::size_t overlap = 0;
    for (std::size_t i = 0; i < n; ++i) overlap += masks[c][i] && masks[3][i];
    absl::PrintF("| %s | %d | %s | %s | %s | %s | %s |\n", criteria[c].first, total,
                 pct(counts[0], total).c_str(), pct(counts[1], total).c_str(),
                 pct(counts[2], total).c_str(), pct(counts[3], total).c_str(),
                 pct(overlap, total).c_str());
    write_panel(criteria[c].first, masks[c]);
  }
  std::vector<std::uint8_t> zeros(n, 0);
  write_panel("raw", zeros);
  return 0;
}

// ---------------------------------------------------------------------------------------------
// The evaluation family (tests/bench/eval_family.h): ours at defaults against each peer at the
// best setting of its grid, per member.

// A member as a labelled set: uniform outliers are scattered ones, clustered and hovering clumps
// clustered ones, sparse surface regions are surface (to be kept).
LabelledSet FromFamily(FamilyCloud cloud) {
  LabelledSet set;
  set.name = absl::StrCat("member ", cloud.member.index);
  set.description = absl::StrCat(cloud.member.Describe(), "; ", cloud.detail);
  set.label.resize(cloud.labels.size());
  for (std::size_t i = 0; i < cloud.labels.size(); ++i) {
    const std::uint8_t l = cloud.labels[i];
    set.label[i] = l == kFamilyUniformOutlier ? kLabelScatteredOutlier
                   : (l == kFamilyClusteredOutlier || l == kFamilyHoveringOutlier)
                       ? kLabelClusteredOutlier
                       : 0;
  }
  set.points = std::move(cloud.points);
  return set;
}

struct MemberOutcome {
  FamilyMember member;
  double ours_f1 = 0.0, ours_ms = 0.0, ours_removed_share = 0.0;
  double ours_best_cut_f1 = 0.0, ours_auc = 0.0;  // the same scores at their best cut
  std::map<std::string, double> stats;
  std::vector<Row> peers;  // each peer at its best setting
  double best_peer_error = std::nan("");
  std::string best_peer;
  double ratio = std::nan("");  // our error over the best peer's
};

// EvaluatePeers, through --peer-cache when given (one JSON file per member).
std::vector<Row> CachedPeers(const LabelledSet& set, const FamilyMember& member, const Args& args) {
  const std::string path =
      args.peer_cache.empty()
          ? ""
          : absl::StrCat(args.peer_cache, "/", member.family_seed, "-", member.index, ".json");
  if (!path.empty() && std::filesystem::exists(path)) {
    std::ifstream in(path);
    std::vector<Row> rows;
    for (const auto& j : nlohmann::json::parse(in)) {
      Row r{j["method"], j["setting"], Metrics{}, Kind::kPeer};
      r.metrics.f1 = j["f1"];
      r.metrics.precision = j["precision"];
      r.metrics.recall = j["recall"];
      r.ms = j["ms"];
      rows.push_back(r);
    }
    return rows;
  }
  std::vector<Row> rows = EvaluatePeers(set, args);
  if (!path.empty()) {
    std::filesystem::create_directories(args.peer_cache);
    nlohmann::json out = nlohmann::json::array();
    for (const Row& r : rows) {
      out.push_back({{"method", r.method},
                     {"setting", r.setting},
                     {"f1", r.metrics.f1},
                     {"precision", r.metrics.precision},
                     {"recall", r.metrics.recall},
                     {"ms", r.ms}});
    }
    std::ofstream(path) << out.dump() << "\n";
  }
  return rows;
}

int RunFamily(const Args& args) {
  const std::uint64_t family = args.family_seed.value_or(FreshReportingSeed());
  const bool tuning = IsTuningSeed(family);
  if (!args.ours.empty() && !tuning) Die("--ours is for the tuning range (family seeds < 1000)");
  FamilyOptions fo;
  absl::PrintF("## Outlier removal on the evaluation family (family seed %d, %s range)\n\n", family,
               tuning ? "tuning" : "reporting");
  absl::PrintF(
      "`outlier_eval family --family-seed %d --members %d --first %d`. Machine: %u hardware "
      "threads (ours: threads = 0). %s. Members of %d-%d surface points (tests/bench/"
      "eval_family.h); ours with no parameters (a yes/no removal), each peer at the best F1 of "
      "its grid per member (PCL SOR mean_k x stddev_mul, PCL ROR radius x min_neighbors, Open3D "
      "SOR nb_neighbors x std_ratio). Ratio = our error (1 - F1) / the best peer's; time = ours "
      "at defaults and the best peer at its best setting, wall clock.\n\n",
      family, args.members, args.first, std::thread::hardware_concurrency(),
      HavePcl() ? PclVersion().c_str() : "PCL not found: PCL rows skipped", fo.min_points,
      fo.max_points);
  absl::PrintF(
      "| member | shape | noise | density | outliers %% | ours F1 | at best cut (AUC) | k, l "
      "(roughness) | "
      "best peer | its F1 | ratio | ours ms | peer ms |\n| --- | --- | --- | --- | --- | --- | "
      "--- | --- | --- | --- | --- | --- | --- |\n");
  std::vector<MemberOutcome> outcomes;
  for (int i = args.first; i < args.first + args.members; ++i) {
    MemberOutcome m;
    m.member = DrawFamilyMember(family, i, fo);
    if (!args.shapes.empty() &&
        args.shapes.count(std::string(FamilyShapeName(m.member.shape))) == 0)
      continue;
    LabelledSet set = FromFamily(Check(MakeFamilyCloud(m.member), m.member.Describe()));
    const DefaultRun ours = RunDefaults(set, args.ours);
    m.ours_f1 = ours.metrics.f1;
    m.ours_ms = ours.ms;
    m.ours_removed_share = ours.removed_share;
    m.stats = ours.stats;
    {
      // The same scores at their best cut: what the cut chosen from the data costs.
      HashGrid grid(EstimateCellSize(set.points));
      grid.Build(set.points);
      Selection selection;
      const PointView view{set.points, grid, selection};
      const std::vector<Slot> slots = AllSlots(set.points);
      const OutlierOptions o = Check(ParseOutlierOptions(args.ours), "--ours");
      const OutlierScores scores = Check(ClassifyOutliers(view, slots, o), "ClassifyOutliers");
      std::vector<std::uint8_t> label(scores.size());
      for (std::size_t j = 0; j < scores.size(); ++j) label[j] = set.label[scores.slots[j]];
      const Metrics at_best = ScoreAtBestCut(CombineScores(scores, o.combination), label);
      if (!g_dump_dir.empty()) {
        WriteScoreDump(absl::StrCat(family, "-", i), scores, label, set.points);
        std::ofstream(std::filesystem::path(g_dump_dir) / absl::StrCat(family, "-", i, ".json"))
            << nlohmann::json(ours.stats).dump() << "\n";
      }
      m.ours_best_cut_f1 = at_best.f1;
      m.ours_auc = at_best.auc;
    }
    if (args.peers) m.peers = CachedPeers(set, m.member, args);
    const Row* best = nullptr;
    for (const Row& r : m.peers) {
      if (best == nullptr || r.metrics.f1 > best->metrics.f1) best = &r;
    }
    if (best != nullptr) {
      m.best_peer_error = 1.0 - best->metrics.f1;
      m.best_peer = absl::StrCat(best->method, " (", best->setting, ")");
      m.ratio = (1.0 - m.ours_f1) / std::max(m.best_peer_error, 1e-9);
    }
    const double share =
        m.member.uniform_outliers + m.member.clustered_outliers + m.member.hovering_outliers;
    auto stat = [&](const char* key) {
      return m.stats.count(key) ? m.stats.at(key) : std::nan("");
    };
    absl::PrintF(
        "| %d | %s | %.2f | %.1f | %.1f | %s | %s (%s) | %g, %g (%.2f) | %s | %s | %s | %.0f | %s "
        "|\n",
        i, std::string(FamilyShapeName(m.member.shape)).c_str(), m.member.noise,
        m.member.density_ratio, 100.0 * share, Num(m.ours_f1).c_str(),
        Num(m.ours_best_cut_f1).c_str(), Num(m.ours_auc).c_str(), stat("k"), stat("skip"),
        stat("roughness"), best != nullptr ? best->method.c_str() : "–",
        best != nullptr ? Num(best->metrics.f1).c_str() : "–", Num(m.ratio, 2).c_str(), m.ours_ms,
        best != nullptr ? Num(best->ms, 0).c_str() : "–");
    std::fflush(stdout);
    outcomes.push_back(std::move(m));
  }
  std::vector<double> ratios;
  int half = 0, losses = 0;
  std::string lost;
  for (const MemberOutcome& m : outcomes) {
    if (std::isnan(m.ratio)) continue;
    ratios.push_back(m.ratio);
    half += m.ratio <= 0.5;
    if (m.ratio > 1.0) {
      ++losses;
      absl::StrAppend(&lost, lost.empty() ? "" : "; ", "member ", m.member.index, " (",
                      m.member.Describe(), ": ours F1 ", Num(m.ours_f1), ", ", m.best_peer, " ",
                      Num(1.0 - m.best_peer_error), ")");
    }
  }
  std::sort(ratios.begin(), ratios.end());
  const double median =
      ratios.empty()
          ? std::nan("")
          : (ratios.size() % 2 ? ratios[ratios.size() / 2]
                               : 0.5 * (ratios[ratios.size() / 2 - 1] + ratios[ratios.size() / 2]));
  absl::PrintF(
      "\n| members | median ratio | worst ratio | ratio <= 0.5 (target >= 90 %%) | ours loses "
      "(ratio > 1, target 0) |\n| --- | --- | --- | --- | --- |\n| %zu | %s | %s | %d (%.0f %%) | "
      "%d |\n",
      ratios.size(), Num(median, 2).c_str(), ratios.empty() ? "–" : Num(ratios.back(), 2).c_str(),
      half, ratios.empty() ? 0.0 : 100.0 * half / static_cast<double>(ratios.size()), losses);
  if (!lost.empty()) absl::PrintF("\nMembers where ours loses: %s.\n", lost.c_str());
  return 0;
}

Args ParseArgs(int argc, char** argv) {
  Args a;
  if (argc < 2)
    Die("usage: outlier_eval synthetic|real FILE GROUND|speed|fig15 FILE OUTDIR [options]");
  a.mode = argv[1];
  for (int i = 2; i < argc; ++i) {
    const std::string s = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) Die("missing value after " + s);
      return argv[++i];
    };
    if (s == "--points") {
      a.points = std::stoul(value());
    } else if (s == "--work") {
      a.work = value();
    } else if (s == "--python") {
      a.python = value();
    } else if (s == "--open3d-script") {
      a.open3d_script = value();
    } else if (s == "--no-open3d") {
      a.open3d = false;
    } else if (s == "--sets") {
      const std::vector<std::string> names = absl::StrSplit(value(), ',');
      a.sets.insert(names.begin(), names.end());
    } else if (s == "--dump") {
      a.dump = value();
    } else if (s == "--camera-frame") {
      a.camera_frame = true;
    } else if (s == "--repeats") {
      a.repeats = std::stoi(value());
    } else if (s == "--family-seed") {
      a.family_seed = std::stoull(value());
    } else if (s == "--members") {
      a.members = std::stoi(value());
    } else if (s == "--ours") {
      const std::string list = value();
      for (const std::string& kv : std::vector<std::string>(absl::StrSplit(list, ','))) {
        const std::vector<std::string> p = absl::StrSplit(kv, absl::MaxSplits('=', 1));
        if (p.size() != 2) Die(absl::StrCat("--ours: expected key=value, got ", kv));
        a.ours[p[0]] = p[1];
      }
    } else if (s == "--peer-cache") {
      a.peer_cache = value();
    } else if (s == "--first") {
      a.first = std::stoi(value());
    } else if (s == "--no-peers") {
      a.peers = false;
    } else if (s == "--shapes") {
      const std::vector<std::string> names = absl::StrSplit(value(), ',');
      a.shapes.insert(names.begin(), names.end());
    } else if (s.rfind("--", 0) == 0) {
      Die("unknown option " + s);
    } else {
      a.positional.push_back(s);
    }
  }
  if (a.work.empty()) {
    a.work = (std::filesystem::temp_directory_path() / "scanclean-outlier-eval").string();
  }
  std::filesystem::create_directories(a.work);
  if (!a.dump.empty()) {
    std::filesystem::create_directories(a.dump);
    g_dump_dir = a.dump;
  }
  if (a.open3d && !std::filesystem::exists(a.open3d_script)) {
    std::fprintf(stderr, "outlier_eval: %s not found: Open3D rows skipped\n",
                 a.open3d_script.c_str());
    a.open3d = false;
  }
  return a;
}

}  // namespace
}  // namespace scanclean::bench

int main(int argc, char** argv) {
  using namespace scanclean::bench;
  scanclean::KeepFreedMemory();  // as the server and the command line, for ours and the peers
  const Args args = ParseArgs(argc, argv);
  const std::set<std::string> modes = {"synthetic", "real", "speed", "fig15", "clean", "family"};
  if (modes.count(args.mode) == 0) Die("unknown mode " + args.mode);
  StopIfDryRun("outlier_eval", "mode " + args.mode);
  if (args.mode == "synthetic") return RunSynthetic(args);
  if (args.mode == "real") return RunReal(args);
  if (args.mode == "speed") return RunSpeed(args);
  if (args.mode == "fig15") return RunFig15(args);
  if (args.mode == "clean") return RunClean(args);
  if (args.mode == "family") return RunFamily(args);
  Die("unknown mode " + args.mode);
}
