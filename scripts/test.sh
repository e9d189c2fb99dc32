#!/usr/bin/env bash
# The whole test suite: installs missing Debian packages, builds everything with warnings as
# errors, runs the fuzzers for a bounded time, then every unit, service and integration test.
# Exits non-zero when anything fails (including scripts/check-style.sh: clang-format, layering).
# SCANCLEAN_DRY_RUN=1 prints the steps and stops before installing or building anything.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SCANCLEAN_DRY_RUN:-0}" = 1 ]; then
  echo "test: would run scripts/bootstrap.sh, scripts/check-style.sh, build build/ (RelWithDebInfo," \
       "-Werror), scripts/fuzz.sh for ${SCANCLEAN_FUZZ_SECONDS:-45} s per target, then ctest"
  exit 0
fi

bash scripts/bootstrap.sh
# House rules first (formatting, layering): cheap, and a failure here fails the run.
bash scripts/check-style.sh

jobs=$(nproc 2>/dev/null || echo 2)
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSCANCLEAN_WERROR=ON
cmake --build build -j"$jobs"

# Coverage-guided fuzzing of every file parser (separate clang build), bounded in time.
SCANCLEAN_FUZZ_SECONDS=${SCANCLEAN_FUZZ_SECONDS:-45} bash scripts/fuzz.sh

ctest --test-dir build --output-on-failure -j"$jobs" --timeout 900
