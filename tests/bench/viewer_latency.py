#!/usr/bin/python3
"""Stroke latency of scanclean-viewer (docs/benchmarks.md#viewer): a viewer erases along a
stroke one request at a time and times each from its send until it has the answer's version
uploaded and drawn (own screen); a second viewer on the same session draws each version as it
arrives, and its times against the first one's send times (both on the machine's monotonic
clock) give the latency to a second viewer. Both run headless under Xvfb (llvmpipe).

  tests/bench/viewer_latency.py --viewer V --server S --scanclean C --scan FILE [--steps N]

Prints one JSON line: steps, and median / p99 / max in milliseconds for each path.
"""

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--viewer", required=True)
    p.add_argument("--server", required=True)
    p.add_argument("--scanclean", required=True)
    p.add_argument("--scan", required=True, help="a point file; the stroke crosses its bounds")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--size", default="1280x720")
    args = p.parse_args()
    tmp = tempfile.mkdtemp(prefix="scanclean-viewer-latency-")
    port_file = os.path.join(tmp, "port")
    server = subprocess.Popen([args.server, "--listen", "127.0.0.1:0", "--port-file", port_file,
                               "--data-dir", os.path.join(tmp, "data")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while not (os.path.exists(port_file) and open(port_file).read().strip()):
            time.sleep(0.05)
        target = "127.0.0.1:" + open(port_file).read().strip()
        out = subprocess.run([args.scanclean, "--json", "--server", target, "import", args.scan,
                              "--name", "scan"], check=True, stdout=subprocess.PIPE).stdout
        info = subprocess.run([args.scanclean, "--json", "--server", target, "info", "scan"],
                              check=True, stdout=subprocess.PIPE).stdout
        bounds = json.loads(info)["bounds"]
        lo, hi = bounds["min"], bounds["max"]
        mid = [(a + b) / 2 for a, b in zip(lo, hi)]
        size = [b - a for a, b in zip(lo, hi)]
        r = 0.02 * max(size)
        # Across the middle of the bounds along x, a brush 4 % of the size across, deep in z.
        a = (lo[0] + 0.1 * size[0], mid[1], mid[2])
        b = (hi[0] - 0.1 * size[0], mid[1], mid[2])
        brush = "ellipsoid:%g,%g,%g,%g,%g,%g" % (*a, r, r, max(size))
        # Three frames first: llvmpipe compiles its shaders on the first draws.
        common = f"connect {target} scan\nsize {args.size}\nview front\nframes 3\n"
        xvfb = ["xvfb-run", "-a", "-s", "-screen 0 1920x1080x24"]
        second = subprocess.Popen(xvfb + [args.viewer, "--script", "-"], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                  start_new_session=True)
        second.stdin.write(common + f"watch-latency {args.steps}\nquit\n")
        second.stdin.close()
        while not (line := second.stdout.readline()).startswith('{"watching"'):
            assert line, "the second viewer failed"
        first = subprocess.run(
            xvfb + [args.viewer, "--script", "-"], stderr=subprocess.DEVNULL,
            input=common + f"brush {brush}\nlatency erase from %g,%g,%g to %g,%g,%g steps %d\n"
            "quit\n" % (*a, *b, args.steps), stdout=subprocess.PIPE, text=True, check=True)
        # A step that erased nothing made no version: the second viewer would wait for it.
        try:
            second.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(second.pid, signal.SIGTERM)
        shown = {}
        for line in second.stdout:
            if line.startswith('{"version"'):
                e = json.loads(line)
                shown[e["version"]] = e["shown_ns"]
        own, other, versions = [], [], set()
        for line in first.stdout.splitlines():
            if line.startswith('{"version"'):
                e = json.loads(line)
                if e["version"] in versions:
                    continue  # the step erased nothing
                versions.add(e["version"])
                own.append(e["own_ms"])
                if e["version"] in shown:
                    other.append((shown[e["version"]] - e["sent_ns"]) / 1e6)
        result = {"steps": len(own), "load": os.getloadavg()[0]}
        for name, values in (("own", own), ("second", other)):
            result[name] = {"median_ms": round(percentile(values, 0.5), 2),
                            "p99_ms": round(percentile(values, 0.99), 2),
                            "max_ms": round(max(values), 2), "n": len(values)}
        print(json.dumps(result))
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
