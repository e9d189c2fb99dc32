#!/usr/bin/python3
"""Integration test of scanclean-server over gRPC from Python.

Starts the real server binary on a free loopback port (--port-file), uploads a scan (a real
one, or a generated one with --generated), erases brushes over the Edit stream, undoes once,
follows everything with a Watch stream, downloads the result and checks every count against a
brute-force count of the brush contents computed here.

Exit status: 0 pass, 1 fail, 77 skip (the real scan is not available).
"""

import argparse
import math
import os
import queue
import random
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from array import array

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from server_process import free_port, scrape  # noqa: E402


def parse_args():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True, help="path of the scanclean-server binary")
    p.add_argument("--stubs", required=True, help="directory with the generated Python stubs")
    p.add_argument("--scan", help="ASCII PLY scan to upload (skip when missing)")
    p.add_argument("--generated", action="store_true", help="upload a generated scan instead")
    p.add_argument("--strokes", type=int, default=25)
    return p.parse_args()


def read_ascii_ply_vertices(path):
    """x, y, z of every vertex of an ASCII PLY file (the first three vertex properties)."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header")
    header = data[:end].decode("ascii", "replace").splitlines()
    if not any(line.startswith("format ascii") for line in header):
        raise ValueError(f"{path}: not an ASCII PLY file")
    count = None
    for line in header:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            count = int(parts[2])
    body = data[end:].split(b"\n", 1)[1].split(b"\n")
    points = []
    for line in body[:count]:
        x, y, z = (float(v) for v in line.split()[:3])
        points.append((x, y, z))
    if len(points) != count:
        raise ValueError(f"{path}: {len(points)} vertices, header says {count}")
    return points


def make_generated_scan(n, seed):
    """Points on a unit sphere with a little noise, as a binary little-endian PLY."""
    rng = random.Random(seed)
    points = []
    for _ in range(n):
        while True:
            v = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
            r = math.sqrt(sum(c * c for c in v))
            if 0.1 < r <= 1.0:
                break
        s = 1.0 + rng.gauss(0.0, 0.002)
        points.append(tuple(struct.unpack("<3f", struct.pack("<3f", *(c / r * s for c in v)))))
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n" % n)
    body = b"".join(struct.pack("<3f", *p) for p in points)
    return points, header.encode("ascii") + body


def in_brush(p, brush):
    shape, c, h = brush
    d = [(p[i] - c[i]) / h[i] for i in range(3)]
    if shape == "box":
        return max(abs(x) for x in d) <= 1.0
    return sum(x * x for x in d) <= 1.0


class Replica:
    """Ids and world positions of a session, fed by Watch events."""

    def __init__(self):
        self.points = {}
        self.version = None
        self.incoming = None
        self.origin = (0.0, 0.0, 0.0)
        self.snapshots = 0
        self.delta_versions = []
        self.error = None

    @staticmethod
    def unpack(chunk, origin, ids_only=False):
        ids = array("I")
        ids.frombytes(chunk.ids)
        if ids_only:
            return list(ids), None
        pos = array("f")
        pos.frombytes(chunk.positions)
        if sys.byteorder != "little":
            ids.byteswap()
            pos.byteswap()
        world = [(origin[0] + pos[3 * i], origin[1] + pos[3 * i + 1], origin[2] + pos[3 * i + 2])
                 for i in range(len(ids))]
        return list(ids), world

    def apply(self, event):
        kind = event.WhichOneof("event")
        if kind == "snapshot_begin":
            o = event.snapshot_begin.schema.origin
            self.origin = (o.x, o.y, o.z)
            self.incoming = {}
            self.incoming_version = event.snapshot_begin.version
        elif kind == "snapshot_points":
            ids, world = self.unpack(event.snapshot_points, self.origin)
            self.incoming.update(zip(ids, world))
        elif kind == "snapshot_end":
            self.points = self.incoming
            self.incoming = None
            self.version = event.snapshot_end.version
            self.snapshots += 1
        elif kind == "delta":
            d = event.delta
            if self.version is None or d.version != self.version + 1:
                self.error = f"delta {d.version} after version {self.version}"
                return
            removed, _ = self.unpack(d.removed, self.origin, ids_only=True)
            for i in removed:
                del self.points[i]
            ids, world = self.unpack(d.changed, self.origin)
            self.points.update(zip(ids, world))
            ids, world = self.unpack(d.added, self.origin)
            self.points.update(zip(ids, world))
            self.version = d.version
            self.delta_versions.append(d.version)
        elif kind == "resync":
            self.version = None


def main():
    args = parse_args()
    if not args.generated:
        if not args.scan or not os.path.exists(args.scan):
            print(f"skip: scan {args.scan} not found")
            return 77
    sys.path.insert(0, args.stubs)
    import grpc  # noqa: E402
    from scanclean.v1 import scanclean_pb2 as pb  # noqa: E402
    from scanclean.v1 import scanclean_pb2_grpc as pb_grpc  # noqa: E402

    if args.generated:
        points, file_bytes = make_generated_scan(30000, seed=5)
        file_name = "generated.ply"
        scale = 0.15
    else:
        points = read_ascii_ply_vertices(args.scan)
        with open(args.scan, "rb") as f:
            file_bytes = f.read()
        file_name = os.path.basename(args.scan)
        xs = [p[0] for p in points]
        scale = 0.1 * (max(xs) - min(xs))
    alive = set(range(len(points)))  # readers number points 0..n-1 in file order

    failures = []

    def check(cond, what):
        if not cond:
            failures.append(what)
            print("FAIL:", what)

    with tempfile.TemporaryDirectory() as tmp:
        # Non-loopback addresses need --insecure (no TLS or auth yet).
        refused = subprocess.run([args.server, "--listen", "0.0.0.0:0"],
                                 capture_output=True, timeout=60)
        check(refused.returncode == 2 and b"--insecure" in refused.stderr,
              f"non-loopback listen refused (exit {refused.returncode})")
        # So does a metrics endpoint (no TLS, no authentication) on a non-loopback address.
        refused = subprocess.run([args.server, "--metrics-listen", "0.0.0.0:0"],
                                 capture_output=True, timeout=60)
        check(refused.returncode == 2 and b"--insecure" in refused.stderr
              and b"metrics" in refused.stderr,
              f"non-loopback metrics listen refused (exit {refused.returncode})")
        metrics_port = free_port()  # for the metrics endpoint
        port_file = os.path.join(tmp, "port")
        server = subprocess.Popen(
            [args.server, "--listen", "127.0.0.1:0", "--port-file", port_file,
             "--data-dir", os.path.join(tmp, "data"), "--log-level", "warn",
             "--metrics-listen", f"127.0.0.1:{metrics_port}"])
        try:
            deadline = time.time() + 60
            while not os.path.exists(port_file):
                if server.poll() is not None or time.time() > deadline:
                    print("FAIL: the server did not start")
                    return 1
                time.sleep(0.05)
            with open(port_file) as f:
                port = int(f.read().strip())
            channel = grpc.insecure_channel(
                f"127.0.0.1:{port}",
                options=[("grpc.max_receive_message_length", 64 << 20)])
            grpc.channel_ready_future(channel).result(timeout=30)
            stub = pb_grpc.ScanCleanStub(channel)

            # Health: grpc.health.v1.Health/Check with an empty request -> SERVING (1).
            health = channel.unary_unary("/grpc.health.v1.Health/Check",
                                         request_serializer=lambda b: b,
                                         response_deserializer=lambda b: b)
            check(health(b"", timeout=10) == b"\x08\x01", "health check reports SERVING")

            # Reflection lists the service: ServerReflectionRequest{list_services: ""}.
            reflection = channel.stream_stream(
                "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                request_serializer=lambda b: b, response_deserializer=lambda b: b)
            listing = b"".join(reflection(iter([b"\x3a\x00"]), timeout=10))
            check(b"scanclean.v1.ScanClean" in listing, "reflection lists scanclean.v1.ScanClean")

            # Upload in 256 KiB pieces.
            def upload_parts():
                yield pb.UploadRequest(header=pb.UploadRequest.Header(
                    name="it", file_name=file_name, total_bytes=len(file_bytes)))
                for off in range(0, len(file_bytes), 256 << 10):
                    yield pb.UploadRequest(data=file_bytes[off:off + (256 << 10)])
            uploaded = stub.Upload(upload_parts(), timeout=120)
            session = uploaded.session.id
            check(uploaded.session.point_count == len(points),
                  f"upload: {uploaded.session.point_count} points, file has {len(points)}")

            # Watch from the start on a background thread.
            replica = Replica()
            cond = threading.Condition()
            watch = stub.Watch(pb.WatchRequest(session=session, from_version=0))

            def follow():
                try:
                    for event in watch:
                        with cond:
                            replica.apply(event)
                            cond.notify_all()
                except grpc.RpcError:
                    pass
            watcher = threading.Thread(target=follow, daemon=True)
            watcher.start()

            # Erase strokes over the Edit stream, one request at a time.
            rng = random.Random(17)
            requests = queue.Queue()
            responses = stub.Edit(iter(requests.get, None))
            version = 0
            for i in range(args.strokes):
                c = points[rng.randrange(len(points))]
                h = tuple(scale * rng.uniform(0.3, 1.0) for _ in range(3))
                shape = "box" if i % 2 == 0 else "ellipsoid"
                brush = (shape, c, h)
                expected = [j for j in alive if in_brush(points[j], brush)]
                requests.put(pb.ToolRequest(
                    session=session, request_id=i + 1, tool="erase",
                    scope=pb.Scope(brush=pb.Brush(
                        shape=pb.BRUSH_SHAPE_BOX if shape == "box" else pb.BRUSH_SHAPE_ELLIPSOID,
                        center=pb.Vec3(x=c[0], y=c[1], z=c[2]),
                        half_extents=pb.Vec3(x=h[0], y=h[1], z=h[2])))))
                r = next(responses)
                check(r.error_code == 0, f"stroke {i}: error {r.error_code} {r.error_message}")
                check(r.request_id == i + 1, f"stroke {i}: request id {r.request_id}")
                check(r.removed == len(expected),
                      f"stroke {i}: server erased {r.removed}, brute force {len(expected)}")
                alive.difference_update(expected)
                if expected:
                    version += 1
                check(r.version == version, f"stroke {i}: version {r.version}, expected {version}")
                check(r.point_count == len(alive), f"stroke {i}: {r.point_count} points left")
            # A bad request gets an error response and the stream goes on.
            requests.put(pb.ToolRequest(session=session, request_id=999, tool="no-such-tool"))
            r = next(responses)
            check(r.error_code == grpc.StatusCode.INVALID_ARGUMENT.value[0],
                  f"unknown tool: error code {r.error_code}")
            requests.put(None)
            check(next(responses, None) is None, "the Edit stream ends after the client's end")

            # Undo the last stroke that erased something.
            undone = stub.Undo(pb.UndoRequest(session=session, client="it"), timeout=60)
            version += 1
            check(undone.version == version, f"undo: version {undone.version}")
            check(undone.added > 0, "undo restores points")
            restored = undone.added
            expected_count = len(alive) + restored

            # The watcher reaches the final version with exactly the server's points.
            with cond:
                cond.wait_for(lambda: replica.version == version or replica.error, timeout=60)
                check(replica.error is None, f"watch: {replica.error}")
                check(replica.version == version, f"watch: at version {replica.version}")
                check(len(replica.points) == expected_count,
                      f"watch: {len(replica.points)} points, expected {expected_count}")
                check(alive <= set(replica.points), "watch: every surviving id is present")
                check(replica.delta_versions == list(range(1, version + 1)),
                      "watch: deltas 1..v in order without gaps")
                check(replica.snapshots == 1, "watch: one snapshot")
                worst = max(math.dist(replica.points[j], points[j]) for j in alive)
                check(worst < 1e-4 * max(1.0, scale * 10),
                      f"watch: positions differ from the file by up to {worst}")

            # The metrics endpoint (Prometheus text) counts what happened, the watcher still open.
            metrics = scrape(metrics_port)
            print(f"metrics: {len(metrics)} samples; edits {metrics.get('scanclean_edits_total')}"
                  f", watch deliveries {metrics.get('scanclean_watch_delivery_seconds_count')}")
            # Every stroke answered OK counts (those that erased nothing too), and the undo.
            check(metrics.get("scanclean_edits_total") == args.strokes + 1, "metrics: edits_total")
            check(metrics.get("scanclean_edit_seconds_count") == args.strokes + 1,
                  "metrics: one edit latency per edit")
            check(metrics.get("scanclean_watchers") == 1, "metrics: one watcher")
            delivered = metrics.get("scanclean_watch_delivery_seconds_count", -1)
            check(1 <= delivered <= version, f"metrics: {delivered} watch deliveries")
            check(0 < metrics.get('scanclean_watch_delivery_seconds{quantile="0.99"}', 0) < 60,
                  "metrics: watch delivery p99")
            check(metrics.get(f'scanclean_session_points{{session="{session}"}}') ==
                  expected_count, "metrics: the session's points")
            check(metrics.get("scanclean_memory_budget_limit_bytes", 0) > 0,
                  "metrics: the memory budget")
            check(metrics.get("scanclean_process_resident_bytes", 0) > 1 << 20,
                  "metrics: resident memory")
            watch.cancel()

            info = stub.GetSession(pb.GetSessionRequest(session=session), timeout=30)
            check(info.point_count == expected_count, f"get: {info.point_count} points")
            check(info.version == version, f"get: version {info.version}")

            # Download as binary PLY and count the vertices.
            data = b"".join(c.data for c in stub.Download(
                pb.DownloadRequest(session=session, format=pb.FILE_FORMAT_PLY), timeout=120))
            header = data[:data.index(b"end_header")].decode("ascii").splitlines()
            n = [int(l.split()[2]) for l in header if l.startswith("element vertex")]
            check(n == [expected_count], f"download: {n} vertices, expected {expected_count}")

            # Errors: NOT_FOUND for an unknown session.
            try:
                stub.GetSession(pb.GetSessionRequest(session="missing"), timeout=10)
                check(False, "unknown session accepted")
            except grpc.RpcError as e:
                check(e.code() == grpc.StatusCode.NOT_FOUND, f"unknown session: {e.code()}")
            channel.close()
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                code = server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
                code = "timeout"
            check(code == 0, f"server exit status {code} after SIGTERM")

    if failures:
        print(f"{len(failures)} check(s) failed")
        return 1
    print(f"ok: {len(points)} points, {args.strokes} strokes, final version {version}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
