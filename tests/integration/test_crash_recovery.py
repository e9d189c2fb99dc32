#!/usr/bin/python3
"""SIGKILL rounds against the real scanclean-server with several clients.

Each round starts the server on the same data directory, checks that every edit acknowledged
before the previous kill is there, lets several clients edit three sessions at once (two
clients erasing disjoint regions of one session, one client erasing, undoing and redoing on
another, one erasing by brush on a third), and kills the server with SIGKILL at a random
moment. Acknowledged means the server answered the request; a request in flight at the kill
may or may not have been committed.

Checked after every restart, per session:
  - the version is at least the last acknowledged one, and at most one more per client that
    had a request in flight;
  - every region an acknowledged erase emptied is still empty (erases are never undone there);
  - the single-writer session is exactly where its last answer left it (version, point count,
    undo and redo depth), or one step further when a request was in flight;
  - the store health is intact (no session damaged).

Exit status: 0 pass, 1 fail.
"""

import argparse
import itertools
import math
import os
import random
import signal
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from server_process import ServerProcess  # noqa: E402
from test_service import Replica, in_brush  # noqa: E402


def parse_args():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True, help="path of the scanclean-server binary")
    p.add_argument("--stubs", required=True, help="directory with the generated Python stubs")
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--seed", type=int, default=None)
    return p.parse_args()


def brush_message(pb, center, half):
    return pb.Brush(shape=pb.BRUSH_SHAPE_BOX,
                    center=pb.Vec3(x=center[0], y=center[1], z=center[2]),
                    half_extents=pb.Vec3(x=half[0], y=half[1], z=half[2]))


def main():
    args = parse_args()
    sys.path.insert(0, args.stubs)
    import grpc  # noqa: E402
    from scanclean.v1 import scanclean_pb2 as pb  # noqa: E402
    from scanclean.v1 import scanclean_pb2_grpc as pb_grpc  # noqa: E402

    seed = args.seed if args.seed is not None else random.randrange(1 << 30)
    print(f"seed {seed}")
    rng = random.Random(seed)
    failures = []

    def check(cond, what):
        if not cond:
            failures.append(what)
            print(f"FAIL: {what}")

    with tempfile.TemporaryDirectory() as tmp:
        data_dir = os.path.join(tmp, "data")
        # Per session: last acknowledged version and answers; erased regions; in-flight flags.
        acked = {"shared": 0, "history": 0, "third": 0}
        emptied = {"shared": [], "third": []}  # (center, half) of acknowledged erases
        history_state = {"version": 0, "points": None, "undo": 0, "redo": 0}
        total_acked = 0
        ids = {}
        rounds = 0
        for round_index in range(args.rounds):
            server = ServerProcess(args.server, data_dir, tmp)
            channel = grpc.insecure_channel(
                f"127.0.0.1:{server.port}",
                options=[("grpc.max_receive_message_length", 64 << 20)])
            grpc.channel_ready_future(channel).result(timeout=30)
            stub = pb_grpc.ScanCleanStub(channel)
            if round_index == 0:
                for name, seed_of in (("shared", 1), ("history", 2), ("third", 3)):
                    info = stub.CreateSession(pb.CreateSessionRequest(
                        name=name, sample=pb.SampleScan(points=20000, seed=seed_of,
                                                        noise=0.002)), timeout=60)
                    ids[name] = info.id
                history_state["points"] = stub.GetSession(
                    pb.GetSessionRequest(session=ids["history"]), timeout=30).point_count
            else:
                verify(pb, stub, ids, acked, emptied, history_state, check, round_index)
            in_flight = {"shared": 0, "history": 0, "third": 0}
            lock = threading.Lock()
            stop = threading.Event()

            def eraser(session, region, client):
                nonlocal total_acked
                r = random.Random(rng.randrange(1 << 30))
                while not stop.is_set():
                    # Boxes inside this client's half of the sphere (x < 0 or x > 0).
                    c = (region * r.uniform(0.2, 0.9), r.uniform(-0.8, 0.8), r.uniform(-0.8, 0.8))
                    half = (0.06, 0.06, 0.06)
                    request = pb.ToolRequest(session=ids[session], tool="erase", client=client,
                                             scope=pb.Scope(brush=brush_message(pb, c, half)))
                    with lock:
                        in_flight[session] += 1
                    try:
                        response = stub.Apply(request, timeout=30)
                    except grpc.RpcError:
                        return  # the server is gone; the request stays in flight
                    with lock:
                        in_flight[session] -= 1
                        acked[session] = max(acked[session], response.version)
                        emptied[session].append((c, half))
                        total_acked += 1

            def historian():
                nonlocal total_acked
                r = random.Random(rng.randrange(1 << 30))
                while not stop.is_set():
                    kind = r.choice(["erase", "erase", "undo", "redo"])
                    with lock:
                        in_flight["history"] += 1
                    try:
                        if kind == "erase":
                            c = (r.uniform(-0.8, 0.8), r.uniform(-0.8, 0.8), r.uniform(-0.8, 0.8))
                            response = stub.Apply(pb.ToolRequest(
                                session=ids["history"], tool="erase", client="historian",
                                scope=pb.Scope(brush=brush_message(pb, c, (0.1, 0.1, 0.1)))),
                                timeout=30)
                        else:
                            call = stub.Undo if kind == "undo" else stub.Redo
                            response = call(pb.UndoRequest(session=ids["history"],
                                                           client="historian"), timeout=30)
                    except grpc.RpcError as e:
                        if e.code() == grpc.StatusCode.FAILED_PRECONDITION:  # nothing to undo
                            with lock:
                                in_flight["history"] -= 1
                            continue
                        return
                    with lock:
                        in_flight["history"] -= 1
                        # An erase of nothing makes no version and leaves the history alone.
                        moved = response.version > history_state["version"]
                        acked["history"] = response.version
                        history_state["version"] = response.version
                        history_state["points"] = response.point_count
                        if moved:
                            if kind == "erase":
                                history_state["undo"] += 1
                                history_state["redo"] = 0
                            elif kind == "undo":
                                history_state["undo"] -= 1
                                history_state["redo"] += 1
                            else:
                                history_state["undo"] += 1
                                history_state["redo"] -= 1
                        total_acked += 1

            threads = [threading.Thread(target=eraser, args=("shared", -1.0, "left")),
                       threading.Thread(target=eraser, args=("shared", 1.0, "right")),
                       threading.Thread(target=eraser, args=("third", 1.0, "third")),
                       threading.Thread(target=historian)]
            for t in threads:
                t.start()
            time.sleep(rng.uniform(0.3, 1.2))
            server.kill()
            stop.set()
            for t in threads:
                t.join(timeout=60)
            channel.close()
            history_state["in_flight"] = in_flight["history"]
            for name in acked:
                history_state.setdefault("flights", {})[name] = in_flight[name]
            rounds += 1
        # A last start checks the last round.
        server = ServerProcess(args.server, data_dir, tmp)
        channel = grpc.insecure_channel(f"127.0.0.1:{server.port}")
        grpc.channel_ready_future(channel).result(timeout=30)
        verify(pb, pb_grpc.ScanCleanStub(channel), ids, acked, emptied, history_state, check,
               rounds)
        channel.close()
        server.process.send_signal(signal.SIGTERM)
        server.process.wait(timeout=60)
        print(f"{rounds} SIGKILL rounds, {total_acked} acknowledged edits, "
              f"{len(failures)} failures")
    return 1 if failures else 0


