#!/usr/bin/env python3
"""SIGTERM and SIGINT stop scanclean-server at any moment of its life, startup included, and
with --drain-seconds the server first reports NOT_SERVING while it still answers calls.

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
    parser.add_argument("--stubs", help="generated Python stubs (for the drain check)")
    return parser.parse_args()


# grpc.health.v1.HealthCheckResponse.status for an empty service name, as raw protobuf: field 1,
# varint; SERVING = 1, NOT_SERVING = 2.
SERVING, NOT_SERVING = b"\x08\x01", b"\x08\x02"


def check_drain(server_bin, stubs, tmp, failures):
    """--drain-seconds 30: after SIGTERM health says NOT_SERVING and calls still work; a second
    SIGTERM ends the drain at once."""
    sys.path.insert(0, stubs)
    import grpc  # noqa: E402
    from scanclean.v1 import scanclean_pb2 as pb  # noqa: E402
    from scanclean.v1 import scanclean_pb2_grpc as pb_grpc  # noqa: E402

    port_file = os.path.join(tmp, "drain-port")
    server = subprocess.Popen([server_bin, "--port-file", port_file, "--drain-seconds", "30"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        start = time.monotonic()
        while not os.path.exists(port_file) and time.monotonic() - start < 30:
            time.sleep(0.01)
        with open(port_file) as f:
            port = int(f.read().strip())
        channel = grpc.insecure_channel(f"127.0.0.1:{port}")
        health = channel.unary_unary("/grpc.health.v1.Health/Check",
                                     request_serializer=lambda b: b,
                                     response_deserializer=lambda b: b)
        stub = pb_grpc.ScanCleanStub(channel)
        if health(b"", timeout=10) != SERVING:
            failures.append("drain: health not SERVING before the signal")
        server.send_signal(signal.SIGTERM)
        status = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            status = health(b"", timeout=10)
            if status == NOT_SERVING:
                break
            time.sleep(0.05)
        if status != NOT_SERVING:
            failures.append(f"drain: health {status!r} after SIGTERM, expected NOT_SERVING")
        try:
            stub.ListSessions(pb.ListSessionsRequest(), timeout=10)
        except grpc.RpcError as e:
            failures.append(f"drain: ListSessions refused while draining: {e.code()}")
        if server.poll() is not None:
            failures.append("drain: the server exited before its drain was over")
        channel.close()
        second = time.monotonic()
        server.send_signal(signal.SIGTERM)
        code = server.wait(timeout=20)
        if code != 0:
            failures.append(f"drain: exit status {code}")
        if time.monotonic() - second > 10:
            failures.append("drain: a second SIGTERM did not end the drain")
        print(f"drain: NOT_SERVING while serving; stopped {time.monotonic() - second:.2f} s "
              "after the second SIGTERM")
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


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
        if args.stubs:
            check_drain(args.server, args.stubs, tmp, failures)
    for f in failures:
        print("FAIL:", f)
    if failures:
        return 1
    print(f"ok: {args.runs} runs stopped by a signal at 0-{1.5 * startup * 1000:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
