#!/usr/bin/env python3
"""`scanclean classify` embedded and remote (--server) against a real scanclean-server.

Both modes score the same generated file: the JSON line, the --out file's outlier_* attributes
(range, the max combination of the defaults, the cut count), brush scopes against the brute
force oracle, percent cuts, the server's score cache on a second classification, the removal
that follows, rendering the file by its score, and the error codes. The two modes must write the
same points with scores that agree to the wire's 16-bit quantisation.
"""

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_flow  # noqa: E402
from cli_flow import check  # noqa: E402
from cli_remote_test import RecordingCli, Server  # noqa: E402

ATTRIBUTES = ["outlier_plane", "outlier_miniball", "outlier_reciprocity", "outlier_statistical",
              "outlier_score"]
QUANTUM = 1.0 / 65535.0
# Explicit weights (whatever the defaults): the combined score is max(plane, statistical).
WEIGHTS = ["w_plane=1", "w_miniball=0", "w_reciprocity=0", "w_statistical=1", "mode=max"]


def scored_rows(path):
    """{(x, y, z): (plane, miniball, reciprocity, statistical, score)} of a classify --out PLY."""
    names, rows = cli_flow.read_ply(path)
    for a in ATTRIBUTES:
        check(a in names, "%s: no %s property in %r" % (path, a, names))
    ix = [names.index(c) for c in ("x", "y", "z")]
    ia = [names.index(a) for a in ATTRIBUTES]
    out = {}
    for r in rows:
        out[tuple(r[i] for i in ix)] = tuple(r[i] for i in ia)
    check(len(out) == len(rows), "%s: duplicate positions" % path)
    return out


