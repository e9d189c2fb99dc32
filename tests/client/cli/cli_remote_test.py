#!/usr/bin/env python3
"""The command line in remote mode (--server) against a real scanclean-server.

The edit flow of cli_flow runs once embedded and once remote on the same generated file: every
count is checked against the brute-force oracle, and the two runs must print the same JSON keys
and values step by step (apart from "ms", session ids and file paths). Then `watch` follows the
session while another process erases, and its --out file must equal a download of the session;
Ctrl-C ends a watch cleanly; errors carry the gRPC code names. A tool's counters ("stats",
e.g. the smoother's MLS outcomes) are printed alike in both modes.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_flow  # noqa: E402
from cli_flow import check  # noqa: E402


class RecordingCli(cli_flow.Cli):
    """A Cli that keeps every result line, in remote mode when `server` is given."""

    def __init__(self, binary, data_dir, server=None):
        super().__init__(binary, data_dir)
        self.server = server
        self.results = []

    def base(self):
        if self.server:
            return [self.binary, "--json", "--server", self.server]
        return [self.binary, "--json", "--data-dir", self.data_dir]

    def run(self, *args, expect_ok=True):
        cmd = self.base() + [str(a) for a in args]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        lines = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
        if expect_ok and proc.returncode != 0:
            raise cli_flow.Failure("%s failed (%d): %s %s" % (" ".join(cmd), proc.returncode, proc.stdout, proc.stderr))
        if not expect_ok and proc.returncode == 0:
            raise cli_flow.Failure("%s succeeded but should have failed: %s" % (" ".join(cmd), proc.stdout))
        if expect_ok:
            self.results.append((args[0], lines))
        return proc, lines

    def error(self, code, *args):
        proc, lines = self.run(*args, expect_ok=False)
        check(len(lines) == 1 and "error" in lines[0], "expected a JSON error from %s, got %r" % (args, proc.stdout))
        check(lines[0]["error"]["code"] == code, "expected %s from %s, got %r" % (code, args, lines[0]["error"]))
        check(lines[0]["error"]["message"], "empty error message from %s" % (args,))
        check(proc.stderr.strip(), "no message on stderr for %s" % (args,))
        want = 2 if code == "INVALID_ARGUMENT" else 1
        check(proc.returncode == want, "exit code %d for %s (%s), expected %d" % (proc.returncode, args, code, want))
        return lines[0]["error"]


# Keys whose values legitimately differ between the two runs.
VOLATILE = {"ms", "session", "id"}


def normalise(value):
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if k in VOLATILE:
                out[k] = "*"
            elif k == "file":
                out[k] = os.path.basename(v)
            else:
                out[k] = normalise(v)
        return out
    if isinstance(value, list):
        return [normalise(v) for v in value]
    return value


def compare_runs(embedded, remote):
    check(len(embedded.results) == len(remote.results),
          "embedded ran %d commands, remote %d" % (len(embedded.results), len(remote.results)))
    for (cmd_e, lines_e), (cmd_r, lines_r) in zip(embedded.results, remote.results):
        check(cmd_e == cmd_r, "command order differs: %s vs %s" % (cmd_e, cmd_r))
        check(len(lines_e) == len(lines_r), "%s: %d vs %d lines" % (cmd_e, len(lines_e), len(lines_r)))
        for a, b in zip(lines_e, lines_r):
            check(sorted(a.keys()) == sorted(b.keys()), "%s: keys %s vs %s" % (cmd_e, sorted(a), sorted(b)))
            na, nb = normalise(a), normalise(b)
            if cmd_e == "info" and na["bounds"] and nb["bounds"]:
                # A long-lived session's bounds may be loose after erasures (the session layer
                # grows them on edits and recomputes them on load); they must still cover the
                # live points, whose exact bounds the freshly loaded embedded session reports.
                be, br = na.pop("bounds"), nb.pop("bounds")
                for i in range(3):
                    check(br["min"][i] <= be["min"][i] and br["max"][i] >= be["max"][i],
                          "info: remote bounds %r do not cover %r" % (br, be))
            check(na == nb, "%s: embedded %s\n  remote %s" % (cmd_e, json.dumps(na), json.dumps(nb)))
    return len(embedded.results)


class Server:
    def __init__(self, binary, work):
        self.port_file = os.path.join(work, "port")
        self.log = open(os.path.join(work, "server.log"), "w")
        self.proc = subprocess.Popen(
            [binary, "--listen", "127.0.0.1:0", "--port-file", self.port_file,
             "--data-dir", os.path.join(work, "server-data"), "--log-level", "warn"],
            stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + 60
        while not os.path.exists(self.port_file):
            check(self.proc.poll() is None, "scanclean-server exited with %s" % self.proc.returncode)
            check(time.time() < deadline, "scanclean-server did not write its port file")
            time.sleep(0.05)
        with open(self.port_file) as f:
            self.address = "127.0.0.1:%d" % int(f.read().strip())

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                return self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                return None
        return self.proc.returncode


def _default_signals():
    """Gives the child the SIGINT/SIGTERM dispositions of a foreground job in a terminal.

    A test runner started in the background of a non-interactive shell hands SIGINT down as
    ignored, and an ignored signal never reaches the program: reset it so that the Ctrl-C check
    means the same everywhere."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Watcher:
    """`scanclean watch` in the background; its stdout lines are collected by a thread."""

    def __init__(self, cli, *args):
        self.args = [str(a) for a in args]
        cmd = cli.base() + ["watch"] + self.args
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=_default_signals)
        self.lines = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        for line in self.proc.stdout:
            if line.strip():
                with self.cond:
                    self.lines.append(json.loads(line))
                    self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, event, timeout=120):
        deadline = time.time() + timeout
        with self.cond:
            while True:
                for line in self.lines:
                    if line.get("event") == event:
                        return line
                ended = not self.thread.is_alive()
                check(not ended and time.time() < deadline, "watch printed no %s line: %r" % (event, self.lines))
                self.cond.wait(0.5)

    def finish(self, timeout=120):
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, stderr = self.proc.communicate()
            raise cli_flow.Failure("watch %s did not end: %r; stderr: %s" % (self.args, self.lines, stderr))
        self.thread.join(timeout=10)
        return code, self.proc.stderr.read()


