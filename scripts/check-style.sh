#!/usr/bin/env bash
# House rules that CI enforces: every C++ source is clang-format clean (.clang-format), and the
# layering of docs/architecture.md holds (check-layers, from the shared folder beside the repo
# when it is there). Prints what is wrong and exits non-zero.
set -euo pipefail
cd "$(dirname "$0")/.."

status=0
mapfile -t sources < <(git ls-files '*.cc' '*.h')
if ! clang-format --dry-run -Werror "${sources[@]}" 2>/tmp/scanclean-format.$$; then
  grep -E '^[^ ].*: (error|warning):' /tmp/scanclean-format.$$ | cut -d: -f1 | sort -u |
    sed 's/^/check-style: not clang-format clean: /' >&2
  echo "check-style: run clang-format -i on the files above" >&2
  status=1
fi
rm -f /tmp/scanclean-format.$$

layers=../shared/tools/check-layers
if [ -x "$layers" ]; then
  "$layers" . || status=1
else
  echo "check-style: $layers not found; layering not checked" >&2
fi
exit $status
