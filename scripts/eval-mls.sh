#!/usr/bin/env bash
# MLS tools evaluation (tests/bench/mls_eval.cc, paper §4.2-4.3, §5.4-5.6): builds the program
# in Release with the peer libraries (PCL's MovingLeastSquares, CGAL's jet smoothing), runs it
# on the generated surfaces with known geometry and writes the markdown tables to
# out/eval/mls.md (the figures in docs/benchmarks.md come from this script).
#
# Usage: bash scripts/eval-mls.sh [--quick] [mls_eval flags...]
#   --quick   10k-point clouds and a 200k-point scale test (a smoke run of a minute or two)
#   other flags go to mls_eval unchanged (--points N, --big N, --neighbours N, --threads T,
#   --sections smooth,scale,relax,spray, --params TOOL "k=v ...")
# Environment: BUILD_DIR (default build-release); SCANCLEAN_DRY_RUN=1 prints the steps and
# stops before installing or building anything.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SCANCLEAN_DRY_RUN:-0}" = 1 ]; then
  echo "eval-mls: would install PCL and CGAL when missing, build ${BUILD_DIR:-build-release}" \
       "(Release) and run mls_eval $* into out/eval/mls.md"
  exit 0
fi

# The peers are not build dependencies (CI stays light): installed here when missing.
install_peers() {
  local packages=(libpcl-dev libcgal-dev)
  local missing=()
  for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  echo "eval-mls: installing ${missing[*]}" >&2
  local sudo_cmd=()
  if [ "$(id -u)" != 0 ]; then sudo_cmd=(sudo); fi
  export DEBIAN_FRONTEND=noninteractive
  "${sudo_cmd[@]}" apt-get update -qq
  "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

bash scripts/bootstrap.sh
install_peers
build=${BUILD_DIR:-build-release}
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DSCANCLEAN_BUILD_BENCH=ON >/dev/null
cmake --build "$build" --target mls_eval -j"$(nproc)"

mkdir -p out/eval
report=out/eval/mls.md
{
  echo "# MLS tools evaluation"
  echo
  echo "\`bash scripts/eval-mls.sh $*\` on $(nproc) cores ($(uname -m)," \
       "$(awk '/MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo)), $(date -u +%Y-%m-%d)."
  echo
  "$build/tests/bench/mls_eval" "$@"
} > "$report.tmp"
mv "$report.tmp" "$report"
echo "eval-mls: wrote $report" >&2
