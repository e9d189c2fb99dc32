#!/usr/bin/env python3
"""The parameter table of every tool's page in docs/tools/ is the registry's declaration.

Each registered tool (`scanclean --json tools`) must have exactly one table in docs/tools/*.md
between the marker lines

    <!-- BEGIN PARAMETERS: scanclean tools --markdown TOOL -->
    <!-- END PARAMETERS -->

and the lines between them must be what `scanclean tools --markdown TOOL` prints. With --write
the tables are rewritten in place instead (after changing a tool's options)."""

import argparse
import glob
import json
import os
import re
import subprocess
import sys

BEGIN = re.compile(r"^<!-- BEGIN PARAMETERS: scanclean tools --markdown (\S+) -->$")
END = "<!-- END PARAMETERS -->"


def run(scanclean, *args):
    out = subprocess.run([scanclean, *args], check=True, capture_output=True, text=True)
    return out.stdout


def tables(path):
    """(tool, first line index, end line index) of each marked table in `path`."""
    lines = open(path, encoding="utf-8").read().split("\n")
    found = []
    i = 0
    while i < len(lines):
        m = BEGIN.match(lines[i])
        if m:
            j = i + 1
            while j < len(lines) and lines[j] != END:
                j += 1
            if j == len(lines):
                raise SystemExit("%s:%d: no %s after the BEGIN marker" % (path, i + 1, END))
            found.append((m.group(1), i + 1, j))
            i = j
        i += 1
    return lines, found


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--docs", required=True, help="the docs/tools directory")
    parser.add_argument("--write", action="store_true", help="rewrite the tables in place")
    args = parser.parse_args()

    tools = [t["name"] for t in json.loads(run(args.scanclean, "--json", "tools"))["tools"]]
    seen = {}
    failures = []
    for path in sorted(glob.glob(os.path.join(args.docs, "*.md"))):
        lines, found = tables(path)
        changed = False
        for tool, first, end in reversed(found):
            if tool not in tools:
                failures.append("%s: a table for '%s', which is not a tool" % (path, tool))
                continue
            if tool in seen:
                failures.append("%s: a second table for '%s' (first in %s)" % (path, tool, seen[tool]))
            seen[tool] = path
            want = run(args.scanclean, "tools", "--markdown", tool).rstrip("\n").split("\n")
            if lines[first:end] != want:
                if args.write:
                    lines[first:end] = want
                    changed = True
                else:
                    failures.append(
                        "%s: the table of '%s' differs from `scanclean tools --markdown %s`:\n  has\n    %s\n  want\n    %s"
                        % (path, tool, tool, "\n    ".join(lines[first:end]), "\n    ".join(want)))
        if changed:
            with open(path, "w", encoding="utf-8") as f:
                f.write("\n".join(lines))
            print("rewrote %s" % path)
    for tool in tools:
        if tool not in seen:
            failures.append("no page in %s has the parameter table of '%s'" % (args.docs, tool))
    for f in failures:
        print("FAIL: " + f)
    if failures:
        print("regenerate with: %s %s --scanclean SCANCLEAN --docs %s --write"
              % (sys.executable, os.path.abspath(__file__), args.docs))
        return 1
    print("ok: %d parameter tables match the registry" % len(seen))
    return 0


if __name__ == "__main__":
    sys.exit(main())
