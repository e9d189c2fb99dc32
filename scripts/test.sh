#!/usr/bin/env bash
# The whole test suite: installs missing Debian packages, builds everything with warnings as
# errors, runs the fuzzers for a bounded time, then every unit, service and integration test.
# Exits non-zero when anything fails (including scripts/check-style.sh: clang-format, layering).
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/bootstrap.sh
# House rules first (formatting, layering): cheap, and a failure here fails the run.
bash scripts/check-style.sh

jobs=$(nproc 2>/dev/null || echo 2)
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSCANCLEAN_WERROR=ON
cmake --build build -j"$jobs"

# Coverage-guided fuzzing of every file parser (separate clang build), bounded in time.
SCANCLEAN_FUZZ_SECONDS=${SCANCLEAN_FUZZ_SECONDS:-45} bash scripts/fuzz.sh

ctest --test-dir build --output-on-failure -j"$jobs" --timeout 900
