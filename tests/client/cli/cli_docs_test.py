#!/usr/bin/env python3
"""Every command shown in README.md and docs/**/*.md runs as written.

What counts as a command (the same rules a reader follows):
  - in a ```sh block, every line (a trailing backslash continues it; `# ...` is a comment),
    with the lines that complete it: a here-document to its delimiter, a loop to its `done`,
    a pipe that ends the line to the next one (what bash needs to parse it whole);
  - in a block without a language, each line that starts with "$ "; the lines after it, up to
    the next "$ ", are its output;
  - ```text, ```json and other languages are not commands.

How they run: the commands of one markdown file run in order in one bash session (so an
`export` or a server started with `&` carries over to the next block), with `set -e`, in a
fresh scratch directory that holds what the documents name:
  - `scanclean` and `scanclean-server` on PATH, and as build/client/cli/scanclean and
    build/server/scanclean-server;
  - scan.ply (bun000.ply), raw.pcd and in.pcd (table_scene_mug_stereo_textured.pcd) and
    scans/ (../shared/data/scans); without the shared scans, generated stand-ins of the same
    names, so the commands still run;
  - `bash scripts/...` runs with SCANCLEAN_DRY_RUN=1: each documented script then prints the
    steps it would take and stops before installing, building or running for minutes (see
    the head of each script; a script that ignored it would fail here, with no build tree in
    the scratch directory);
  - the evaluation programs (build-release/tests/bench/outlier_eval, mls_eval, fill_eval, here
    the ones of the tested build) run with SCANCLEAN_DRY_RUN=1 too: they read and check their
    arguments (flags, modes, sections, values) and stop before evaluating for hours
    (tests/bench/dry_run.h);
  - scanclean-viewer on PATH and as build/client/viewer/scanclean-viewer; an interactive viewer
    (no --script) opens on the test's own Xvfb display, in the background: it must still run
    three seconds later, and is closed at the end of the file;
  - the example port 50051 becomes a free port; a command that starts scanclean-server in the
    foreground runs in the background instead; the test waits for every server it starts to
    listen, and at the end of the file stops every background job (a `watch` writes its
    --out file on SIGTERM).
Output shown after a "$ " command that parses as one JSON object must have the keys the
command prints, and (with the real scans) the same integers and strings, except ids, times
and file sizes that depend on the run.
"""

import argparse
import glob
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from cli_flow import Failure, check  # noqa: E402

BENCH_DIR = "build-release/tests/bench"
EVALUATIONS = ("outlier_eval", "mls_eval", "fill_eval")
NOT_COMPARED = {"session", "ms", "read_ms", "total_ms", "render_ms", "bytes", "id"}


def blocks(path):
    """(language, [lines]) of every fenced block."""
    out, lang, body = [], None, None
    for line in open(path, encoding="utf-8").read().splitlines():
        fence = re.match(r"^\s*```(\S*)\s*$", line)
        if fence and body is None:
            lang, body = fence.group(1), []
        elif fence:
            out.append((lang, body))
            body = None
        elif body is not None:
            body.append(line)
    return out


def complete(text):
    """Whether `text` is one whole shell command (bash parses it without running it)."""
    return subprocess.run(["bash", "-n", "-c", text], capture_output=True).returncode == 0


def commands_of(path):
    """[(command, [documented output lines])] in document order."""
    out = []
    for lang, body in blocks(path):
        if lang == "sh":
            pending, heredoc = "", None
            for line in body:
                text = line if heredoc is not None else line.strip()
                if heredoc is not None:  # a here-document's lines, verbatim, to its delimiter
                    pending += text + "\n"
                    if text.strip() == heredoc:
                        heredoc = None
                        out.append((pending.rstrip("\n"), []))
                        pending = ""
                    continue
                if not text:
                    continue
                if text.startswith("$ "):
                    text = text[2:]
                if text.endswith("\\"):
                    pending += text[:-1] + " "
                    continue
                pending += text
                opened = re.search(r"<<-?\s*'?\"?(\w+)'?\"?", text)
                if opened:
                    heredoc = opened.group(1)
                    pending += "\n"
                    continue
                if not complete(pending):  # a loop, a pipe at the line's end, ...
                    pending += "\n"
                    continue
                out.append((pending, []))
                pending = ""
            check(not pending, "%s: a ```sh block ends inside a command: %r" % (path, pending))
        elif lang == "":
            pending = None
            first = len(out)  # output lines belong to a command of this block
            for line in body:
                text = line.strip()
                if text.startswith("$ "):
                    pending = text[2:]
                elif pending is not None and pending.endswith("\\"):
                    pending = pending[:-1] + " " + text
                else:
                    if pending is not None:
                        out.append((pending, []))
                        pending = None
                    if len(out) > first and text:
                        out[-1][1].append(text)
                    continue
                if not pending.endswith("\\"):
                    out.append((pending, []))
                    pending = None
            if pending is not None:
                out.append((pending, []))
    return out


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shell_line(command, port):
    """The bash for one documented command."""
    command = command.replace("50051", str(port))
    words = command.split()
    starts_server = any(w.endswith("scanclean-server") for w in words[:1])
    if starts_server and not command.rstrip().endswith("&"):
        command = command.split(" #")[0] + " &"
    if starts_server:
        port_of = re.search(r"--listen \S+:(\d+)", command)
        wait = port_of.group(1) if port_of and port_of.group(1) != "0" else ""
        return "%s\nSERVERS+=\" $!\"\n%s" % (command, "wait_for_port %s" % wait if wait else "")
    if words and words[0] == "bash" and len(words) > 1 and words[1].startswith("scripts/"):
        return "SCANCLEAN_DRY_RUN=1 " + command
    if words and words[0].startswith(BENCH_DIR + "/"):
        return "SCANCLEAN_DRY_RUN=1 " + command
    if words and words[0].endswith("scanclean-viewer") and "--script" not in words:
        # An interactive viewer: its window opens on the test's Xvfb display, it must still be
        # running a few seconds later (joined or opened), and it is closed at the end.
        return "%s &\nwait_alive $!" % command.split(" #")[0]
    return command


