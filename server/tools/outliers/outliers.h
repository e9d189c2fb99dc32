// Outlier removal (paper §5.3): per-point outlier criteria, their combination (eq. 6) and the
// removal of the highest-scoring points of a scope.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_OUTLIERS_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_OUTLIERS_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/core/scores.h"  // QuantizeScores, DequantizeScore: the wire's score format
#include "server/core/types.h"
#include "server/tools/scope.h"

namespace scanclean {

// How the criteria are merged into one score.
enum class OutlierCombineMode {
  // Paper eq. 6: chi = sum_i (w_i / sum_j w_j) chi_i.
  kLinear,
  // chi = max_i (w_i / max_j w_j) chi_i: a point is as suspicious as its most suspicious
  // weighted criterion (equal weights: the plain maximum of the active criteria).
  kMax,
};

// "linear" or "max"; false when unknown (the `mode` option reads the same table).
bool ParseOutlierCombineMode(std::string_view name, OutlierCombineMode* mode);
std::string_view OutlierCombineModeName(OutlierCombineMode mode);

// How the plane fit (eq. 3) measures p's distance d and the noise scale it compares d with.
enum class OutlierPlaneScale {
  // Paper eq. 3: d = dist(p, H) against dbar, the mean distance of N_p to H.
  kLocal,
  // eq. 3's d against sqrt(dbar * dbar_N), dbar_N the median of dbar over p and its
  // neighbours: the same ratio with a noise estimate pooled over the neighbourhood.
  kNeighbourhood,
  // The neighbourhood's consensus: d = the median over q in {p} u N_p of dist(p, H_q), H_q the
  // plane of q's own neighbourhood refined by Tukey's biweight, against the median over the
  // same q of q's robust noise (the median distance of N_q to H_q, scaled to a mean absolute
  // deviation). Neither a cluster mate nor an outlier among the neighbours tilts H_q or moves
  // the medians (docs/tools/outliers.md).
  kConsensus,
};

// "local", "neighbourhood" or "consensus"; false when unknown (the `plane_scale` option reads
// the same table).
bool ParseOutlierPlaneScale(std::string_view name, OutlierPlaneScale* scale);
std::string_view OutlierPlaneScaleName(OutlierPlaneScale scale);

// Weights of the four criteria (dimensionless, finite, >= 0, not all zero) and the mode.
// Only the ratios matter: they are normalised to sum 1 (linear) or to a largest weight of 1
// (max). A zero weight switches a criterion off. The default damps reciprocity, which fires
// at thin features and borders, slightly, so that in max mode a point there needs a little
// more evidence (docs/tools/outliers.md).
struct OutlierCombination {
  double w_plane = 1.0;        // plane fit, eq. 2-3
  double w_miniball = 1.0;     // miniball, eq. 4
  double w_reciprocity = 0.9;  // kNN reciprocity, eq. 5
  double w_statistical = 1.0;  // robust mean-kNN-distance statistic (not in the paper)
  OutlierCombineMode mode = OutlierCombineMode::kMax;
};

// The weights and mode declared once (w_plane, w_miniball, w_reciprocity, w_statistical,
// mode), with the rule that not every weight is 0.
const OptionList<OutlierCombination>& OutlierCombinationList();

// InvalidArgument naming the weight when one is negative or not finite, or when all are 0.
absl::Status Validate(const OutlierCombination& combination);

struct OutlierOptions {
  // Neighbours per point (points), in [kMinK, kMaxK]. Unset (auto): 16, or 32 on rough scans
  // (the probes' noise; OutlierScales).
  std::optional<int> k;
  // Cluster skip l of §5.3.4 (points): the l nearest neighbours are passed over, so N_p holds
  // the (l+1)-th to (l+k)-th nearest; in [0, kMaxSkip]. Unset (auto): chosen from the data
  // (the sizes of the tight groups the scope holds; OutlierScales).
  std::optional<int> skip;
  // Distance and noise scale of the plane fit; kLocal is the paper's eq. 3.
  OutlierPlaneScale plane_scale = OutlierPlaneScale::kConsensus;
  OutlierCombination combination;
  // Remove points whose combined score exceeds this value, in [0, 1]. Exclusive with
  // `percent`; when neither is set, kDefaultThreshold applies to the calibrated criteria
  // (OutlierCalibration): the cut is chosen from the scan's score distributions.
  std::optional<double> threshold;
  // Remove exactly round(percent / 100 * n) of the n scope points, the highest scores first,
  // in [0, 100].
  std::optional<double> percent;
  // Worker threads; 0 uses every core.
  int threads = 0;

