#!/usr/bin/env bash
# Stroke latency of scanclean-viewer (tests/bench/viewer_latency.py): a viewer erases along a
# stroke across the bunny's front scan one request at a time, and each request is timed to its
# own screen and to a second viewer's, both headless under Xvfb (Mesa's llvmpipe), at each
# size given. The figures in docs/benchmarks.md#viewer come from this script.
#
# Usage: bash scripts/bench-viewer.sh [WxH ...]   (default: 640x360 1280x720)
# Environment: BUILD_DIR (default build, built when its binaries are missing), STEPS (requests
# per run, default 100), SCANCLEAN_SHARED_DIR (default ../shared), PYTHON (default
# /usr/bin/python3). SCANCLEAN_DRY_RUN=1 prints the steps and stops before building or running.
set -euo pipefail
cd "$(dirname "$0")/.."
sizes=("$@")
if [ ${#sizes[@]} = 0 ]; then sizes=(640x360 1280x720); fi
build=${BUILD_DIR:-build}
shared=${SCANCLEAN_SHARED_DIR:-../shared}
python=${PYTHON:-/usr/bin/python3}
steps=${STEPS:-100}
if [ "${SCANCLEAN_DRY_RUN:-0}" = 1 ]; then
  echo "bench-viewer: would build scanclean-viewer, scanclean-server and scanclean in $build/" \
       "and time $steps erase requests on $shared/data/scans/bun000.ply at ${sizes[*]}"
  exit 0
fi
for t in client/viewer/scanclean-viewer server/scanclean-server client/cli/scanclean; do
  if [ ! -x "$build/$t" ]; then
    cmake --build "$build" --target scanclean-viewer scanclean-server scanclean
    break
  fi
done
echo "load: $(cut -d' ' -f1-3 /proc/loadavg)"
for size in "${sizes[@]}"; do
  echo "== $size"
  "$python" tests/bench/viewer_latency.py --viewer "$build/client/viewer/scanclean-viewer" \
    --server "$build/server/scanclean-server" --scanclean "$build/client/cli/scanclean" \
    --scan "$shared/data/scans/bun000.ply" --steps "$steps" --size "$size"
done
