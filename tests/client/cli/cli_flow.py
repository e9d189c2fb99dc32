"""Shared pieces of the command-line tests: running scanclean, reading PLY files, brush oracles.

Standard library only. The brush oracle mirrors the engine's definition (server/core/brush.h):
a point p is inside when q = diag(1/h) * R^T * (p - c) has max |q_i| <= 1 (box) or |q| <= 1
(ellipsoid), with R the rotation of the unit quaternion (w, x, y, z).
"""

import json
import math
import os
import struct
import subprocess
import sys


class Failure(Exception):
    pass


def check(condition, message):
    if not condition:
        raise Failure(message)


class Cli:
    """Runs scanclean with --json against one data dir and keeps the versions it saw."""

    def __init__(self, binary, data_dir):
        self.binary = binary
        self.data_dir = data_dir
        self.versions = []

    def run(self, *args, expect_ok=True):
        cmd = [self.binary, "--json", "--data-dir", self.data_dir] + [str(a) for a in args]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        lines = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
        if expect_ok and proc.returncode != 0:
            raise Failure("%s failed (%d): %s %s" % (" ".join(cmd), proc.returncode, proc.stdout, proc.stderr))
        if not expect_ok and proc.returncode == 0:
            raise Failure("%s succeeded but should have failed: %s" % (" ".join(cmd), proc.stdout))
        return proc, lines

    def one(self, *args):
        _, lines = self.run(*args)
        check(len(lines) == 1, "expected one JSON line from %s, got %r" % (args, lines))
        check("ms" in lines[0] or "sessions" in lines[0] or "tools" in lines[0] or "deleted" in lines[0],
              "no ms in %r" % lines[0])
        if "version" in lines[0]:
            self.versions.append(lines[0]["version"])
        return lines[0]

    def error(self, code, *args):
        proc, lines = self.run(*args, expect_ok=False)
        check(len(lines) == 1 and "error" in lines[0], "expected a JSON error from %s, got %r" % (args, proc.stdout))
        check(lines[0]["error"]["code"] == code,
              "expected %s from %s, got %r" % (code, args, lines[0]["error"]))
        check(lines[0]["error"]["message"], "empty error message")
        check(proc.stderr.strip(), "no message on stderr for %s" % (args,))
        return lines[0]["error"]


PLY_TYPES = {
    "char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
    "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I",
    "float": "f", "float32": "f", "double": "d", "float64": "d",
}