  static constexpr int kPaperK = 16;  // the paper's k (§5.3)
  static constexpr int kMinK = 3;
  static constexpr int kMaxK = 256;
  static constexpr int kMaxSkip = 256;
  static constexpr double kDefaultThreshold = 0.85;
};

// The options of `outliers`, declared once: k, skip, plane_scale, the combination's weights and
// mode, threshold (auto: kDefaultThreshold unless percent is given), percent (off unless
// given), threads; with the rule that threshold and percent exclude each other.
const OptionList<OutlierOptions>& OutlierOptionList();

// InvalidArgument naming the field and its bound (including the combination's weights, and
// threshold together with percent).
absl::Status Validate(const OutlierOptions& options);

// The options from key=value parameters (no scope keys), checked as an `outliers` request is
// (unknown keys, ranges, the rules; messages name "outliers"). For callers that classify
// without removing (previews).
absl::StatusOr<OutlierOptions> ParseOutlierOptions(const OptionValues& params);
// What a classification chose from the data and measured on the way (docs/tools/outliers.md,
// "Scales and cut from the data"); reported in the tool's stats.
struct OutlierScales {
  int k = 0;
  int skip = 0;
  bool k_from_data = false;     // k was unset: chosen from the probes' roughness
  bool skip_from_data = false;  // skip was unset: chosen from the probes' groups
  std::size_t probes = 0;       // scope points whose distance profiles were read
  int group_mates = 0;          // the probes' tight groups (mates of a point) the skip covers
  double spacing = 0.0;         // median distance of a probe to its nearest point (scan units)
  // Median RMS distance of a probe's 16 nearest to their plane, over `spacing` (0 when the
  // probes were not read: k and skip both given).
  double roughness = 0.0;
  // The farthest point of a probe's profile (scan units; +inf when a profile is short): an
  // edit farther from every probe cannot change the skip. Part of OutlierScores::reach.
  float profile_reach = 0.0f;
  // The plane fit's noise (consensus scale): the median of the scope rows' robust noise
  // (scan units), and the floor the noise scale was held at (0 unless a tenth of the scope's
  // rows are exactly planar, as on a depth-quantised scan).
  double noise = 0.0;
  double noise_floor = 0.0;
};

// How each criterion's scores are weighted before the combination, from the shape of its
// distribution over the scope (docs/tools/outliers.md, "The cut"): 1 where the distribution
// looks like that of an ideal noisy surface (the fixed cut is calibrated there), less where it
// is wider, so that the criterion alone removes at most a small share of the scope, 0 for
// reciprocity then. Index 0 plane fit, 1 miniball, 2 reciprocity, 3 statistical.
struct OutlierCalibration {
  std::array<float, 4> factor = {1.0f, 1.0f, 1.0f, 1.0f};
  // The widest ratio of the scope's quartiles and 90th percentile of chi / (1 - chi) to an
  // ideal surface's (1 = no wider); 0 when the scope was too small to judge.
  std::array<float, 4> body = {0.0f, 0.0f, 0.0f, 0.0f};
};

// Raw criteria of the scope points, one entry per live scope slot in ascending slot order.
// Each criterion is in [0, 1] (1 = most likely an outlier) and never NaN. Kept by the session
// so that moving a weight or threshold recombines them without any neighbour search.
struct OutlierScores {
  std::vector<Slot> slots;
  std::vector<PointId> ids;
  std::vector<float> plane;        // chi_pl, eq. 3 (distance and noise scale per plane_scale)
  std::vector<float> miniball;     // chi_mb, eq. 4
  std::vector<float> reciprocity;  // chi_bi, eq. 5
  std::vector<float> statistical;  // chi_st (docs/tools/outliers.md)
  int k = 0;                       // the neighbourhood the scores were computed with
  int skip = 0;                    // (the skip chosen when it was unset)
  OutlierPlaneScale plane_scale = OutlierPlaneScale::kConsensus;
  // Reach of the neighbourhoods (scan units): the largest distance from a scored point to a
  // member of its N_p, plus the largest such distance of the points outside the scope whose
  // rows the reciprocity criterion read. Adding, removing or moving a point farther than this
  // from every scored point (and outside the scope) changes no score. +inf when a row is
  // shorter than k (fewer than l + k + 1 points: any new point joins every neighbourhood).
  // With the skip chosen from the data, at least the probes' OutlierScales::profile_reach.
  float reach = 0.0f;
  // Whether the rows came from the points near a small scope (a brush among many more points)
  // instead of a search over the whole set: the same scores either way; for tests and
  // measurements of that path.
  bool near_scope = false;
  OutlierScales scales;
  OutlierCalibration calibration;

