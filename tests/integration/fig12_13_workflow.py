"""Shared pieces of the paper's Fig. 12 (hole filling) and Fig. 13 (bump removal) workflow tests.

They drive the real `scanclean` command line in embedded mode (a temporary data directory),
read its `--json` results and the exported PLY files, and check the geometry here with plain
Python (no numpy: the system interpreter of CI has only grpc and protobuf).
"""

import json
import math
import os
import random
import struct
import subprocess
import sys

SKIP = 77

_PLY_TYPES = {
    "char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
    "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I",
    "float": "f", "float32": "f", "double": "d", "float64": "d",
}


def read_ply_points(path):
    """x, y, z of every vertex of an ASCII or binary little-endian PLY (vertex element first)."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header")
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt = None
    count = None
    props = []
    in_vertex = False
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
            elif count is None:
                raise ValueError(f"{path}: vertex element is not first")
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise ValueError(f"{path}: list property in the vertex element")
            props.append((words[2], _PLY_TYPES[words[1]]))
    names = [name for name, _ in props]
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    points = []
    if fmt == "ascii":
        lines = body.split(b"\n")
        for line in lines[:count]:
            v = line.split()
            points.append((float(v[ix]), float(v[iy]), float(v[iz])))
    elif fmt == "binary_little_endian":
        record = struct.Struct("<" + "".join(code for _, code in props))
        for values in record.iter_unpack(body[:record.size * count]):
            points.append((float(values[ix]), float(values[iy]), float(values[iz])))
    else:
        raise ValueError(f"{path}: unsupported PLY format {fmt}")
    if len(points) != count:
        raise ValueError(f"{path}: {len(points)} vertices, header says {count}")
    return points


def write_ply_points(path, points):
    """A binary little-endian PLY with float x, y, z."""
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n" % len(points))
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(b"".join(struct.pack("<3f", *p) for p in points))


def as_float32(p):
    return struct.unpack("<3f", struct.pack("<3f", *p))


class Cli:
    """Runs `scanclean --json` over one data directory; returns the last JSON line."""

    def __init__(self, binary, data_dir):
        self.binary = binary
        self.data_dir = data_dir
        self.log = []

    def __call__(self, *args):
        cmd = [self.binary, "--data-dir", self.data_dir, "--json", *[str(a) for a in args]]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        lines = [line for line in proc.stdout.splitlines() if line.strip()]
        result = json.loads(lines[-1]) if lines else {}
        self.log.append((args, result))
        if proc.returncode != 0 or "error" in result:
            raise RuntimeError(f"scanclean {' '.join(str(a) for a in args)} failed "
                               f"({proc.returncode}): {proc.stdout.strip()} {proc.stderr.strip()}")
        return result


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    return math.sqrt(dot(a, a))


def dist(a, b):
    return norm(sub(a, b))


class Grid:
    """A uniform hash grid for radius and k-nearest queries over a fixed point list."""

    def __init__(self, points, cell):
        self.points = points
        self.cell = cell
        self.cells = {}
        for i, p in enumerate(points):
            self.cells.setdefault(self._key(p), []).append(i)

    def _key(self, p):
        c = self.cell
        return (math.floor(p[0] / c), math.floor(p[1] / c), math.floor(p[2] / c))

    def radius(self, q, r):
        """Indices of the points within r of q."""
        lo = self._key((q[0] - r, q[1] - r, q[2] - r))
        hi = self._key((q[0] + r, q[1] + r, q[2] + r))
        r2 = r * r
        out = []
        for x in range(lo[0], hi[0] + 1):
            for y in range(lo[1], hi[1] + 1):
                for z in range(lo[2], hi[2] + 1):
                    for i in self.cells.get((x, y, z), ()):
                        p = self.points[i]
                        d = sub(p, q)
                        if dot(d, d) <= r2:
                            out.append(i)
        return out

    def knn(self, q, k):
        """Indices of the k nearest points to q, nearest first."""
        r = self.cell
        while True:
            found = self.radius(q, r)
            if len(found) >= k or len(found) == len(self.points):
                found.sort(key=lambda i: dot(sub(self.points[i], q), sub(self.points[i], q)))
                return found[:k]
            r *= 2

    def nearest_distance(self, q, limit):
        """Distance to the nearest point, or None when none lies within `limit`."""
        found = self.radius(q, limit)
        if not found:
            return None
        return min(dist(self.points[i], q) for i in found)


def symmetric_eigen(m):
    """Eigenvalues and unit eigenvectors (columns) of a symmetric 3x3 matrix, by Jacobi."""
    a = [row[:] for row in m]
    v = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    for _ in range(50):
        off = a[0][1] ** 2 + a[0][2] ** 2 + a[1][2] ** 2
        if off < 1e-30:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if abs(a[p][q]) < 1e-300:
                continue
            theta = (a[q][q] - a[p][p]) / (2 * a[p][q])
            t = (1 if theta >= 0 else -1) / (abs(theta) + math.sqrt(theta * theta + 1))
            c = 1 / math.sqrt(t * t + 1)
            s = t * c
            for k in range(3):
                akp, akq = a[k][p], a[k][q]
                a[k][p], a[k][q] = c * akp - s * akq, s * akp + c * akq
            for k in range(3):
                apk, aqk = a[p][k], a[q][k]
                a[p][k], a[q][k] = c * apk - s * aqk, s * apk + c * aqk
            for k in range(3):
                vkp, vkq = v[k][p], v[k][q]
                v[k][p], v[k][q] = c * vkp - s * vkq, s * vkp + c * vkq
    values = [a[i][i] for i in range(3)]
    vectors = [(v[0][i], v[1][i], v[2][i]) for i in range(3)]
    order = sorted(range(3), key=lambda i: values[i])
    return [values[i] for i in order], [vectors[i] for i in order]


def fit_plane(points):
    """(centroid, unit normal, surface variation l0 / (l0 + l1 + l2)) of a point list."""
    n = len(points)
    c = (sum(p[0] for p in points) / n, sum(p[1] for p in points) / n,
         sum(p[2] for p in points) / n)
    m = [[0.0] * 3 for _ in range(3)]
    for p in points:
        d = sub(p, c)
        for i in range(3):
            for j in range(3):
                m[i][j] += d[i] * d[j]
    values, vectors = symmetric_eigen(m)
    total = sum(values)
    return c, vectors[0], (values[0] / total if total > 0 else 0.0)


def median_spacing(points, grid, samples=1500, seed=3):
    rng = random.Random(seed)
    d = []
    for i in rng.sample(range(len(points)), min(samples, len(points))):
        nn = grid.knn(points[i], 2)
        d.append(dist(points[nn[1]], points[i]))
    d.sort()
    return d[len(d) // 2]


def find_flat_interior_spot(points, grid, radius, candidates=60, seed=11):
    """A scan point whose 2*radius neighbourhood is a full, nearly flat disc: every angular
    sector around it is populated (no scan border or occlusion hole nearby), the neighbours'
    centroid is close to it, and the plane fit's surface variation is the lowest among the
    candidates. Returns (centre, normal) or None."""
    rng = random.Random(seed)
    best = None
    for i in rng.sample(range(len(points)), min(candidates, len(points))):
        p = points[i]
        near = [points[j] for j in grid.radius(p, 2 * radius)]
        if len(near) < 50:
            continue
        c, n, variation = fit_plane(near)
        if dist(c, p) > 0.15 * radius:
            continue
        t1 = cross(n, (1.0, 0.0, 0.0))
        if norm(t1) < 0.3:
            t1 = cross(n, (0.0, 1.0, 0.0))
        t1 = scale(t1, 1 / norm(t1))
        t2 = cross(n, t1)
        sectors = [0] * 8
        for q in near:
            d = sub(q, p)
            if norm(d) < 0.5 * radius:
                continue
            a = math.atan2(dot(d, t2), dot(d, t1))
            sectors[int((a + math.pi) / (2 * math.pi) * 8) % 8] += 1
        if min(sectors) < 0.6 * (sum(sectors) / 8):
            continue
        if best is None or variation < best[0]:
            best = (variation, p, n)
    return None if best is None else (best[1], best[2])


def disc_samples(centre, normal, radius, step, surface_grid):
    """A grid of `step` over the disc of `radius` in the tangent plane at `centre`, each sample
    moved onto the plane fitted to its 10 nearest points of `surface_grid` (the original scan)."""
    t1 = cross(normal, (1.0, 0.0, 0.0))
    if norm(t1) < 0.3:
        t1 = cross(normal, (0.0, 1.0, 0.0))
    t1 = scale(t1, 1 / norm(t1))
    t2 = cross(normal, t1)
    out = []
    n = int(radius / step)
    for a in range(-n, n + 1):
        for b in range(-n, n + 1):
            u, v = a * step, b * step
            if u * u + v * v > radius * radius:
                continue
            s = add(centre, add(scale(t1, u), scale(t2, v)))
            local = [surface_grid.points[i] for i in surface_grid.knn(s, 10)]
            c, m, _ = fit_plane(local)
            out.append(sub(s, scale(m, dot(sub(s, c), m))))
    return out


def coverage(samples, grid, reach):
    """Share of `samples` with a point of `grid` within `reach`."""
    if not samples:
        return 0.0
    hit = sum(1 for s in samples if grid.nearest_distance(s, reach) is not None)
    return hit / len(samples)


def distance_to_surface(q, surface_grid, k=12):
    """Distance of q to the plane fitted to its k nearest points of `surface_grid`."""
    local = [surface_grid.points[i] for i in surface_grid.knn(q, k)]
    c, n, _ = fit_plane(local)
    return abs(dot(sub(q, c), n))


def roughness(points, grid, indices, k=10):
    """Mean distance of the points at `indices` to the plane of their k nearest neighbours
    (themselves included) in `grid`."""
    if not indices:
        return 0.0
    total = 0.0
    for i in indices:
        local = [grid.points[j] for j in grid.knn(points[i], k)]
        c, n, _ = fit_plane(local)
        total += abs(dot(sub(points[i], c), n))
    return total / len(indices)


def ball(centre, r):
    return "ellipsoid:%.9g,%.9g,%.9g,%.9g,%.9g,%.9g" % (*centre, r, r, r)


class Checks:
    """Collects named pass/fail checks and prints them."""

    def __init__(self):
        self.failed = []

    def check(self, ok, what):
        print(("ok   " if ok else "FAIL ") + what)
        if not ok:
            self.failed.append(what)

    def exit_code(self):
        return 1 if self.failed else 0


def skip(message):
    print("SKIP: " + message)
    sys.exit(SKIP)


def require_file(path):
    if not path or not os.path.exists(path):
        skip(f"scan not available: {path}")
