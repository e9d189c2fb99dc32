#!/usr/bin/env bash
# Builds the benchmarks in Release mode and runs them, writing JSON results to out/bench/.
# The figures in docs/benchmarks.md come from this script on a 2-core machine.
# Usage: bash scripts/bench.sh [benchmark-name-filter-regex]
# SCANCLEAN_DRY_RUN=1 prints the steps and stops before installing or building anything.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SCANCLEAN_DRY_RUN:-0}" = 1 ]; then
  echo "bench: would build build-release/ (Release, benchmarks on) and run the benchmarks" \
       "matching '${1:-.}' into out/bench/"
  exit 0
fi
bash scripts/bootstrap.sh
# The outlier evaluation's peers (PCL, Open3D): not build dependencies, installed when missing.
bash scripts/eval-outliers.sh --install-peers
filter=${1:-.}
cmake -S . -B build-release -G Ninja -DCMAKE_BUILD_TYPE=Release -DSCANCLEAN_BUILD_BENCH=ON >/dev/null
targets=()
for t in spatial_bench io_bench session_bench service_bench; do
  if ninja -C build-release -t targets all 2>/dev/null | grep -q "^$t:"; then targets+=("$t"); fi
done
cmake --build build-release --target "${targets[@]}" -j"$(nproc)"
# outlier_eval (PCL and Open3D side by side) is a separate program: scripts/eval-outliers.sh.
cmake --build build-release --target outlier_eval -j"$(nproc)"
# mls_eval (PCL MLS and CGAL jet smoothing side by side) runs from scripts/eval-mls.sh.
cmake --build build-release --target mls_eval -j"$(nproc)"
mkdir -p out/bench
for t in "${targets[@]}"; do
  exe=$(find build-release/tests/bench -maxdepth 1 -type f -name "$t" | head -1)
  echo "== $t"
  if [ "$t" = service_bench ]; then
    # A plain program (real server, real sockets) printing its own table.
    "$exe" | tee "out/bench/$t.txt"
  else
    "$exe" --benchmark_filter="$filter" --benchmark_out="out/bench/$t.json" \
           --benchmark_out_format=json --benchmark_counters_tabular=true
  fi
done