def check_scores(scores, line, tol, what):
    check(line["points"] == len(scores), "%s: %d points reported, %d in the file" % (what, line["points"], len(scores)))
    for p, s in scores.items():
        check(all(0.0 <= v <= 1.0 for v in s), "%s: score out of [0, 1] at %r: %r" % (what, p, s))
        # WEIGHTS: mode=max over w_plane = w_statistical = 1 (miniball, reciprocity off).
        check(abs(s[4] - max(s[0], s[3])) <= tol, "%s: combined %r is not max(plane, statistical)" % (what, s))
    over = sum(1 for s in scores.values() if s[4] > 0.85 + tol)
    maybe = sum(1 for s in scores.values() if s[4] > 0.85 - tol)
    check(over <= line["would_remove"] <= maybe,
          "%s: would_remove %d, the file has %d..%d scores above 0.85" % (what, line["would_remove"], over, maybe))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--server", required=True, help="the scanclean-server binary")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work:
        server = Server(args.server, work)
        try:
            embedded = RecordingCli(args.scanclean, os.path.join(work, "data"))
            remote = RecordingCli(args.scanclean, None, server.address)
            scan = os.path.join(work, "torus.ply")
            embedded.one("generate", scan, "--shape", "torus", "--points", 8000, "--noise", 0.002,
                         "--outliers", 0.03, "--clusters", 0.02, "--seed", 11)
            names, rows = cli_flow.read_ply(scan)
            points = cli_flow.xyz_of(names, rows)
            lo, hi = cli_flow.bounds(points)
            size = [hi[i] - lo[i] for i in range(3)]
            brush = cli_flow.away_from_ties("ellipsoid", points[len(points) // 4], [0.25 * s for s in size],
                                            (1.0, 0.0, 0.0, 0.0), points)
            in_brush = sum(1 for p in points if brush.inside(p))
            check(in_brush > 200, "the brush holds only %d points" % in_brush)

            files = {}
            for cli, mode in ((embedded, "embedded"), (remote, "remote")):
                tol = 1e-6 if cli is embedded else QUANTUM
                session = cli.one("import", scan, "--name", "scan")["session"]
                out = os.path.join(work, "%s.ply" % mode)
                line = cli.one("classify", "scan", "k=12", *WEIGHTS, "--out", out)
                check(sorted(line.keys()) == ["cached", "file", "format", "ms", "points", "session", "stats",
                                              "version", "would_remove"],
                      "%s: classify keys %r" % (mode, sorted(line)))
                check(line["session"] == session and line["version"] == 0, "%s: classify %r" % (mode, line))
                check(line["points"] == len(points) and not line["cached"], "%s: classify %r" % (mode, line))
                check(line["file"] == out, "%s: file %r" % (mode, line))
                stats = line["stats"]
                check(stats["k"] == 12 and stats["k_auto"] == 0 and stats["skip_auto"] == 1
                      and stats["cut"] == 0.85, "%s: classify stats %r" % (mode, stats))
                scores = scored_rows(out)
                check_scores(scores, line, tol, mode)
                check(line["would_remove"] > 0, "%s: nothing over the default cut" % mode)
                files[mode] = scores

                # Brush scope: exactly the oracle's points.
                bout = os.path.join(work, "%s-brush.ply" % mode)
                b = cli.one("classify", "scan", "k=12", *WEIGHTS, "--brush", brush.spec(), "--out", bout)
                check(b["points"] == in_brush, "%s: brush scope %d points, oracle %d" % (mode, b["points"], in_brush))
                bscores = scored_rows(bout)
                check(all(brush.inside(p) for p in bscores), "%s: a scored point outside the brush" % mode)
                check_scores(bscores, b, tol, mode + " brush")

                # New weights and a percentage over the same neighbourhood: the server's cache
                # answers (each embedded command is a fresh process, so it classifies again).
                p = cli.one("classify", "scan", "k=12", "w_miniball=1", "mode=linear", "percent=10",
                            "--brush", brush.spec())
                check(p["would_remove"] == int(0.1 * in_brush + 0.5), "%s: percent cut %r" % (mode, p))
                check(p["cached"] == (cli is remote), "%s: cached %r" % (mode, p))
                check("file" not in p, "%s: no --out, yet %r" % (mode, p))
                removed = cli.one("outliers", "scan", "k=12", "w_miniball=1", "mode=linear", "percent=10",
                                  "--brush", brush.spec())
                check(removed["removed"] == p["would_remove"] and removed["version"] == 1,
                      "%s: outliers after the preview %r, preview %r" % (mode, removed, p))
                again = cli.one("classify", "scan", "k=12", "--brush", brush.spec())
                check(again["points"] == in_brush - removed["removed"] and not again["cached"] and again["version"] == 1,
                      "%s: after the removal %r" % (mode, again))

                # Any writable format by extension.
                pcd = os.path.join(work, "%s.pcd" % mode)
                cli.one("classify", "scan", "k=12", "--selection", "--out", pcd)
                with open(pcd, "rb") as f:
                    header = f.read(512).decode("ascii", "replace")
                check("outlier_score" in header, "%s: PCD header %r" % (mode, header))

                png = os.path.join(work, "%s.png" % mode)
                r = cli.one("render", out, "-o", png, "--color-by", "attribute:outlier_score", "--size", "160x120")
                check(r["panels"][0]["points"] == len(points) and r["panels"][0]["covered_pixels"] > 100,
                      "%s: render by score %r" % (mode, r))
                # The bare attribute name colours the same picture; an unknown one lists the choices.
                bare_png = os.path.join(work, "%s-bare.png" % mode)
                b = cli.one("render", out, "-o", bare_png, "--color-by", "outlier_score", "--size", "160x120")
                check(b["panels"][0]["color"] == r["panels"][0]["color"], "%s: bare name colour %r vs %r" % (mode, b, r))
                with open(png, "rb") as f1, open(bare_png, "rb") as f2:
                    check(f1.read() == f2.read(), "%s: --color-by outlier_score differs from attribute:outlier_score" % mode)
                err = cli.error("INVALID_ARGUMENT", "render", out, "-o", bare_png, "--color-by", "outlier_scor")
                for word in ("outlier_scor", "height", "selection", "outlier_score"):
                    check(word in err["message"], "%s: unknown colouring error %r lacks %r" % (mode, err["message"], word))
                cli.error("INVALID_ARGUMENT", "render", out, "-o", bare_png, "--color-by", "score:x")

                cli.error("INVALID_ARGUMENT", "classify", "scan", "k=2")
                cli.error("INVALID_ARGUMENT", "classify", "scan", "threshold=0.5", "percent=3")
                cli.error("INVALID_ARGUMENT", "classify", "scan", "radius=3")
                cli.error("INVALID_ARGUMENT", "classify", "scan", "--out", os.path.join(work, "x.unknown"))
                cli.error("NOT_FOUND", "classify", "no-such-session")
                print("%s: classify ok (%d points, %d over the cut, brush %d)" % (mode, line["points"], line["would_remove"], in_brush))

            # The same points in both modes, scores within the wire's quantisation.
            e, r = files["embedded"], files["remote"]
            check(sorted(e) == sorted(r), "embedded and remote scored different points")
            worst = max(abs(a - b) for p in e for a, b in zip(e[p], r[p]))
            check(worst <= QUANTUM, "embedded and remote scores differ by %g" % worst)
            print("embedded and remote agree (largest score difference %.2g)" % worst)
        finally:
            server.stop()
    print("cli_classify: all checks passed")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except cli_flow.Failure as failure:
        print("FAILED: %s" % failure)
        sys.exit(1)
