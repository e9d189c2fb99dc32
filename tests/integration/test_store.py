#!/usr/bin/python3
"""The session store fails per session: the real scanclean-server on damaged data directories.

  - damage at start: of four sessions, one file emptied (0 bytes), one overwritten with random
    bytes, one cut to half its size, and the catalog row of the fourth made malformed. After a
    restart the three damaged sessions are listed with their damage and answer DATA_LOSS naming
    what is wrong, the fourth is listed, serves and takes edits, health says NOT_SERVING for
    the service name "scanclean.store" (SERVING for ""), and deleting the damaged sessions
    brings "scanclean.store" back to SERVING;
  - a write-ahead log deleted after SIGKILL: the session whose log is gone answers DATA_LOSS
    ("write-ahead log ... missing"), never an older version in silence; the other session
    serves every acknowledged edit;
  - a backup while an editor goes on (`scanclean --server ... backup DIR`): a second server
    started on DIR serves the session at one acknowledged version with that version's point
    count, and takes edits.

Exit status: 0 pass, 1 fail.
"""

import argparse
import json
import os
import random
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from server_process import ServerProcess, free_port, scrape  # noqa: E402

# grpc.health.v1.HealthCheckResponse as raw protobuf: field 1, varint; SERVING = 1,
# NOT_SERVING = 2.
SERVING, NOT_SERVING = b"\x08\x01", b"\x08\x02"


def parse_args():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True, help="path of the scanclean-server binary")
    p.add_argument("--scanclean", required=True, help="path of the scanclean command line")
    p.add_argument("--stubs", required=True, help="directory with the generated Python stubs")
    return p.parse_args()


class Client:
    def __init__(self, grpc, pb, pb_grpc, port):
        self.grpc = grpc
        self.pb = pb
        self.channel = grpc.insecure_channel(f"127.0.0.1:{port}")
        grpc.channel_ready_future(self.channel).result(timeout=30)
        self.stub = pb_grpc.ScanCleanStub(self.channel)
        self.check = self.channel.unary_unary("/grpc.health.v1.Health/Check",
                                              request_serializer=lambda b: b,
                                              response_deserializer=lambda b: b)

    def health(self, service):
        name = service.encode()
        return self.check((b"\x0a" + bytes([len(name)]) + name) if name else b"", timeout=10)

    def create(self, name, points=2000, seed=1):
        return self.stub.CreateSession(self.pb.CreateSessionRequest(
            name=name, sample=self.pb.SampleScan(points=points, seed=seed)), timeout=60).id

    def erase(self, session, center, half=0.1):
        pb = self.pb
        brush = pb.Brush(shape=pb.BRUSH_SHAPE_BOX,
                         center=pb.Vec3(x=center[0], y=center[1], z=center[2]),
                         half_extents=pb.Vec3(x=half, y=half, z=half))
        return self.stub.Apply(pb.ToolRequest(session=session, tool="erase", client="test",
                                              scope=pb.Scope(brush=brush)), timeout=30)

    def get(self, session):
        return self.stub.GetSession(self.pb.GetSessionRequest(session=session), timeout=30)

    def code_of(self, call):
        try:
            call()
        except self.grpc.RpcError as e:
            return e.code(), e.details()
        return self.grpc.StatusCode.OK, ""

    def close(self):
        self.channel.close()


def session_file(data_dir, session_id):
    return os.path.join(data_dir, "sessions", session_id + ".db")


