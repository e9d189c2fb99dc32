#!/usr/bin/env python3
"""What a new user meets first: inputs that are not point files, output paths that cannot be
written, exit codes, the JSON keys every command shares, the progress bar on a terminal, and
files from one format that the readers (ours and others') accept.

Standard library only; generated scans, so it runs without the shared data.
"""

import argparse
import json
import os
import pty
import select
import struct
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_flow  # noqa: E402
from cli_flow import check  # noqa: E402


def run_raw(binary, *args, env=None):
    return subprocess.run([binary] + [str(a) for a in args], capture_output=True, text=True,
                          timeout=600, env=env)


def inputs_that_are_not_point_files(cli, work):
    """A directory, empty files, an unknown extension: exit 2 and a message that says which."""
    os.makedirs(os.path.join(work, "adir"))
    e = cli.error("INVALID_ARGUMENT", "import", os.path.join(work, "adir"))
    check("is a directory" in e["message"], "directory: %r" % e)
    for name in ("empty.ply", "empty.xyz", "empty.pcd"):
        path = os.path.join(work, name)
        open(path, "w").close()
        e = cli.error("INVALID_ARGUMENT", "import", path)
        check("empty" in e["message"], "%s: %r" % (name, e))
    with open(os.path.join(work, "points.foo"), "w") as f:
        f.write("1 2 3\n")
    e = cli.error("INVALID_ARGUMENT", "import", os.path.join(work, "points.foo"))
    check("unknown extension '.foo'" in e["message"], "unknown extension: %r" % e)
    with open(os.path.join(work, "header.xyz"), "w") as f:
        f.write("x y z\n")
    proc, lines = cli.run("import", os.path.join(work, "header.xyz"))
    check(lines[0]["points"] == 0 and "no points" in " ".join(lines[0].get("warnings", [])),
          "header-only file: %r" % lines)
    check("warning" in proc.stderr, "no warning on stderr: %r" % proc.stderr)


def trailing_data_is_a_warning(cli, scan, work):
    longer = os.path.join(work, "longer.ply")
    with open(scan, "rb") as f, open(longer, "wb") as out:
        out.write(f.read() + b"\0" * 64)
    proc, lines = cli.run("import", longer, "--name", "longer")
    warnings = lines[0].get("warnings", [])
    check(len(warnings) == 1 and "64 bytes after the last element" in warnings[0],
          "trailing data: %r" % lines)
    check("scanclean: warning: " in proc.stderr, "no warning on stderr: %r" % proc.stderr)


def outputs_that_cannot_be_written(cli, binary, work):
    """The same code and exit status from every command that writes, with the system's reason,
    found before any work is done."""
    missing = os.path.join(work, "no-such-dir")
    for args in (("export", "demo", os.path.join(missing, "x.ply")),
                 ("render", "demo", "-o", os.path.join(missing, "x.png")),
                 ("classify", "demo", "--out", os.path.join(missing, "x.ply")),
                 ("generate", os.path.join(missing, "x.ply"))):
        e = cli.error("NOT_FOUND", *args)
        check("No such file or directory" in e["message"], "%s: %r" % (args[0], e))
        proc = run_raw(binary, "--data-dir", cli.data_dir, *args)
        check(proc.returncode == 1, "%s exit %d" % (args[0], proc.returncode))
    proc, lines = cli.run("clean", os.path.join(work, "demo.ply"), os.path.join(missing, "x.ply"),
                          "--step", "normals k=16", "--step", "radii", expect_ok=False)
    check(len(lines) == 1 and lines[0]["error"]["code"] == "NOT_FOUND",
          "clean ran its steps before finding the output directory missing: %r" % lines)
    e = cli.error("INVALID_ARGUMENT", "render", "demo", "-o", os.path.join(work, "x.jpg"))
    check(".png" in e["message"], "render -o x.jpg: %r" % e)
    check(not os.path.exists(os.path.join(work, "x.jpg")), "render wrote x.jpg")


def keys_every_command_shares(cli, work):
    listed = cli.one("sessions")
    check(all("session" in s and "id" not in s for s in listed["sessions"]), "sessions: %r" % listed)
    e = cli.one("erase", "demo", "--brush", "box:1.9,-1.9,1.5,0.45,0.45,0.35")
    x = cli.one("export", "demo", os.path.join(work, "v1.ply"))
    check(x["version"] == e["version"] == 1, "export version: %r" % x)
    s = cli.one("select", "demo", "--add", "box:0,0,0,1,1,1")
    check(s["version"] == 1, "select version: %r" % s)
    sm = cli.one("smooth", "demo", "--brush", "box:0,0,2.4,0.3,0.3,0.3")
    check(sm["stats"] and all(isinstance(v, int) for v in sm["stats"].values()),
          "smooth counts are not integers: %r" % sm["stats"])
    for brush, expect_vicinity in (("box:0,0,2.4,0.3,0.3,0.3", True), ("box:40,40,40,1,1,1", False)):
        sp = cli.one("spray", "demo", "--brush", brush)
        st = sp.get("stats", {})
        check({"vicinity", "candidates", "covered", "added"} <= set(st), "spray stats: %r" % sp)
        check((st["vicinity"] > 0) == expect_vicinity, "spray vicinity in %s: %r" % (brush, st))
    e = cli.error("ALREADY_EXISTS", "import", os.path.join(work, "demo.ply"), "--name", "demo")
    info = cli.one("info", "demo")
    check(info["session"] in e["message"], "ALREADY_EXISTS does not name the session: %r" % e)