def watch_flow(cli, session, points, work, log):
    """watch --until-version V --out F while another process erases; F equals a download."""
    info = cli.one("info", session)
    start = info["version"]
    lo, hi = cli_flow.bounds(points)
    size = [hi[i] - lo[i] for i in range(3)]
    out = os.path.join(work, "watched.ply")
    watcher = Watcher(cli, session, "--until-version", start + 3, "--out", out)
    begin = watcher.wait_for("snapshot_begin")
    end = watcher.wait_for("snapshot_end")
    check(begin["version"] == start and end["version"] == start, "snapshot at %r/%r, session at %d" % (begin, end, start))
    check(begin["points"] == info["points"] and end["points"] == info["points"], "snapshot points %r vs %d" % (end, info["points"]))

    exported = os.path.join(work, "before-watch.ply")
    cli.one("export", session, exported)
    names, rows = cli_flow.read_ply(exported)
    alive = cli_flow.xyz_of(names, rows)
    erased = []
    for k, anchor in enumerate([alive[len(alive) // 5], alive[len(alive) // 2], alive[(4 * len(alive)) // 5]]):
        shape = "box" if k % 2 == 0 else "ellipsoid"
        brush = cli_flow.away_from_ties(shape, anchor, [0.12 * s for s in size], (0.9, 0.1 * k, 0.2, -0.1), alive)
        expect = [p for p in alive if brush.inside(p)]
        r = cli.one("erase", session, "--brush", brush.spec())
        check(r["removed"] == len(expect), "erase during watch: removed %d, oracle %d" % (r["removed"], len(expect)))
        check(r["version"] == start + k + 1, "erase version %d" % r["version"])
        keep = [p for p in alive if not brush.inside(p)]
        alive = keep
        erased.append(r["removed"])
    code, stderr = watcher.finish()
    check(code == 0, "watch exited %d: %s" % (code, stderr))
    deltas = [l for l in watcher.lines if l.get("event") == "delta"]
    check([d["version"] for d in deltas] == [start + 1, start + 2, start + 3], "delta versions %r" % deltas)
    check([d["removed"] for d in deltas] == erased, "delta removed %r vs %r" % ([d["removed"] for d in deltas], erased))
    check(all(d["changed"] == 0 and d["added"] == 0 for d in deltas), "erase deltas changed/added: %r" % deltas)
    check(deltas[-1]["points"] == len(alive), "replica points %d vs %d" % (deltas[-1]["points"], len(alive)))
    last = watcher.lines[-1]
    check(last["event"] == "end" and last["reason"] == "until_version" and last["version"] == start + 3,
          "watch end line %r" % last)
    check(last["file"] == out and last["bytes"] == os.path.getsize(out), "watch end file %r" % last)

    downloaded = os.path.join(work, "downloaded.ply")
    cli.one("export", session, downloaded)
    names_w, rows_w = cli_flow.read_ply(out)
    names_d, rows_d = cli_flow.read_ply(downloaded)
    check(names_w == names_d, "watched file columns %s vs download %s" % (names_w, names_d))
    got_w, got_d = cli_flow.xyz_of(names_w, rows_w), cli_flow.xyz_of(names_d, rows_d)
    check(len(got_w) == len(got_d) == len(alive), "watched %d, downloaded %d, oracle %d" % (len(got_w), len(got_d), len(alive)))
    check(cli_flow.same_point_sets(got_w, got_d, 0.0), "watched coordinates differ from the download")
    check(sorted(rows_w) == sorted(rows_d), "watched rows (all columns) differ from the download")
    diag = sum(s * s for s in size) ** 0.5
    check(cli_flow.same_point_sets(got_w, alive, 1e-6 * diag), "watched coordinates differ from the oracle")
    log("watch: deltas %s, %d points, file equals the download" % ([d["version"] for d in deltas], len(got_w)))

    # Ctrl-C ends a watch cleanly and still writes --out.
    interrupted = os.path.join(work, "interrupted.ply")
    watcher = Watcher(cli, session, "--out", interrupted)
    watcher.wait_for("snapshot_end")
    watcher.proc.send_signal(signal.SIGINT)
    code, stderr = watcher.finish()
    check(code == 0, "interrupted watch exited %d: %s" % (code, stderr))
    last = watcher.lines[-1]
    check(last["event"] == "end" and last["reason"] == "interrupted" and last["points"] == len(alive), "end %r" % last)
    _, rows_i = cli_flow.read_ply(interrupted)
    check(sorted(rows_i) == sorted(rows_d), "interrupted watch wrote different points")

    # --from-version: the deltas after it, no snapshot.
    cli.one("undo", session)
    cli.one("redo", session)
    watcher = Watcher(cli, session, "--from-version", start + 1, "--until-version", start + 5)
    code, stderr = watcher.finish()
    check(code == 0, "watch --from-version exited %d: %s" % (code, stderr))
    events = [l["event"] for l in watcher.lines]
    check("snapshot_begin" not in events, "--from-version sent a snapshot: %r" % events)
    versions = [l["version"] for l in watcher.lines if l["event"] == "delta"]
    check(versions == [start + 2, start + 3, start + 4, start + 5], "--from-version deltas %r" % versions)
    undo = [l for l in watcher.lines if l["event"] == "delta"][2]
    check(undo["added"] == erased[-1], "undo delta %r" % undo)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--server", required=True, help="the scanclean-server binary")
    args = parser.parse_args()
    passed = 0
    with tempfile.TemporaryDirectory() as work:
        server = Server(args.server, work)
        try:
            embedded = RecordingCli(args.scanclean, os.path.join(work, "data"))
            remote = RecordingCli(args.scanclean, None, server.address)
            scan = os.path.join(work, "torus.ply")
            embedded.one("generate", scan, "--shape", "torus", "--points", 6000, "--noise", 0.002,
                         "--outliers", 0.02, "--clusters", 0.03, "--seed", 5, "--ascii")
            embedded.results.clear()
            names, rows = cli_flow.read_ply(scan)
            points = cli_flow.xyz_of(names, rows)

            # The same flow in both modes; counts against the oracle inside edit_flow.
            for cli, sub in ((embedded, "embedded"), (remote, "remote")):
                sub_dir = os.path.join(work, sub)
                os.makedirs(sub_dir)
                cli_flow.edit_flow(cli, scan, points, "torus", sub_dir, lambda m, s=sub: print("%s: %s" % (s, m)))
                cli.one("import", scan)              # unnamed: the stem, made unique
                cli.one("sessions")
                cli.one("normals", "torus", "k=12")
                cli.one("radii", "torus", "k=8", "--selection")
                cli.one("outliers", "torus", "percent=5")
                cli.one("apply", "torus", "radii", "k=6")
                # The tool's counters come back in both modes (compare_runs: the same values).
                r = cli.one("smooth", "torus")
                check(r.get("stats", {}).get("projected", 0) > 0, "%s smooth: no stats in %r" % (sub, r))
                check(all(r["stats"].get(k, 0) > 0 for k in ("h_p50", "noise", "scale_regions")),
                      "%s smooth: no chosen scale in %r" % (sub, r["stats"]))
                check(sum(r["stats"][k] for k in ("projected", "not_converged", "plane_fallback", "unchanged"))
                      == r["points"], "%s smooth: outcome counts %r do not add up to %d points" % (sub, r["stats"], r["points"]))
                cli.one("info", "torus")
                cli.one("tools")
                cli.one("delete", "torus-again")
                cli.one("sessions")
            passed += 1
            steps = compare_runs(embedded, remote)
            print("embedded and remote agree on %d commands" % steps)
            passed += 1

            sessions = remote.one("sessions")["sessions"]
            check([s["name"] for s in sessions] == ["torus", "torus-2"], "remote sessions %r" % sessions)
            r = remote.one("render", "torus", "-o", os.path.join(work, "remote.png"), "--size", "160x120")
            check(r["panels"][0]["points"] == remote.one("info", "torus")["points"], "remote render %r" % r)
            check(r["panels"][0]["covered_pixels"] > 100, "remote render drew almost nothing: %r" % r)
            passed += 1

            # The torus session was cut by the flow; watch a fresh copy.
            fresh = remote.one("import", scan, "--name", "watched")
            watch_flow(remote, fresh["session"], points, work, print)
            passed += 1

            # Errors: the gRPC code names in the embedded JSON shape, the same exit codes.
            for cli in (embedded, remote):
                cli.error("NOT_FOUND", "info", "no-such-session")
                cli.error("NOT_FOUND", "erase", "no-such-session", "--brush", "box:0,0,0,1,1,1")
                cli.error("NOT_FOUND", "export", "no-such-session", os.path.join(work, "x.ply"))
                cli.error("NOT_FOUND", "delete", "no-such-session")
                cli.error("INVALID_ARGUMENT", "erase", "torus", "--brush", "box:1,2,3")
                cli.error("INVALID_ARGUMENT", "erase", "torus", "--brush", "box:0,0,0,-1,1,1")
                cli.error("INVALID_ARGUMENT", "select", "torus", "--add", "cylinder:0,0,0,1,1,1")
                cli.error("NOT_FOUND", "import", os.path.join(work, "missing.ply"))
                cli.error("ALREADY_EXISTS", "import", scan, "--name", "torus")
                cli.error("INVALID_ARGUMENT", "apply", "torus", "frobnicate")
                before = cli.one("info", "torus")["points"]
                cli.error("INVALID_ARGUMENT", "apply", "torus", "erase")
                check(cli.one("info", "torus")["points"] == before, "erase without a scope removed points")
                empty = cli.one("import", scan, "--name", "fresh-" + ("e" if cli is embedded else "r"))
                cli.error("FAILED_PRECONDITION", "undo", empty["session"])
            remote.error("NOT_FOUND", "watch", "no-such-session")
            remote.error("INVALID_ARGUMENT", "watch", "torus", "--from-version", 999999)
            remote.error("INVALID_ARGUMENT", "watch", "torus", "--from-version", 1, "--out", os.path.join(work, "w.ply"))
            embedded.error("FAILED_PRECONDITION", "watch", "torus")
            passed += 1
        finally:
            code = server.stop()
        check(code == 0, "scanclean-server exited %s on SIGTERM" % code)
        # No server: UNAVAILABLE.
        remote.error("UNAVAILABLE", "sessions")
        passed += 1
    print("cli_remote: %d passed, 0 failed" % passed)


if __name__ == "__main__":
    cli_flow.main_wrapper(main)
