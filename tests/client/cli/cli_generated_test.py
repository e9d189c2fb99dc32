#!/usr/bin/env python3
"""The command line on a generated scan: the edit flow (as on the real scan), the one-shot
`clean` pipeline, `render`, `generate --preset demo`, and the JSON errors."""

import argparse
import os
import struct
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_flow  # noqa: E402
from cli_flow import check  # noqa: E402


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    check(head[:8] == b"\x89PNG\r\n\x1a\n", "%s is not a PNG" % path)
    check(head[12:16] == b"IHDR", "%s has no IHDR first" % path)
    return struct.unpack(">II", head[16:24])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    args = parser.parse_args()
    passed = 0
    with tempfile.TemporaryDirectory() as work:
        cli = cli_flow.Cli(args.scanclean, os.path.join(work, "data"))
        scan = os.path.join(work, "torus.ply")
        g = cli.one("generate", scan, "--shape", "torus", "--points", 6000, "--noise", 0.002,
                    "--outliers", 0.02, "--clusters", 0.03, "--seed", 5, "--ascii")
        check(g["points"] == 6000 + 120 + 180, "generate: %r" % g)
        names, rows = cli_flow.read_ply(scan)
        check("label" in names and "red" in names, "generated file columns: %s" % names)
        points = cli_flow.xyz_of(names, rows)
        labels = [r[names.index("label")] for r in rows]
        check(labels.count(1) == 120 and labels.count(2) == 180, "labels in the file")

        # Same seed, same bytes.
        again = os.path.join(work, "torus-again.ply")
        cli.one("generate", again, "--shape", "torus", "--points", 6000, "--noise", 0.002,
                "--outliers", 0.02, "--clusters", 0.03, "--seed", 5, "--ascii")
        check(open(scan, "rb").read() == open(again, "rb").read(), "generate is not deterministic")
        passed += 1

        session, alive = cli_flow.edit_flow(cli, scan, points, "torus", work, print)
        passed += 1

        # Sessions and delete.
        listed = cli.one("sessions")
        check(any(s["session"] == session for s in listed["sessions"]), "sessions: %r" % listed)
        d = cli.one("delete", "torus-again")
        check(d["deleted"] == "torus-again", "delete: %r" % d)
        listed = cli.one("sessions")
        check(all(s["name"] != "torus-again" for s in listed["sessions"]), "delete did not delete")
        passed += 1

        # normals, radii and the tool list.
        r = cli.one("normals", session, "k=12")
        check(r["changed"] == len(alive), "normals: %r" % r)
        r = cli.one("radii", session, "k=8", "--selection")
        check(r["changed"] == 0, "radii on an empty selection: %r" % r)
        r = cli.one("radii", session)
        check(r["changed"] == len(alive), "radii: %r" % r)
        info = cli.one("info", session)
        check(info["has_normals"] and info["has_radii"], "info: %r" % info)
        tools = cli.one("tools")
        check({"erase", "normals", "radii"} <= {t["name"] for t in tools["tools"]}, "tools: %r" % tools)
        passed += 1

        # clean: file to file, one line per step and one for the write.
        box = cli_flow.away_from_ties("box", points[100], [0.4, 0.4, 0.3], (0.9, 0.1, 0.2, 0.3), points)
        inside = [i for i in range(len(points)) if box.inside(points[i])]
        check(0 < len(inside) < len(points), "clean brush holds %d" % len(inside))
        cleaned = os.path.join(work, "cleaned.ply")
        _, lines = cli.run("clean", scan, cleaned, "--step", "erase brush=" + box.spec(),
                           "--step", "normals k=10", "--step", "radii")
        check(len(lines) == 4, "clean printed %r" % lines)
        check(lines[0]["step"] == 1 and lines[0]["tool"] == "erase" and lines[0]["removed"] == len(inside),
              "clean erase: %r (oracle %d)" % (lines[0], len(inside)))
        check(lines[1]["changed"] == len(points) - len(inside), "clean normals: %r" % lines[1])
        check(lines[3]["points"] == len(points) - len(inside) and lines[3]["file"] == cleaned, "clean write: %r" % lines[3])
        names_c, rows_c = cli_flow.read_ply(cleaned)
        check(len(rows_c) == len(points) - len(inside), "cleaned file has %d rows" % len(rows_c))
        check({"nx", "label"} <= set(names_c), "cleaned file columns: %s" % names_c)
        removed = set(inside)
        expect_labels = sorted(labels[i] for i in range(len(points)) if i not in removed)
        check(sorted(r[names_c.index("label")] for r in rows_c) == expect_labels, "labels did not survive clean")
        cli.error("INVALID_ARGUMENT", "clean", scan, cleaned, "--step", "frobnicate k=3")
        cli.error("INVALID_ARGUMENT", "clean", scan, cleaned, "--step", "normals q=3")
        passed += 1

        # render: one panel, then before/after.
        png = os.path.join(work, "one.png")
        r = cli.one("render", session, "-o", png, "--size", "320x240", "--view", "iso")
        check(png_size(png) == (320, 240) and r["width"] == 320, "render size: %r" % (png_size(png),))
        check(r["panels"][0]["covered_pixels"] > 1000, "render drew almost nothing: %r" % r)
        png2 = os.path.join(work, "two.png")
        r = cli.one("render", scan, "--compare", session, "-o", png2, "--size", "200x150",
                    "--color-by", "label", "--captions", "before,after")
        w, h = png_size(png2)
        check(w == 3 * 8 + 2 * 200 and h > 150, "compare size %dx%d" % (w, h))
        cli.one("render", scan, "-o", png, "--color-by", "attribute:label", "--size", "64x48", "--view", "30,20")
        cli.error("INVALID_ARGUMENT", "render", scan, "-o", png, "--color-by", "attribute:nope")
        cli.error("INVALID_ARGUMENT", "render", scan, "-o", png, "--view", "sideways")
        passed += 1

        # The demo preset names the box its junk is in.
        demo = os.path.join(work, "demo.ply")
        g = cli.one("generate", demo, "--preset", "demo")
        check(g["junk_brush"].startswith("box:") and g["clustered_outliers"] >= 3000, "demo: %r" % g)
        imported = cli.one("import", demo)
        r = cli.one("erase", imported["session"], "--brush", g["junk_brush"])
        check(r["removed"] >= 3000, "demo junk erase: %r" % r)
        passed += 1

        # fill-holes (paper 5.7): a cap erased from a sphere and filled again, as a clean step and
        # in a session (brush scope, undo).
        ball = os.path.join(work, "ball.ply")
        cli.one("generate", ball, "--shape", "sphere", "--points", 8000, "--seed", 3)
        _, ball_rows = cli_flow.read_ply(ball)
        holey = os.path.join(work, "holey.ply")
        cap = "ellipsoid:0,0,1,0.3,0.3,0.3"
        _, lines = cli.run("clean", ball, holey, "--step", "erase brush=" + cap)
        cut = lines[0]["removed"]
        check(cut > 100, "fill-holes: the cap held %d points" % cut)
        filled = os.path.join(work, "filled.ply")
        _, lines = cli.run("clean", holey, filled, "--step", "fill-holes")
        check(lines[0]["tool"] == "fill-holes" and lines[0]["added"] > cut // 2,
              "clean fill-holes: %r (cut %d)" % (lines[0], cut))
        _, filled_rows = cli_flow.read_ply(filled)
        check(len(filled_rows) == len(ball_rows) - cut + lines[0]["added"], "filled file rows")
        holey_session = cli.one("import", holey)["session"]
        elsewhere = cli.one("fill-holes", holey_session, "--brush", "box:0,0,-1,0.2,0.2,0.2")
        check(elsewhere["added"] == 0, "fill-holes outside the hole: %r" % elsewhere)
        r = cli.one("fill-holes", holey_session, "--brush", "box:0,0,1,0.5,0.5,0.5")
        check(r["added"] > cut // 2 and r["version"] == 1, "fill-holes in a brush around the hole: %r" % r)
        cli.one("undo", holey_session)
        check(cli.one("info", holey_session)["points"] == len(ball_rows) - cut, "undo fill-holes")
        cli.error("INVALID_ARGUMENT", "fill-holes", holey_session, "max_size=0")
        passed += 1

        # Errors.
        cli.error("NOT_FOUND", "info", "no-such-session")
        cli.error("NOT_FOUND", "erase", "no-such-session", "--brush", "box:0,0,0,1,1,1")
        cli.error("INVALID_ARGUMENT", "erase", session, "--brush", "box:1,2,3")
        cli.error("INVALID_ARGUMENT", "erase", session, "--brush", "box:0,0,0,-1,1,1")
        # An eraser without a scope refuses instead of emptying the session, on every path.
        before = cli.one("info", session)["points"]
        for args in (["erase", session], ["apply", session, "erase"]):
            e = cli.error("INVALID_ARGUMENT", *args)
            check("scope=all" in e["message"], "erase without a scope: %r" % e)
        cli.error("INVALID_ARGUMENT", "clean", scan, os.path.join(work, "x.ply"), "--step", "erase")
        check(cli.one("info", session)["points"] == before, "erase without a scope removed points")
        cli.error("INVALID_ARGUMENT", "spray", session)
        cli.error("INVALID_ARGUMENT", "select", session, "--add", "cylinder:0,0,0,1,1,1")
        cli.error("NOT_FOUND", "import", os.path.join(work, "missing.ply"))
        cli.error("INVALID_ARGUMENT", "normals", session, "k")
        cli.error("INVALID_ARGUMENT", "frobnicate")
        passed += 1
    print("cli_generated: %d passed, 0 failed" % passed)


if __name__ == "__main__":
    cli_flow.main_wrapper(main)
