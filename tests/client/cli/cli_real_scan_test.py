#!/usr/bin/env python3
"""The command line's edit flow on a real range scan (the Stanford bunny's first view).

Every count is checked against a brute-force count in Python (double precision), and the
exported coordinates against the expected remaining set. Exits 77 (skipped) when the shared
scans are not there.
"""

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_flow  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--shared", required=True)
    args = parser.parse_args()
    scan = os.path.join(args.shared, "data", "scans", "bun000.ply")
    if not os.path.exists(scan):
        print("SKIPPED: %s not found" % scan)
        sys.exit(77)
    names, rows = cli_flow.read_ply(scan)
    points = cli_flow.xyz_of(names, rows)
    cli_flow.check(len(points) == 40256, "bun000.ply: %d vertices" % len(points))
    with tempfile.TemporaryDirectory() as work:
        cli = cli_flow.Cli(args.scanclean, os.path.join(work, "data"))
        cli_flow.edit_flow(cli, scan, points, "bunny", work, print)
    print("cli_real_scan: 1 passed, 0 failed")


if __name__ == "__main__":
    cli_flow.main_wrapper(main)