def read_ply(path):
    """Returns (property names, list of vertex rows as float tuples). ascii or binary LE."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header")
    end = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii", "replace").splitlines()
    fmt = None
    elements = []  # (name, count, [(type, name)])
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append(("list", words[-1]))
            else:
                elements[-1][2].append((words[1], words[2]))
    check(elements and elements[0][0] == "vertex", "%s: first element is not vertex" % path)
    _, count, props = elements[0]
    check(all(t != "list" for t, _ in props), "%s: list property in vertex element" % path)
    names = [n for _, n in props]
    rows = []
    if fmt == "ascii":
        body = data[end:].decode("ascii").splitlines()
        for i in range(count):
            rows.append(tuple(float(v) for v in body[i].split()[: len(props)]))
    elif fmt == "binary_little_endian":
        record = struct.Struct("<" + "".join(PLY_TYPES[t] for t, _ in props))
        for i in range(count):
            rows.append(tuple(float(v) for v in record.unpack_from(data, end + i * record.size)))
    else:
        raise Failure("%s: unsupported PLY format %s" % (path, fmt))
    return names, rows


def xyz_of(names, rows):
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    return [(r[ix], r[iy], r[iz]) for r in rows]


def quat_matrix(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


class BrushOracle:
    def __init__(self, shape, center, half, quat=(1.0, 0.0, 0.0, 0.0)):
        self.shape, self.center, self.half, self.quat = shape, tuple(center), tuple(half), tuple(quat)
        self.rot = quat_matrix(*quat)

    def spec(self):
        values = list(self.center) + list(self.half) + list(self.quat)
        return "%s:%s" % (self.shape, ",".join(repr(float(v)) for v in values))

    def radius(self, p):
        d = [p[i] - self.center[i] for i in range(3)]
        # q = diag(1/h) R^T d
        q = [sum(self.rot[r][k] * d[r] for r in range(3)) / self.half[k] for k in range(3)]
        if self.shape == "box":
            return max(abs(v) for v in q)
        return math.sqrt(sum(v * v for v in q))

    def inside(self, p):
        return self.radius(p) <= 1.0

    def margin(self, points):
        return min(abs(self.radius(p) - 1.0) for p in points)


def away_from_ties(shape, center, half, quat, points, margin=2e-5):
    """Grows the brush slightly until no point lies within `margin` (in units of the brush size)
    of its boundary; float32 storage moves points by ~1e-6 of that at most."""
    scale = 1.0
    for _ in range(200):
        brush = BrushOracle(shape, center, [h * scale for h in half], quat)
        if brush.margin(points) > margin:
            return brush
        scale *= 1.0037
    raise Failure("could not place a %s brush away from ties" % shape)


def bounds(points):
    lo = [min(p[i] for p in points) for i in range(3)]
    hi = [max(p[i] for p in points) for i in range(3)]
    return lo, hi


def same_point_sets(a, b, tol):
    """Multiset equality of coordinate triples up to `tol` (sorted sweep by x)."""
    if len(a) != len(b):
        return False
    sa, sb = sorted(a), sorted(b)
    for p, q in zip(sa, sb):
        if any(abs(p[i] - q[i]) > tol for i in range(3)):
            return False
    return True


def edit_flow(cli, scan_path, points, name, work_dir, log):
    """import, erase (rotated box, ellipsoid), select, erase --selection, undo, redo, export,
    re-import; every count against the brute-force oracle. `points` are the file's coordinates."""
    imported = cli.one("import", scan_path, "--name", name)
    check(imported["points"] == len(points), "import: %d points, file has %d" % (imported["points"], len(points)))
    check(imported["name"] == name, "import: name %r" % imported["name"])
    session = imported["session"]
    edit_versions = [imported["version"]]
    log("imported %d points as %s" % (imported["points"], session))

    info = cli.one("info", session)
    lo, hi = bounds(points)
    size = [hi[i] - lo[i] for i in range(3)]
    diag = math.sqrt(sum(s * s for s in size))
    for i in range(3):
        check(abs(info["bounds"]["min"][i] - lo[i]) <= 1e-6 * diag + 1e-9, "info: bounds min %r vs %r" % (info["bounds"], lo))
        check(abs(info["bounds"]["max"][i] - hi[i]) <= 1e-6 * diag + 1e-9, "info: bounds max %r vs %r" % (info["bounds"], hi))
    check(info["points"] == len(points) and info["selected"] == 0, "info: %r" % info)

    alive = list(range(len(points)))
    anchor_a = points[len(points) // 3]
    anchor_b = points[(2 * len(points)) // 3]
    box = away_from_ties("box", anchor_a, [0.18 * s for s in size], (0.9, 0.25, -0.3, 0.2),
                         [points[i] for i in alive])
    expect = [i for i in alive if box.inside(points[i])]
    check(0 < len(expect) < len(alive), "box brush holds %d of %d points" % (len(expect), len(alive)))
    r = cli.one("erase", session, "--brush", box.spec())
    edit_versions.append(r["version"])
    check(r["removed"] == len(expect), "erase box: removed %d, oracle %d" % (r["removed"], len(expect)))
    gone = set(expect)
    alive = [i for i in alive if i not in gone]
    check(r["points"] == len(alive), "erase box: %d points left, expected %d" % (r["points"], len(alive)))
    log("erase rotated box: removed %d" % r["removed"])

    ell = away_from_ties("ellipsoid", anchor_b, [0.22 * size[0], 0.15 * size[1], 0.3 * size[2]],
                         (0.8, -0.1, 0.4, 0.3), [points[i] for i in alive])
    expect = [i for i in alive if ell.inside(points[i])]
    check(0 < len(expect) < len(alive), "ellipsoid holds %d of %d points" % (len(expect), len(alive)))
    r = cli.one("erase", session, "--brush", ell.spec())
    edit_versions.append(r["version"])
    check(r["removed"] == len(expect), "erase ellipsoid: removed %d, oracle %d" % (r["removed"], len(expect)))
    gone = set(expect)
    alive = [i for i in alive if i not in gone]
    check(r["points"] == len(alive), "erase ellipsoid: points %d vs %d" % (r["points"], len(alive)))
    log("erase ellipsoid: removed %d" % r["removed"])

    center = [lo[i] + 0.5 * size[i] for i in range(3)]
    add = away_from_ties("box", center, [0.35 * s for s in size], (0.95, 0.1, 0.2, -0.2),
                         [points[i] for i in alive])
    sub = away_from_ties("ellipsoid", [center[0] + 0.15 * size[0], center[1], center[2]],
                         [0.2 * s for s in size], (1.0, 0.0, 0.0, 0.0), [points[i] for i in alive])
    selected = set(i for i in alive if add.inside(points[i]))
    r = cli.one("select", session, "--add", add.spec())
    check(r["selected"] == len(selected), "select --add: %d vs %d" % (r["selected"], len(selected)))
    selected -= set(i for i in alive if sub.inside(points[i]))
    r = cli.one("select", session, "--subtract", sub.spec())
    check(r["selected"] == len(selected), "select --subtract: %d vs %d" % (r["selected"], len(selected)))
    check(0 < len(selected) < len(alive), "selection of %d out of %d" % (len(selected), len(alive)))
    r = cli.one("select", session, "--invert")
    check(r["selected"] == len(alive) - len(selected), "select --invert: %d vs %d" % (r["selected"], len(alive) - len(selected)))
    r = cli.one("select", session, "--invert")
    check(r["selected"] == len(selected), "select --invert twice: %d vs %d" % (r["selected"], len(selected)))
    # --brush is --add, as the tool commands spell a brush.
    r = cli.one("select", session, "--brush", sub.spec())
    both = selected | set(i for i in alive if sub.inside(points[i]))
    check(r["selected"] == len(both), "select --brush: %d vs %d" % (r["selected"], len(both)))
    r = cli.one("select", session, "--subtract", sub.spec())
    check(r["selected"] == len(selected), "select --subtract again: %d vs %d" % (r["selected"], len(selected)))
    info = cli.one("info", session)
    check(info["selected"] == len(selected), "info: selected %d vs %d" % (info["selected"], len(selected)))
    log("selection: %d points" % len(selected))

    before = len(alive)
    r = cli.one("erase", session, "--selection")
    edit_versions.append(r["version"])
    check(r["removed"] == len(selected), "erase --selection: %d vs %d" % (r["removed"], len(selected)))
    alive = [i for i in alive if i not in selected]
    check(r["points"] == len(alive), "erase --selection: points %d vs %d" % (r["points"], len(alive)))

    r = cli.one("undo", session)
    edit_versions.append(r["version"])
    check(r["added"] == len(selected) and r["points"] == before, "undo: %r" % r)
    r = cli.one("redo", session)
    edit_versions.append(r["version"])
    check(r["removed"] == len(selected) and r["points"] == len(alive), "redo: %r" % r)
    info = cli.one("info", session)
    check(info["points"] == len(alive), "info after redo: %r" % info)
    check(info["undo_depth"] >= 1, "info: undo depth %r" % info["undo_depth"])

    out = os.path.join(work_dir, name + "-out.ply")
    r = cli.one("export", session, out, "--ascii")
    check(r["points"] == len(alive) and r["bytes"] == os.path.getsize(out), "export: %r" % r)
    names, rows = read_ply(out)
    got = xyz_of(names, rows)
    tol = 1e-6 * diag + 1e-7
    check(same_point_sets(got, [points[i] for i in alive], tol), "exported coordinates differ from the expected set")
    again = cli.one("import", out, "--name", name + "-again")
    check(again["points"] == len(alive), "re-import: %d vs %d" % (again["points"], len(alive)))
    binary = os.path.join(work_dir, name + "-out-binary.ply")
    r = cli.one("export", session, binary)
    names_b, rows_b = read_ply(binary)
    check(same_point_sets(xyz_of(names_b, rows_b), got, 1e-6 * diag), "binary export differs from ascii export")

    log("versions: %s" % edit_versions)
    for a, b in zip(edit_versions, edit_versions[1:]):
        check(b > a, "versions not strictly increasing: %s" % edit_versions)
    return session, alive


def main_wrapper(fn):
    try:
        fn()
    except Failure as e:
        print("FAILED: %s" % e, file=sys.stderr)
        sys.exit(1)
