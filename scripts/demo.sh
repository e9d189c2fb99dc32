#!/usr/bin/env bash
# The scanclean demo: builds the command line, makes a synthetic scan with known junk, cleans
# it in a session and renders a before/after picture.
#
#   bash scripts/demo.sh            # results in out/: demo-cleaned.ply, demo-before-after.png
#
# Every step prints its JSON line. Exits non-zero when any step fails.
# SCANCLEAN_DRY_RUN=1 prints the steps and stops before installing or building anything.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
build="${SCANCLEAN_BUILD_DIR:-$repo/build}"
if [ "${SCANCLEAN_DRY_RUN:-0}" = 1 ]; then
  echo "demo: would install missing packages (scripts/bootstrap.sh), build $build/client/cli/scanclean," \
       "then generate, import, erase, outliers, normals, radii, export and render into out/"
  exit 0
fi

bash scripts/bootstrap.sh

if [ ! -f "$build/CMakeCache.txt" ]; then
  cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
cmake --build "$build" --target scanclean -- -j"$(nproc)" >/dev/null
scanclean="$build/client/cli/scanclean"

mkdir -p out
work="$(mktemp -d "$repo/out/demo.XXXXXX")"
export SCANCLEAN_DATA_DIR="$work/data"
run() {
  echo "+ scanclean $*" >&2
  "$scanclean" --json "$@"
}

# 1. A sphere on a ground plate, with depth noise, scattered outliers, a few floating clusters
#    and a clump of junk from a scanner fixture. The generator reports the box the junk is in.
generated="$(run generate "$work/demo.ply" --preset demo --seed 1)"
echo "$generated"
junk_brush="$(printf '%s' "$generated" | python3 -c 'import json, sys; print(json.load(sys.stdin)["junk_brush"])')"

# 2. Import it into a session.
imported="$(run import "$work/demo.ply" --name demo)"
echo "$imported"

# 3. Erase the junk with a box brush placed over it.
run erase demo --brush "$junk_brush"

# 4. Outlier removal (paper 5.3): plane fit and the spacing statistic over k = 16 neighbours,
#    looking past clusters of up to 24 points (the skip l); scores above 0.9 go. Reciprocity
#    and the miniball (on by default) are switched off here: the plate's open border is long,
#    and reciprocity flags border points (docs/tools/outliers.md, Fig. 15).
run outliers demo k=16 skip=24 w_plane=1 w_statistical=1 w_miniball=0 w_reciprocity=0 threshold=0.9

# 5. Normals (oriented away from the sphere's centre region above the plate) and splat radii.
run normals demo k=16 viewpoint=0,0,6
run radii demo k=8

# 6. Export the cleaned scan and render before/after.
run export demo out/demo-cleaned.ply
run render "$work/demo.ply" --compare demo -o out/demo-before-after.png \
  --view iso --size 640x480 --captions "before,after"
run info demo

echo "demo: wrote out/demo-cleaned.ply and out/demo-before-after.png (session data in $work)" >&2