PRELUDE = r"""
set -euo pipefail
SERVERS=""
wait_for_port() {
  for _ in $(seq 1 200); do
    (exec 3<>/dev/tcp/127.0.0.1/$1) 2>/dev/null && return 0
    sleep 0.05
  done
  echo "docs test: no server on port $1" >&2
  return 1
}
wait_alive() {
  sleep 3
  kill -0 "$1" 2>/dev/null && return 0
  wait "$1" && status=0 || status=$?
  echo "docs test: the viewer exited with status $status" >&2
  return 1
}
finish() {
  for job in $(jobs -p); do kill -TERM "$job" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap finish EXIT
"""


def prepare_scratch(work, args, real):
    bin_dir = os.path.join(work, "bin")
    os.makedirs(bin_dir)
    for name, target in (("scanclean", args.scanclean), ("scanclean-server", args.server),
                         ("scanclean-viewer", args.viewer)):
        os.symlink(target, os.path.join(bin_dir, name))
    os.makedirs(os.path.join(work, "build", "client", "viewer"))
    os.symlink(args.viewer, os.path.join(work, "build", "client", "viewer", "scanclean-viewer"))
    os.makedirs(os.path.join(work, "build", "client", "cli"))
    os.makedirs(os.path.join(work, "build", "server"))
    os.symlink(args.scanclean, os.path.join(work, "build", "client", "cli", "scanclean"))
    os.symlink(args.server, os.path.join(work, "build", "server", "scanclean-server"))
    os.symlink(os.path.join(args.repo, "scripts"), os.path.join(work, "scripts"))
    os.makedirs(os.path.join(work, "docs", "images"))  # pictures the pages show how to remake
    os.makedirs(os.path.join(work, BENCH_DIR))
    for name in EVALUATIONS:
        os.symlink(os.path.join(args.bench, name), os.path.join(work, BENCH_DIR, name))
    scans = os.path.join(args.shared, "data", "scans")
    if real:
        os.symlink(scans, os.path.join(work, "scans"))
        os.symlink(os.path.join(scans, "bun000.ply"), os.path.join(work, "scan.ply"))
        for name in ("raw.pcd", "in.pcd"):
            os.symlink(os.path.join(scans, "table_scene_mug_stereo_textured.pcd"),
                       os.path.join(work, name))
        return
    # Stand-ins: a sphere where the bunny is (0.1 m across at y = 0.1), a plate 1 m ahead.
    os.makedirs(os.path.join(work, "scans"))
    run = lambda *a: subprocess.run([args.scanclean, "--json"] + list(a), check=True,
                                    capture_output=True, timeout=600)
    run("generate", os.path.join(work, "scans", "bun000.ply"), "--shape", "sphere", "--size",
        "0.05", "--center", "-0.02,0.11,0.02", "--points", "20000", "--ascii")
    shutil.copy(os.path.join(work, "scans", "bun000.ply"), os.path.join(work, "scan.ply"))
    for name in ("raw.pcd", "in.pcd"):
        run("generate", os.path.join(work, name), "--shape", "heightfield", "--size", "0.5",
            "--center", "0,0,1", "--points", "20000")