def check_damage_at_start(env, tmp, check):
    grpc, pb = env["grpc"], env["pb"]
    data_dir = os.path.join(tmp, "damage")
    server = ServerProcess(env["server"], data_dir, tmp, "damage", log_level="off")
    client = Client(grpc, pb, env["pb_grpc"], server.port)
    ids = {}
    for i, name in enumerate(("intact", "empty", "garbage", "half")):
        ids[name] = client.create(name, seed=i + 1)
        client.erase(ids[name], (0.0, 0.0, 1.0))
    check(client.health("scanclean.store") == SERVING, "damage: store not SERVING before")
    client.close()
    server.stop()

    with open(session_file(data_dir, ids["empty"]), "wb"):
        pass
    path = session_file(data_dir, ids["garbage"])
    size = os.path.getsize(path)
    with open(path, "wb") as f:
        f.write(random.Random(5).randbytes(size))
    path = session_file(data_dir, ids["half"])
    os.truncate(path, os.path.getsize(path) // 2)
    catalog = sqlite3.connect(os.path.join(data_dir, "catalog.db"))
    catalog.execute("UPDATE sessions SET created_unix_ms='yesterday' WHERE id=?",
                    (ids["intact"],))
    catalog.commit()
    catalog.close()

    metrics_port = free_port()
    server = ServerProcess(env["server"], data_dir, tmp, "damage", log_level="off",
                           extra=("--metrics-listen", f"127.0.0.1:{metrics_port}"))
    client = Client(grpc, pb, env["pb_grpc"], server.port)
    check(client.health("") == SERVING, "damage: health '' not SERVING")
    samples = scrape(metrics_port)
    check(samples.get("scanclean_sessions") == 4 and samples.get("scanclean_sessions_damaged") == 3,
          f"damage: metrics count {samples.get('scanclean_sessions_damaged')} damaged of "
          f"{samples.get('scanclean_sessions')}")
    check(client.health("scanclean.store") == NOT_SERVING,
          "damage: health 'scanclean.store' not NOT_SERVING with three damaged sessions")
    listed = {s.name: s for s in client.stub.ListSessions(pb.ListSessionsRequest(),
                                                          timeout=30).sessions}
    check(sorted(listed) == ["empty", "garbage", "half", "intact"],
          f"damage: ListSessions lists {sorted(listed)}")
    expected = {"empty": "0 bytes", "garbage": "not a SQLite database", "half": "truncated"}
    for name, why in expected.items():
        damage = listed[name].damage if name in listed else ""
        check(why in damage, f"damage: {name} listed with damage {damage!r}, expected {why!r}")
        code, details = client.code_of(lambda: client.get(ids[name]))
        check(code == grpc.StatusCode.DATA_LOSS and why in details and ids[name] in details,
              f"damage: GetSession({name}) answered {code} {details!r}")
        code, _ = client.code_of(lambda: client.erase(ids[name], (0.0, 0.0, -1.0)))
        check(code == grpc.StatusCode.DATA_LOSS, f"damage: Apply({name}) answered {code}")
    intact = listed.get("intact")
    check(intact is not None and not intact.damage, "damage: the intact session is damaged")
    code, _ = client.code_of(lambda: client.get(ids["intact"]))
    check(code == grpc.StatusCode.OK, f"damage: GetSession(intact) answered {code}")
    if code == grpc.StatusCode.OK:
        check(client.get(ids["intact"]).version == 1, "damage: intact lost its edit")
        check(client.erase(ids["intact"], (0.0, 0.0, -1.0)).version == 2,
              "damage: intact takes no edit")
    for name in expected:
        code, details = client.code_of(lambda: client.stub.DeleteSession(
            pb.DeleteSessionRequest(session=ids[name]), timeout=30))
        check(code == grpc.StatusCode.OK, f"damage: DeleteSession({name}): {code} {details}")
    check(client.health("scanclean.store") == SERVING,
          "damage: health 'scanclean.store' not SERVING once the damaged sessions are deleted")
    check(scrape(metrics_port).get("scanclean_sessions_damaged") == 0,
          "damage: metrics still count damaged sessions after their deletion")
    client.close()
    server.stop()


def check_lost_wal(env, tmp, check):
    grpc, pb = env["grpc"], env["pb"]
    data_dir = os.path.join(tmp, "wal")
    server = ServerProcess(env["server"], data_dir, tmp, "wal", log_level="off")
    client = Client(grpc, pb, env["pb_grpc"], server.port)
    a = client.create("a", seed=1)
    b = client.create("b", seed=2)
    for i in range(13):
        client.erase(a, (-0.9 + 0.14 * i, 0.0, 1.0), half=0.05)
    b_version = 0
    for z in (-1.0, 1.0):
        b_version = client.erase(b, (0.0, 0.0, z)).version
    client.close()
    server.kill()
    for suffix in ("-wal", "-shm"):
        if os.path.exists(session_file(data_dir, a) + suffix):
            os.remove(session_file(data_dir, a) + suffix)
    server = ServerProcess(env["server"], data_dir, tmp, "wal", log_level="off")
    client = Client(grpc, pb, env["pb_grpc"], server.port)
    code, details = client.code_of(lambda: client.get(a))
    check(code == grpc.StatusCode.DATA_LOSS and "write-ahead log" in details,
          f"lost wal: GetSession(a) answered {code} {details!r}")
    code, _ = client.code_of(lambda: client.get(b))
    check(code == grpc.StatusCode.OK and b_version == 2 and client.get(b).version == b_version,
          f"lost wal: b answered {code} (acknowledged version {b_version})")
    check(client.health("scanclean.store") == NOT_SERVING,
          "lost wal: health 'scanclean.store' not NOT_SERVING")
    client.close()
    server.stop()


def check_backup_while_editing(env, tmp, check):
    grpc, pb = env["grpc"], env["pb"]
    data_dir = os.path.join(tmp, "live")
    backup_dir = os.path.join(tmp, "backup")
    server = ServerProcess(env["server"], data_dir, tmp, "live", log_level="off")
    client = Client(grpc, pb, env["pb_grpc"], server.port)
    live = client.create("live", points=20000, seed=3)
    points_at = {0: client.get(live).point_count}
    stop = threading.Event()
    errors = []

    def editor():
        r = random.Random(11)
        while not stop.is_set():
            c = (r.uniform(-0.8, 0.8), r.uniform(-0.8, 0.8), r.uniform(-0.8, 0.8))
            try:
                response = client.erase(live, c, half=0.08)
            except grpc.RpcError as e:
                errors.append(e)
                return
            points_at[response.version] = response.point_count

    thread = threading.Thread(target=editor)
    thread.start()
    while len(points_at) < 10 and thread.is_alive():
        time.sleep(0.01)
    result = subprocess.run([env["scanclean"], "--server", f"127.0.0.1:{server.port}", "--json",
                             "backup", backup_dir], capture_output=True, text=True, timeout=120)
    during = len(points_at)
    at_end = max(points_at)
    time.sleep(0.2)
    stop.set()
    thread.join(timeout=60)
    check(not errors, f"backup: the editor failed: {errors}")
    check(result.returncode == 0, f"backup: exit {result.returncode}: {result.stderr}")
    if result.returncode != 0:
        client.close()
        server.stop()
        return
    report = json.loads(result.stdout)
    check(report["files"] == 2 and report["skipped"] == [], f"backup: report {report}")
    check(len(points_at) > during, "backup: no edit committed after the backup")
    restored = ServerProcess(env["server"], backup_dir, tmp, "restored", log_level="off")
    other = Client(grpc, pb, env["pb_grpc"], restored.port)
    check(other.health("scanclean.store") == SERVING, "backup: restored store not SERVING")
    info = other.get("live")
    check(info.version in points_at and info.point_count == points_at[info.version],
          f"backup: restored at version {info.version} with {info.point_count} points; "
          f"the live session had {points_at.get(info.version)} at that version")
    check(info.version <= at_end, "backup: the copy holds edits acknowledged after it ended")
    check(other.erase("live", (0.0, 0.0, 1.0)).version == info.version + 1,
          "backup: the restored session takes no edit")
    other.close()
    restored.stop()
    client.close()
    server.stop()


def main():
    args = parse_args()
    sys.path.insert(0, args.stubs)
    import grpc  # noqa: E402
    from scanclean.v1 import scanclean_pb2 as pb  # noqa: E402
    from scanclean.v1 import scanclean_pb2_grpc as pb_grpc  # noqa: E402

    env = {"grpc": grpc, "pb": pb, "pb_grpc": pb_grpc, "server": args.server,
           "scanclean": args.scanclean}
    failures = []

    def check(cond, what):
        if not cond:
            failures.append(what)
            print(f"FAIL: {what}")

    with tempfile.TemporaryDirectory() as tmp:
        for step in (check_damage_at_start, check_lost_wal, check_backup_while_editing):
            step(env, tmp, check)
            print(f"{step.__name__}: done")
    print(f"{len(failures)} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