def verify(pb, stub, ids, acked, emptied, history_state, check, round_index):
    flights = history_state.get("flights", {})
    for name, session in ids.items():
        info = stub.GetSession(pb.GetSessionRequest(session=session), timeout=60)
        extra = flights.get(name, 0)
        check(acked[name] <= info.version <= acked[name] + extra,
              f"round {round_index}: {name} at version {info.version}, acknowledged "
              f"{acked[name]} (+{extra} in flight)")
        acked[name] = info.version  # the base for the next round
        if name in emptied:
            replica = Replica()
            watch = stub.Watch(pb.WatchRequest(session=session), timeout=60)
            for event in watch:
                replica.apply(event)
                if event.WhichOneof("event") == "snapshot_end":
                    break
            watch.cancel()
            # The boxes by the cell of their centre (cells as wide as the widest box), so that
            # each point is tested against the boxes of the 27 cells around it only.
            cell = 2 * max(max(half) for _, half in emptied[name]) if emptied[name] else 1.0
            boxes = {}
            for center, half in emptied[name]:
                key = tuple(math.floor(c / cell) for c in center)
                boxes.setdefault(key, []).append((center, half))
            inside = {}
            for p in replica.points.values():
                home = [math.floor(c / cell) for c in p]
                for dx, dy, dz in itertools.product((-1, 0, 1), repeat=3):
                    for center, half in boxes.get((home[0] + dx, home[1] + dy, home[2] + dz), ()):
                        if in_brush(p, ("box", center, half)):
                            inside[center] = inside.get(center, 0) + 1
            for center, count in inside.items():
                check(False, f"round {round_index}: {name}: an acknowledged erase at "
                             f"{center} has {count} points again")
    info = stub.GetSession(pb.GetSessionRequest(session=ids["history"]), timeout=60)
    if info.version == history_state["version"]:
        check(info.point_count == history_state["points"] and
              info.undo_depth == history_state["undo"] and
              info.redo_depth == history_state["redo"],
              f"round {round_index}: history at version {info.version} has {info.point_count} "
              f"points, undo {info.undo_depth}, redo {info.redo_depth}; acknowledged "
              f"{history_state['points']}, {history_state['undo']}, {history_state['redo']}")
    history_state.update(version=info.version, points=info.point_count, undo=info.undo_depth,
                         redo=info.redo_depth)
    listed = stub.ListSessions(pb.ListSessionsRequest(), timeout=30)
    check(all(not s.damage for s in listed.sessions),
          f"round {round_index}: a session is damaged: "
          f"{[s.damage for s in listed.sessions if s.damage]}")


if __name__ == "__main__":
    sys.exit(main())