def compare_output(command, documented, printed, real):
    """Documented JSON lines against the printed ones, in order, where both are whole objects."""
    shown = []
    for line in documented:
        try:
            obj = json.loads(line)
        except ValueError:
            # Output is one JSON object per line, or marked as shortened with "...".
            check("..." in line or not line.lstrip().startswith(("{", '"')),
                  "%s: output line is neither one JSON object nor shortened: %s" % (command, line))
            continue
        if isinstance(obj, dict):
            shown.append(obj)
    if not shown:
        return 0
    got = [json.loads(line) for line in printed if line.startswith("{")]
    check(len(got) >= len(shown), "%s: printed %d JSON lines, the docs show %d" %
          (command, len(got), len(shown)))
    for want, have in zip(shown, got):
        check(set(want) == set(have), "%s: the docs show keys %s, it prints %s" %
              (command, sorted(want), sorted(have)))
        if not real:
            continue
        for key, value in want.items():
            if key in NOT_COMPARED or isinstance(value, float) or isinstance(value, (dict, list)):
                continue
            if key == "event":
                continue
            check(have[key] == value, "%s: the docs show %s=%r, it prints %r" %
                  (command, key, value, have[key]))
    return len(shown)


def run_file(md, args, real, display):
    commands = commands_of(md)
    if not commands:
        return 0, 0
    with tempfile.TemporaryDirectory() as work:
        prepare_scratch(work, args, real)
        port = free_port()
        marks = []
        script = [PRELUDE]
        for i, (command, _) in enumerate(commands):
            marks.append("@@docs-command %d@@" % i)
            script.append("echo '%s'" % marks[-1])
            script.append(shell_line(command, port))
        env = dict(os.environ)
        env["PATH"] = os.path.join(work, "bin") + os.pathsep + env.get("PATH", "")
        env["DISPLAY"] = display.display
        env.pop("SCANCLEAN_SERVER", None)
        env.pop("SCANCLEAN_DATA_DIR", None)
        proc = subprocess.run(["bash", "-c", "\n".join(script)], cwd=work, env=env,
                              capture_output=True, text=True, timeout=600)
        per_command = {}
        current = None
        for line in proc.stdout.splitlines():
            m = re.match(r"^@@docs-command (\d+)@@$", line)
            if m:
                current = int(m.group(1))
                per_command[current] = []
            elif current is not None:
                per_command[current].append(line)
        ran = len(per_command)
        if proc.returncode != 0:
            failed = commands[max(ran - 1, 0)][0]
            raise Failure("%s: `%s` failed (exit %d)\nstdout: %s\nstderr: %s" %
                          (os.path.relpath(md, args.repo), failed, proc.returncode,
                           "\n".join(per_command.get(ran - 1, []))[-2000:], proc.stderr[-3000:]))
        check(ran == len(commands), "%s: ran %d of %d commands" % (md, ran, len(commands)))
        if args.show:
            for i, (command, _) in enumerate(commands):
                print("$ %s" % command)
                for line in per_command.get(i, []):
                    print(line)
        shown = 0
        for i, (command, documented) in enumerate(commands):
            shown += compare_output(command, documented, per_command.get(i, []), real)
        return len(commands), shown


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--server", required=True)
    parser.add_argument("--repo", required=True)
    parser.add_argument("--bench", required=True, help="the directory of the built evaluations")
    parser.add_argument("--viewer", required=True)
    parser.add_argument("--shared", required=True)
    parser.add_argument("--only", help="one markdown file (relative to the repo)")
    parser.add_argument("--show", action="store_true",
                        help="print what each command printed (to update a page's examples)")
    args = parser.parse_args()
    args.scanclean = os.path.abspath(args.scanclean)
    args.server = os.path.abspath(args.server)
    args.repo = os.path.abspath(args.repo)
    args.shared = os.path.abspath(args.shared)
    args.viewer = os.path.abspath(args.viewer)
    args.bench = os.path.abspath(args.bench)
    real = os.path.exists(os.path.join(args.shared, "data", "scans", "bun000.ply"))
    files = [os.path.join(args.repo, "README.md")] + sorted(
        glob.glob(os.path.join(args.repo, "docs", "**", "*.md"), recursive=True))
    if args.only:
        files = [os.path.join(args.repo, args.only)]
    total = outputs = 0
    display = start_display()
    try:
        for md in files:
            n, shown = run_file(md, args, real, display)
            if n:
                print("%s: %d commands ran, %d outputs compared" %
                      (os.path.relpath(md, args.repo), n, shown))
            total += n
            outputs += shown
    finally:
        display.terminate()
        display.wait()
    print("cli_docs: %d commands in %d files ran as written (%s scans)" %
          (total, len(files), "real" if real else "stand-in"))


def start_display():
    """An Xvfb server for the documented interactive viewers; DISPLAY is set on it."""
    check(shutil.which("Xvfb") is not None,
          "Xvfb is needed for the viewer's documented commands (scripts/bootstrap.sh installs it)")
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x800x24",
                             "-nolisten", "tcp"], pass_fds=(write_fd,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    with os.fdopen(read_fd) as r:
        number = r.readline().strip()
    check(number.isdigit(), "Xvfb did not start")
    proc.display = ":" + number
    return proc


if __name__ == "__main__":
    try:
        main()
    except Failure as e:
        print("FAILED: %s" % e)
        sys.exit(1)