  std::size_t size() const { return slots.size(); }
  bool empty() const { return slots.empty(); }
};

// Computes the four criteria for every live point of `scope_slots` (repeats and dead slots
// are ignored) from one kNN graph: N_p are the (l+1)-th to (l+k)-th nearest live points of p,
// p itself excluded, drawn from the whole set (not only the scope). Paper §5.3.1-5.3.3 with
// these definitions (details, degenerate cases and the deviations in docs/tools/outliers.md):
//   plane fit     chi_pl = d / (d + dbar), d = dist(p, H), dbar = mean dist of N_p to H, H the
//                 least-squares plane of N_p (plane_scale = kLocal); with kNeighbourhood,
//                 dbar is replaced by sqrt(dbar * median of dbar over p and N_p); with
//                 kConsensus (the default), d is the median over q in {p} u N_p of
//                 dist(p, H_q) and dbar the median of q's robust noise, H_q a biweight-
//                 refined plane of N_q;
//   miniball      chi_mb = d / (d + 2 r / sqrt(|N_p|)), d = |p - c|, (c, r) the exact smallest
//                 sphere enclosing N_p;
//   reciprocity   chi_bi = |{q in N_p : p not in N_q}| / |N_p|;
//   statistical   chi_st = s / (1 + s), s = max(0, (log m_p - median) / (sqrt(2/pi) sigma)),
//                 m_p the mean distance to N_p, median and sigma = 1.4826 MAD of log m over the
//                 scope.
// 0/0 is 0 (p lies where its degenerate neighbourhood is); a point without neighbours scores
// 0; a point with a non-finite position scores 1 on every criterion.
//
// With skip unset the skip comes from the distance profiles of a sample of the scope
// (the sizes of the tight groups it holds); the consensus scale's noise scale has a floor on
// quantised scans; and the criteria are calibrated against an ideal noisy surface from their
// distributions over the scope (`scales`, `calibration`; docs/tools/outliers.md). So the
// scores of a point depend on the scope it was classified in, as the statistical criterion's
// always did.
//
// Parallel over points (TBB, `options.threads`); the result does not depend on the thread
// count. Only options.k, skip, plane_scale and threads are used (weights and the cut are not,
// so the scores can be cached across slider moves). Cancellation, polled between blocks of points,
// yields absl::CancelledError. Never modifies anything.
absl::StatusOr<OutlierScores> ClassifyOutliers(const PointView& view,
                                               std::span<const Slot> scope_slots,
                                               const OutlierOptions& options,
                                               const Interrupter* interrupter = nullptr);

// The combined score per entry of `scores` (eq. 6 or the max mode) of the calibrated criteria:
// each weight is multiplied by scores.calibration.factor. `combination` must pass Validate
// (otherwise every score is 0). No neighbour search: a tight loop over the columns, a few
// milliseconds per million points.
std::vector<float> CombineScores(const OutlierScores& scores,
                                 const OutlierCombination& combination);

// The ids to remove given `combined` (aligned with `scores`) and the cut of `options`:
//   percent  exactly round(percent / 100 * n) points (n = scores.size(), halves away from
//            zero), ranked by higher score first, then lower id;
//   threshold (or neither: kDefaultThreshold) every point with combined > threshold.
// Ids are returned in ascending order. `options` must pass Validate.
std::vector<PointId> SelectOutliers(const OutlierScores& scores, std::span<const float> combined,
                                    const OutlierOptions& options);

// ClassifyOutliers + CombineScores + SelectOutliers: an Edit removing the selected scope
// points and nothing else. Paper §5.3.4. Invalid options yield InvalidArgument and
// cancellation CancelledError, both without an Edit.
absl::StatusOr<Edit> RemoveOutliers(const PointView& view, std::span<const Slot> scope_slots,
                                    const OutlierOptions& options,
                                    const Interrupter* interrupter = nullptr);

// Outlier criteria kept beyond one request (the session keeps them per client): the `outliers`
// tool takes its scores from here when its caller offers a cache (paper §5.3.4: the removal the
// user settled on after a preview needs no new neighbour search).
class OutlierScoreCache {
 public:
  virtual ~OutlierScoreCache() = default;
  // The criteria of `scope` over `view` for options.k, skip and plane_scale: kept ones when
  // they are valid for the current state (`*cached` = true), else a new ClassifyOutliers,
  // then kept. Errors as ClassifyOutliers.
  virtual absl::StatusOr<std::shared_ptr<const OutlierScores>> Classify(
      const PointView& view, const ToolScope& scope, const OutlierOptions& options,
      const Interrupter* interrupter, bool* cached) = 0;
};

class ToolDefinition;
// The registry entry of `outliers`: RemoveOutliers, or with the caller's OutlierScoreCache its
// scores + CombineScores + SelectOutliers (the same removal).
const ToolDefinition& OutliersTool();
// What the classification chose and the cut of `options` as tool counters (Edit::stats and
// the preview's stats; names in docs/tools/outliers.md): k, k_auto, roughness, skip, skip_auto,
// skip_probes,
// skip_group_mates, spacing, noise, noise_floor, calibration_<criterion>, body_<criterion>,
// cut (the threshold, or -1 for percent), cut_auto (1 when neither threshold nor percent was
// given), cut_percent (when given).
std::map<std::string, double> OutlierStats(const OutlierScores& scores,
                                           const OutlierOptions& options);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_OUTLIERS_H_
