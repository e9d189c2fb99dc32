#!/usr/bin/env python3
"""SIGTERM and SIGINT stop scanclean-server at any moment of its life, startup included.

The server is started again and again and signalled after a delay spread over its startup
(from before it listens to after it has written its port file); each run must end within the
timeout, with status 0 once main has taken the signals over (a signal that lands before main
runs kills the process with the default action, which is the other accepted outcome). A signal
lost during startup leaves a server that never stops: the run times out.
"""

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--server", required=True, help="scanclean-server binary")
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=None)
    return parser.parse_args()


def main():
    args = parse_args()
    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(1 << 31)
    print(f"seed {seed}")
    rng = random.Random(seed)
    failures = []
    with tempfile.TemporaryDirectory() as tmp:
        # How long a start takes here: until the port file appears.
        port_file = os.path.join(tmp, "port")
        start = time.monotonic()
        server = subprocess.Popen([args.server, "--port-file", port_file],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not os.path.exists(port_file) and time.monotonic() - start < 30:
            time.sleep(0.002)
        startup = time.monotonic() - start
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
        print(f"startup {startup * 1000:.0f} ms")

        for run in range(args.runs):
            sig = signal.SIGTERM if run % 4 else signal.SIGINT
            delay = rng.uniform(0.0, 1.5 * startup)
            data_dir = os.path.join(tmp, f"data{run}")
            server = subprocess.Popen([args.server, "--data-dir", data_dir],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(delay)
            server.send_signal(sig)
            try:
                code = server.wait(timeout=20)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
                failures.append(f"run {run}: {sig.name} after {delay * 1000:.1f} ms was lost "
                                "(the server did not stop)")
                continue
            if code not in (0, -sig):
                failures.append(f"run {run}: {sig.name} after {delay * 1000:.1f} ms: "
                                f"exit status {code}")
    for f in failures:
        print("FAIL:", f)
    if failures:
        return 1
    print(f"ok: {args.runs} runs stopped by a signal at 0-{1.5 * startup * 1000:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
