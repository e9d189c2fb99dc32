#!/usr/bin/env bash
# Builds the libFuzzer targets of the point file readers with clang (ASan + UBSan) and runs
# each for SCANCLEAN_FUZZ_SECONDS (default 60) on a copy of its seed corpus.
# Exits non-zero when any target finds a crash; prints one summary line per target.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${repo}/build-fuzz"
seconds="${SCANCLEAN_FUZZ_SECONDS:-60}"
max_len="${SCANCLEAN_FUZZ_MAX_LEN:-65536}"
targets=(ply pcd las)

CC=clang CXX=clang++ cmake -S "${repo}" -B "${build}" -G Ninja \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DSCANCLEAN_BUILD_FUZZ=ON -DSCANCLEAN_BUILD_TESTS=OFF -DSCANCLEAN_BUILD_BENCH=OFF >/dev/null
ninja -C "${build}" -j2 "${targets[@]/%/_fuzz}" >/dev/null

work="$(mktemp -d)"
trap 'rm -rf "${work}"' EXIT
status=0
for t in "${targets[@]}"; do
  corpus="${work}/${t}"
  mkdir -p "${corpus}" "${work}/artifacts-${t}"
  cp "${repo}/tests/fuzz/corpus/${t}/"* "${corpus}/"
  log="${work}/${t}.log"
  set +e
  "${build}/tests/fuzz/${t}_fuzz" "${corpus}" -max_total_time="${seconds}" -max_len="${max_len}" \
    -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="${work}/artifacts-${t}/" >"${log}" 2>&1
  rc=$?
  set -e
  runs="$(grep -o 'stat::number_of_executed_units: *[0-9]*' "${log}" | grep -o '[0-9]*$' || true)"
  cov="$(grep -o 'cov: [0-9]*' "${log}" | tail -1 | grep -o '[0-9]*' || true)"
  if [ "${rc}" -ne 0 ]; then
    status=1
    echo "${t}_fuzz: CRASH (exit ${rc}) after ${runs:-?} runs; log and input follow" >&2
    grep -E 'ERROR|SUMMARY|#[0-9]+ +in ' "${log}" | head -40 >&2 || true
    mkdir -p "${repo}/build-fuzz/artifacts"
    cp "${work}/artifacts-${t}/"* "${repo}/build-fuzz/artifacts/" 2>/dev/null || true
    echo "${t}_fuzz: crashing inputs copied to build-fuzz/artifacts/" >&2
  else
    echo "${t}_fuzz: ok, ${runs:-?} runs in ${seconds}s, coverage ${cov:-?}, corpus $(ls "${corpus}" | wc -l) files"
  fi
done
exit "${status}"
