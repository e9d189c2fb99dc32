#!/usr/bin/env bash
# The spray can's holes of `mls_eval --sections spray` over several seeds of the candidate
# stream, summarised: coverage by new points (mean, lowest, runs below 95 %), share of the
# added points outside the hole (mean, highest, runs at 2 % or more), the closest pair of new
# points and CPU per request.
# Usage: bash scripts/spray-seeds.sh [FIRST LAST] (default seeds 1..8)
# Environment: BUILD_DIR (default build-release, with mls_eval built), POINTS (default 20000),
# PARAMS (more spray parameters, e.g. "count=256").
set -euo pipefail
cd "$(dirname "$0")/.."
first=${1:-1}
last=${2:-8}
exe="${BUILD_DIR:-build-release}/tests/bench/mls_eval"
[ -x "$exe" ] || { echo "spray-seeds: $exe not built (bash scripts/eval-mls.sh builds it)" >&2; exit 1; }
for seed in $(seq "$first" "$last"); do
  "$exe" --points "${POINTS:-20000}" --sections spray --spray-repeat 1 --threads 2 \
    --params spray "seed=$seed ${PARAMS:-}" 2>/dev/null | grep '^| [a-z]* [0-9]'
done | python3 -c '
import sys
cov, out, pair, cpu = [], [], [], []
for line in sys.stdin:
    c = [x.strip() for x in line.strip().strip("|").split("|")]
    cov.append(float(c[4])); out.append(float(c[6].rstrip(" %"))); cpu.append(float(c[11]))
    if c[7] != "\u2013": pair.append(float(c[7]))
if not cov:
    sys.exit("spray-seeds: no hole rows in the output of mls_eval")
print("%d hole runs: coverage by new points mean %.3f, lowest %.2f, %d below 0.95; "
      "outside mean %.2f %%, highest %.1f %%, %d at 2 %% or more; closest pair of new points "
      "%.2f spacings, %d holes with a pair closer than 0.25; CPU per request mean %.1f ms, "
      "highest %.1f ms" % (len(cov), sum(cov) / len(cov), min(cov), sum(x < 0.95 for x in cov),
                            sum(out) / len(out), max(out), sum(x >= 2 for x in out),
                            min(pair) if pair else float("nan"), sum(x < 0.25 for x in pair),
                            sum(cpu) / len(cpu), max(cpu)))
'