def classify_rows_follow_export_order(cli, work):
    brush = "box:0,0,1,2.5,2.5,1.5"
    out = os.path.join(work, "scores.ply")
    cli.one("classify", "demo", "k=16", "--brush", brush, "--out", out, "--ascii")
    full = os.path.join(work, "full.ply")
    cli.one("export", "demo", full, "--ascii")
    names, rows = cli_flow.read_ply(out)
    fnames, frows = cli_flow.read_ply(full)
    scored = cli_flow.xyz_of(names, rows)
    exported = cli_flow.xyz_of(fnames, frows)
    inside = set(scored)
    check(len(inside) == len(scored), "duplicate positions in the scored file")
    in_export_order = [p for p in exported if p in inside]
    check(in_export_order == scored, "classify --out rows are not in export (id) order")


def version_and_help(binary):
    proc = run_raw(binary, "--version")
    check(proc.returncode == 0 and proc.stdout.startswith("scanclean "), "--version: %r" % proc)
    proc = run_raw(binary, "--json", "--version")
    check(json.loads(proc.stdout)["version"], "--json --version: %r" % proc.stdout)
    proc = run_raw(binary)
    check(proc.returncode == 2, "plain scanclean exit %d" % proc.returncode)
    check("Subcommands:" in proc.stderr and "import" in proc.stderr, "no help: %r" % proc.stderr)


def read_only_commands_leave_no_data_dir(binary, work):
    data = os.path.join(work, "never-created")
    proc = run_raw(binary, "--json", "--data-dir", data, "sessions")
    check(proc.returncode == 0 and json.loads(proc.stdout)["sessions"] == [], "sessions: %r" % proc)
    proc = run_raw(binary, "--json", "--data-dir", data, "info", "nope")
    check(proc.returncode == 1 and "NOT_FOUND" in proc.stdout, "info: %r" % proc)
    check(not os.path.exists(data), "a read-only command created the data dir")


def progress_is_erased_before_the_result(binary, scan, work):
    """On a terminal the bar is drawn on stderr; the result line must start on a clean line."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([binary, "--data-dir", os.path.join(work, "tty-data"), "import", scan,
                             "--name", "tty"], stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    out = b""
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    proc.wait(timeout=60)
    os.close(master)
    text = out.decode("utf-8", "replace")
    at = text.find("imported ")
    check(at >= 0, "no result line on the terminal: %r" % text)
    drawn = text[:at]
    last = drawn.rsplit("\r", 1)[-1] if "\r" in drawn else drawn
    check(last.strip() == "", "the result line follows an unerased progress bar: %r" % text[-300:])


def las_exports_keep_points_apart(cli, work):
    """A LAS export of float data picks its scale from the spacing and says so; a PLY written
    from the LAS session reads back (16-bit colour once, as ushort)."""
    x = cli.one("export", "demo", os.path.join(work, "demo.las"))
    check(x["las"]["from_source"] is False and x["las"]["merged_positions"] == 0, "las: %r" % x)
    check(x["las"]["scale"][0] <= 1e-5, "scale %r for a 0.016 spacing" % x["las"]["scale"])
    cli.one("import", os.path.join(work, "demo.las"), "--name", "fromlas")
    ply = os.path.join(work, "fromlas.ply")
    cli.one("export", "fromlas", ply)
    names, _ = cli_flow.read_ply(ply)
    check(len(names) == len(set(names)), "duplicate PLY properties: %s" % names)
    back = cli.one("import", ply, "--name", "fromlas-ply")
    check(back["points"] == x["points"], "PLY from LAS: %r" % back)
    info = cli.one("info", "fromlas-ply")
    types = {a["name"]: a["type"] for a in info["attributes"]}
    check(types.get("red") == "uint16" and info["has_colors"], "schema after PLY: %r" % info)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    args = parser.parse_args()
    checks = 0
    with tempfile.TemporaryDirectory() as work:
        cli = cli_flow.Cli(args.scanclean, os.path.join(work, "data"))
        demo = os.path.join(work, "demo.ply")
        cli.one("generate", demo, "--preset", "demo")
        cli.one("import", demo, "--name", "demo")
        for step in (lambda: inputs_that_are_not_point_files(cli, work),
                     lambda: trailing_data_is_a_warning(cli, demo, work),
                     lambda: outputs_that_cannot_be_written(cli, args.scanclean, work),
                     lambda: keys_every_command_shares(cli, work),
                     lambda: classify_rows_follow_export_order(cli, work),
                     lambda: version_and_help(args.scanclean),
                     lambda: read_only_commands_leave_no_data_dir(args.scanclean, work),
                     lambda: progress_is_erased_before_the_result(args.scanclean, demo, work),
                     lambda: las_exports_keep_points_apart(cli, work)):
            step()
            checks += 1
    print("cli_new_user: %d passed, 0 failed" % checks)


if __name__ == "__main__":
    cli_flow.main_wrapper(main)
