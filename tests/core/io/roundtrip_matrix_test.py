#!/usr/bin/env python3
"""Every reader x every writer, checked by readers that are not ours.

Sources: scans with colour, normals, splat radii, LAS attributes, 16-bit colour and far-away
(state plane, UTM) coordinates: generated ones always, the shared real scans when present.
For each source S and each writer W:
  1. `scanclean import S`, `scanclean export SESSION out.W`: out.W is read by an independent
     reader (Open3D for PLY and PCD positions, colours and normals; the numpy PLY, PCD and LAS
     readers below for everything else) and compared with S read the same way;
  2. `scanclean import out.W`, `scanclean export` to binary PLY: what our reader of W made
     of out.W, compared with out.W itself.
Values are compared, not counts: positions exactly where the format holds the source's
precision (float32 sources, LAS grids), else within float32 offsets from an origin near the
data; colours, 16-bit colour, normals, radii and attributes exactly where the format has
them (text keeps attribute values, not types).

Needs python3-numpy and python3-open3d (scripts/bootstrap.sh installs them).
"""

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile

import numpy as np
import open3d as o3d


class Failure(Exception):
    pass


def check(condition, message):
    if not condition:
        raise Failure(message)


# --- Independent readers ---------------------------------------------------------------------

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2",
             "int16": "<i2", "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4",
             "uint": "<u4", "uint32": "<u4", "float": "<f4", "float32": "<f4",
             "double": "<f8", "float64": "<f8", "int64": "<i8", "uint64": "<u8"}


def read_ply(path):
    """{name: column} of the vertex element (ascii or binary little endian, no lists)."""
    data = open(path, "rb").read()
    end = data.index(b"end_header")
    end = data.index(b"\n", end) + 1
    fmt, count, props, in_vertex = None, 0, [], False
    for line in data[:end].decode("ascii").splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            in_vertex = w[1] == "vertex"
            if in_vertex:
                count = int(w[2])
        elif w[0] == "property" and in_vertex:
            check(w[1] != "list", "%s: list in the vertex element" % path)
            props.append((w[2], w[1]))
    names = [n for n, _ in props]
    check(len(names) == len(set(names)), "%s: duplicate properties %s" % (path, names))
    if fmt == "ascii":
        lines = data[end:].decode("ascii").splitlines()[:count]
        table = np.array([[float(v) for v in l.split()[:len(props)]] for l in lines],
                         dtype=np.float64).reshape(count, len(props))
        # A value is what its declared type holds: "0.27159056" in a float column is the
        # float32 nearest to it, as in a binary file.
        return ({n: table[:, i].astype(PLY_TYPES[t]).astype(np.float64)
                 for i, (n, t) in enumerate(props)}, {n: t for n, t in props})
    check(fmt == "binary_little_endian", "%s: format %s" % (path, fmt))
    dtype = np.dtype([(n, PLY_TYPES[t]) for n, t in props])
    rec = np.frombuffer(data, dtype=dtype, count=count, offset=end)
    return {n: rec[n].astype(np.float64) for n in names}, {n: t for n, t in props}


PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4",
             ("U", 8): "<u8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}


def read_pcd(path):
    """{name: column} of an ascii or binary PCD (the writer's DATA kinds); `rgb`/`rgba` as
    packed uint32."""
    data = open(path, "rb").read()
    head, pos = {}, 0
    while True:
        nl = data.index(b"\n", pos)
        line = data[pos:nl].decode("ascii")
        pos = nl + 1
        if line.startswith("#") or not line.strip():
            continue
        w = line.split()
        head[w[0]] = w[1:]
        if w[0] == "DATA":
            break
    names, sizes, types = head["FIELDS"], [int(s) for s in head["SIZE"]], head["TYPE"]
    check(len(names) == len(set(names)), "%s: duplicate fields %s" % (path, names))
    n = int(head["POINTS"][0])
    if head["DATA"][0] == "ascii":
        lines = data[pos:].decode("ascii").splitlines()[:n]
        cols = {}
        rows = [l.split() for l in lines]
        for i, name in enumerate(names):
            if name in ("rgb", "rgba"):
                cols[name] = np.array([int(r[i]) for r in rows], dtype=np.uint32)
            else:
                # The value its declared type holds (see read_ply).
                declared = PCD_TYPES[(types[i], sizes[i])]
                cols[name] = np.array([float(r[i]) for r in rows],
                                      dtype=np.float64).astype(declared).astype(np.float64)
        return cols, dict(zip(names, zip(types, sizes)))
    check(head["DATA"][0] == "binary", "%s: DATA %s" % (path, head["DATA"]))
    dtype = np.dtype([(nm, PCD_TYPES[(t, s)] if nm not in ("rgb", "rgba") else "<u4")
                      for nm, t, s in zip(names, types, sizes)])
    rec = np.frombuffer(data, dtype=dtype, count=n, offset=pos)
    return ({nm: (rec[nm].astype(np.uint32) if nm in ("rgb", "rgba") else
                  rec[nm].astype(np.float64)) for nm in names},
            dict(zip(names, zip(types, sizes))))


LAS_BASE = {0: 20, 1: 28, 2: 26, 3: 34, 6: 30, 7: 36, 8: 38}


def read_las(path):
    """Positions, the standard attributes and 16-bit RGB of LAS 1.0-1.4, formats 0-3 and 6-8."""
    b = open(path, "rb").read()
    check(b[:4] == b"LASF", "%s: not LAS" % path)
    minor = b[25]
    offset_to_points = struct.unpack_from("<I", b, 96)[0]
    fmt = b[104] & 0x3F
    rec_len = struct.unpack_from("<H", b, 105)[0]
    n = struct.unpack_from("<I", b, 107)[0]
    if minor >= 4 and n == 0:
        n = struct.unpack_from("<Q", b, 247)[0]
    scale = np.array(struct.unpack_from("<3d", b, 131))
    offset = np.array(struct.unpack_from("<3d", b, 155))
    raw = np.frombuffer(b, dtype=np.uint8, count=n * rec_len, offset=offset_to_points)
    raw = raw.reshape(n, rec_len)
    ints = raw[:, :12].copy().view("<i4").reshape(n, 3).astype(np.float64)
    out = {"xyz": ints * scale + offset, "scale": scale, "offset": offset, "format": fmt}
    u16 = lambda at: raw[:, at:at + 2].copy().view("<u2").ravel().astype(np.float64)
    out["intensity"] = u16(12)
    if fmt < 6:
        out["return_number"] = (raw[:, 14] & 7).astype(np.float64)
        out["number_of_returns"] = ((raw[:, 14] >> 3) & 7).astype(np.float64)
        out["classification"] = (raw[:, 15] & 31).astype(np.float64)
        out["point_source_id"] = u16(18)
        gps, rgb = 20, {2: 20, 3: 28}.get(fmt)
    else:
        out["return_number"] = (raw[:, 14] & 15).astype(np.float64)
        out["number_of_returns"] = (raw[:, 14] >> 4).astype(np.float64)
        out["classification"] = raw[:, 16].astype(np.float64)
        out["point_source_id"] = u16(20)
        gps, rgb = 22, 30 if fmt in (7, 8) else None
    if fmt in (1, 3, 6, 7, 8):
        out["gps_time"] = raw[:, gps:gps + 8].copy().view("<f8").ravel()
    if rgb is not None:
        out["rgb16"] = np.stack([u16(rgb), u16(rgb + 2), u16(rgb + 4)], axis=1)
    return out


def read_text(path):
    sep = "," if path.endswith(".csv") else None
    lines = open(path).read().splitlines()
    names = lines[0].replace(",", " ").split()
    check(len({n.lower() for n in names}) == len(names), "%s: duplicate columns %s" % (path, names))
    table = np.array([[float(v) for v in (l.split(sep) if sep else l.split())] for l in lines[1:]],
                     dtype=np.float64).reshape(len(lines) - 1, len(names))
    return {n: table[:, i] for i, n in enumerate(names)}


def read_obj(path):
    v, vn = [], []
    for line in open(path):
        w = line.split()
        if w and w[0] == "v":
            v.append([float(x) for x in w[1:]])
        elif w and w[0] == "vn":
            vn.append([float(x) for x in w[1:4]])
    v = np.array(v)
    out = {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
    if v.shape[1] >= 6:
        for i, c in enumerate(("red", "green", "blue")):
            out[c] = np.round(v[:, 3 + i] * 255.0)
    if vn:
        vn = np.array(vn)
        out.update({"nx": vn[:, 0], "ny": vn[:, 1], "nz": vn[:, 2]})
    return out


# --- A canonical view of a file ---------------------------------------------------------------

class Cloud:
    """What an independent reader found: xyz (N x 3 doubles), rgb (N x 3 in 0..255) or None,
    rgb16 (N x 3) or None, normals, radius, attributes {name: values}, attribute types."""

    def __init__(self):
        self.xyz = self.rgb = self.rgb16 = self.normals = self.radius = None
        self.attributes, self.types = {}, {}


def open3d_cloud(path):
    pc = o3d.io.read_point_cloud(path, remove_nan_points=False, remove_infinite_points=False)
    return (np.asarray(pc.points), np.asarray(pc.colors) if pc.has_colors() else None,
            np.asarray(pc.normals) if pc.has_normals() else None)


BUILTIN = {"x", "y", "z", "nx", "ny", "nz", "normal_x", "normal_y", "normal_z", "red", "green",
           "blue", "alpha", "radius", "rgb", "rgba"}


def canonical(path, with_open3d=True):
    c = Cloud()
    ext = os.path.splitext(path)[1].lower()
    if ext == ".ply":
        cols, types = read_ply(path)
        c.xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
        if "red" in cols:
            rgb = np.stack([cols["red"], cols["green"], cols["blue"]], axis=1)
            if types["red"] in ("ushort", "uint16"):
                c.rgb16 = rgb
            else:
                c.rgb = rgb
        if "nx" in cols:
            c.normals = np.stack([cols["nx"], cols["ny"], cols["nz"]], axis=1)
        c.radius = cols.get("radius")
        c.attributes = {n: v for n, v in cols.items() if n not in BUILTIN}
        c.types = {n: t for n, t in types.items() if n not in BUILTIN}
        if with_open3d:
            xyz, rgb, normals = open3d_cloud(path)
            if types["x"] in ("float", "float32"):
                # Open3D parses ascii numbers as doubles; "0.27159056" in a float column is
                # the float nearest to it (as the numpy reader above reads it).
                xyz = xyz.astype(np.float32).astype(np.float64)
            check(np.array_equal(xyz, c.xyz.astype(xyz.dtype)), "%s: Open3D reads other positions" % path)
            if rgb is not None:
                want = c.rgb if c.rgb is not None else c.rgb16
                check(np.allclose(rgb * 255.0, want, atol=1e-6), "%s: Open3D reads other colours" % path)
            if normals is not None:
                check(np.allclose(normals, c.normals, atol=1e-7), "%s: Open3D reads other normals" % path)
    elif ext == ".pcd" and b"DATA binary_compressed" in open(path, "rb").read(4096):
        # A source from elsewhere (LZF, which the numpy reader does not decode): Open3D alone.
        xyz, rgb, normals = open3d_cloud(path)
        keep = np.isfinite(xyz).all(axis=1)
        c.xyz = xyz[keep]
        c.rgb = None if rgb is None else np.round(rgb[keep] * 255.0)
        c.normals = None if normals is None else normals[keep]
    elif ext == ".pcd":
        cols, types = read_pcd(path)
        c.xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
        packed = cols.get("rgb", cols.get("rgba"))
        if packed is not None:
            c.rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255],
                             axis=1).astype(np.float64)
        if "red" in cols and types["red"] == ("U", 2):
            c.rgb16 = np.stack([cols["red"], cols["green"], cols["blue"]], axis=1)
        if "normal_x" in cols:
            c.normals = np.stack([cols["normal_x"], cols["normal_y"], cols["normal_z"]], axis=1)
        c.radius = cols.get("radius")
        skip = BUILTIN | ({"red", "green", "blue"} if c.rgb16 is not None else set())
        c.attributes = {n: v for n, v in cols.items() if n not in skip}
        c.types = {n: t for n, t in types.items() if n not in skip}
        ascii_data = b"DATA ascii" in open(path, "rb").read(4096)
        # Open3D 0.16 reads the positions of a binary PCD with F 8 fields as zeros (its own
        # limitation; PCL reads them): far-away data written as doubles is checked by numpy alone.
        if with_open3d and (ascii_data or types["x"] != ("F", 8)):
            xyz, rgb, normals = open3d_cloud(path)
            if types["x"] == ("F", 4):
                xyz = xyz.astype(np.float32).astype(np.float64)  # as for PLY above
            check(np.array_equal(xyz, c.xyz.astype(xyz.dtype)), "%s: Open3D reads other positions" % path)
            # Open3D parses an ascii rgb as a float literal; PCL and we write its packed bits
            # as an unsigned integer, so only binary colours are compared.
            if rgb is not None and not ascii_data:
                check(np.allclose(rgb * 255.0, c.rgb, atol=1e-6), "%s: Open3D reads other colours" % path)
            if normals is not None:
                check(np.allclose(normals, c.normals, atol=1e-7), "%s: Open3D reads other normals" % path)
    elif ext == ".las":
        las = read_las(path)
        c.xyz = las["xyz"]
        if "rgb16" in las:
            c.rgb16 = las["rgb16"]
        c.attributes = {k: las[k] for k in ("intensity", "return_number", "number_of_returns",
                                             "classification", "point_source_id", "gps_time")
                        if k in las}
    elif ext in (".xyz", ".csv", ".txt"):
        cols = read_text(path)
        c.xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
        if "red" in cols:
            rgb = np.stack([cols["red"], cols["green"], cols["blue"]], axis=1)
            if rgb.max() > 255:
                c.rgb16 = rgb
            else:
                c.rgb = rgb
        if "nx" in cols:
            c.normals = np.stack([cols["nx"], cols["ny"], cols["nz"]], axis=1)
        c.radius = cols.get("radius")
        c.attributes = {n: v for n, v in cols.items() if n.lower() not in BUILTIN}
    elif ext == ".obj":
        cols = read_obj(path)
        c.xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
        if "red" in cols:
            c.rgb = np.stack([cols["red"], cols["green"], cols["blue"]], axis=1)
        if "nx" in cols:
            c.normals = np.stack([cols["nx"], cols["ny"], cols["nz"]], axis=1)
    else:
        raise Failure("no reader for %s" % path)
    return c


# --- Sources -----------------------------------------------------------------------------------

class Source:
    def __init__(self, name, path, exact_positions, sixteen_bit=False):
        self.name, self.path = name, path
        # The source's coordinates are float32 values or on a LAS grid: every writer but a
        # coarser LAS keeps them exactly.
        self.exact_positions = exact_positions
        self.sixteen_bit = sixteen_bit


def write_las(path, xyz, scale, offset, rgb16, intensity, classification, gps):
    """A LAS 1.2 file of point data format 3."""
    n = len(xyz)
    ints = np.round((xyz - offset) / scale).astype("<i4")
    rec = np.zeros(n, dtype=[("xyz", "<i4", 3), ("intensity", "<u2"), ("bits", "u1"),
                             ("cls", "u1"), ("angle", "i1"), ("user", "u1"), ("src", "<u2"),
                             ("gps", "<f8"), ("rgb", "<u2", 3)])
    rec["xyz"], rec["intensity"], rec["bits"] = ints, intensity, 1 | (1 << 3)
    rec["cls"], rec["gps"], rec["rgb"], rec["src"] = classification, gps, rgb16, 7
    header = bytearray(227)
    header[0:4] = b"LASF"
    header[24], header[25] = 1, 2
    struct.pack_into("<H", header, 94, 227)
    struct.pack_into("<I", header, 96, 227)
    header[104] = 3
    struct.pack_into("<H", header, 105, 34)
    struct.pack_into("<I", header, 107, n)
    struct.pack_into("<3d", header, 131, *scale)
    struct.pack_into("<3d", header, 155, *offset)
    world = ints * scale + offset
    for k in range(3):
        struct.pack_into("<d", header, 179 + 16 * k, world[:, k].max())
        struct.pack_into("<d", header, 187 + 16 * k, world[:, k].min())
    open(path, "wb").write(bytes(header) + rec.tobytes())


def make_sources(cli, work, shared):
    out = []
    # Generated: colour, exact normals, a label attribute, splat radii (float32 data).
    gen = os.path.join(work, "generated.ply")
    cli("generate", gen, "--shape", "torus", "--points", "3000", "--normals", "--outliers", "0.01",
        "--seed", "2")
    radii = os.path.join(work, "radii.ply")
    cli("clean", gen, radii, "--step", "radii k=8")
    out.append(Source("radii", radii, exact_positions=True))
    # 16-bit colour far from the origin on a LAS grid (state plane feet at 0.01).
    rng = np.random.default_rng(5)
    n = 2000
    xyz = np.stack([637000 + rng.uniform(0, 300, n), 849000 + rng.uniform(0, 300, n),
                    400 + rng.uniform(0, 50, n)], axis=1)
    write_las(os.path.join(work, "wide.las"), xyz, np.array([0.01] * 3),
              np.array([637000.0, 849000.0, 0.0]),
              rng.integers(256, 65536, (n, 3)), rng.integers(0, 65536, n),
              rng.integers(0, 20, n), 1e8 + rng.uniform(0, 10, n))
    out.append(Source("wide", os.path.join(work, "wide.las"), exact_positions=True,
                      sixteen_bit=True))
    # Text with far coordinates in double and colour 0-255, as a CSV from elsewhere.
    csv = os.path.join(work, "survey.csv")
    with open(csv, "w") as f:
        f.write("x,y,z,red,green,blue,quality\n")
        for i in range(500):
            f.write("%.3f,%.3f,%.3f,%d,%d,%d,%d\n" % (512000 + 0.37 * i, 5400000 + 0.11 * i,
                                                      300 + 0.01 * i, i % 256, (7 * i) % 256,
                                                      (13 * i) % 256, i % 5))
    out.append(Source("survey", csv, exact_positions=False))
    scans = os.path.join(shared, "data", "scans")
    if os.path.isdir(scans):
        out.append(Source("bun000", os.path.join(scans, "bun000.ply"), exact_positions=True))
        out.append(Source("autzen", os.path.join(scans, "autzen_trim.las"), exact_positions=True))
        out.append(Source("samp41", os.path.join(scans, "samp41-utm.pcd"), exact_positions=True))
        out.append(Source("fandisk", os.path.join(scans, "fandisk.obj"), exact_positions=False))
    return out


WRITERS = [("ply", "out.ply", []), ("ply-ascii", "out-ascii.ply", ["--ascii"]),
           ("pcd", "out.pcd", []), ("pcd-ascii", "out-ascii.pcd", ["--ascii"]),
           ("las", "out.las", []), ("xyz", "out.xyz", []), ("csv", "out.csv", []),
           ("obj", "out.obj", [])]


# --- Comparisons ---------------------------------------------------------------------------------

def positions_close(what, want, have, bound):
    check(want.shape == have.shape, "%s: %s points, expected %s" % (what, have.shape, want.shape))
    err = np.abs(want - have).max() if len(want) else 0.0
    check(err <= bound, "%s: positions differ by %.3g (allowed %.3g)" % (what, err, bound))


def float_offset_bound(xyz):
    """What float32 offsets from an integer origin near the data hold: the data's extent in
    float32 ulps, plus the rounding of the origin."""
    extent = np.abs(xyz - np.round((xyz.max(0) + xyz.min(0)) / 2)).max() + 1.0
    return extent * 2.0 ** -23


def stores_float32_positions(path):
    """True when the file's x, y, z are float32 values (a float PLY property, a PCD F 4 field)."""
    head = open(path, "rb").read(4096)
    if path.endswith(".ply"):
        return b"property float x\n" in head or b"property float32 x\n" in head
    if path.endswith(".pcd"):
        return read_pcd(path)[1]["x"] == ("F", 4)
    return False


def compare(what, src, out, writer, las, exact):
    """`out` (a written file) against `src` (what it was written from), for what `writer` can
    hold. `las`: the export's "las" report (LAS writer); `exact`: the source's coordinates are
    float32 values or on a LAS grid."""
    if writer == "las":
        bound = 0.0 if las["from_source"] else max(las["scale"]) / 2
        if not exact:
            bound += float_offset_bound(src.xyz)  # the session's float32 offsets, then the grid
        check(las["merged_positions"] == 0, "%s: %d positions merged" % (what, las["merged_positions"]))
    elif exact:
        bound = 0.0
    else:
        bound = float_offset_bound(src.xyz)
    positions_close(what, src.xyz, out.xyz, bound * (1 + 1e-12))
    # Colours: the 16-bit values where the format holds them, else the 8-bit colour.
    wide = src.rgb16 is not None and src.rgb16.max() > 255
    narrow = src.rgb
    if src.rgb16 is not None:
        narrow = np.floor(src.rgb16 / 256.0) if wide else src.rgb16
        keeps_16 = writer in ("ply", "ply-ascii", "pcd", "pcd-ascii", "las") or (
            writer in ("xyz", "csv") and wide)
        if keeps_16:
            check(out.rgb16 is not None and np.array_equal(out.rgb16, src.rgb16),
                  "%s: the 16-bit colour is not kept" % what)
    if narrow is not None:
        if writer == "las":
            if src.rgb16 is None:  # an 8-bit colour goes to LAS as c * 257
                check(out.rgb16 is not None and np.array_equal(out.rgb16, narrow * 257),
                      "%s: LAS colours are not c * 257" % what)
        else:
            have = out.rgb
            if have is None and out.rgb16 is not None:
                have = np.floor(out.rgb16 / 256.0) if out.rgb16.max() > 255 else out.rgb16
            check(have is not None and np.array_equal(have, narrow), "%s: colours differ" % what)
    if src.normals is not None and writer != "las":
        check(out.normals is not None and np.array_equal(out.normals.astype(np.float32),
                                                         src.normals.astype(np.float32)),
              "%s: normals differ" % what)
    if src.radius is not None and writer not in ("las", "obj"):
        check(out.radius is not None and np.array_equal(out.radius.astype(np.float32),
                                                        src.radius.astype(np.float32)),
              "%s: radii differ" % what)
    if writer == "obj":
        return
    for name, values in src.attributes.items():
        if writer == "las" and name not in ("intensity", "classification", "gps_time",
                                            "return_number", "number_of_returns",
                                            "point_source_id"):
            continue  # LAS holds its own fields only
        check(name in out.attributes, "%s: attribute %s lost (has %s)" %
              (what, name, sorted(out.attributes)))
        check(np.array_equal(out.attributes[name], values), "%s: %s differs" % (what, name))
        if writer in ("ply", "ply-ascii") and src.types.get(name) in PLY_TYPES:
            check(out.types.get(name) == src.types[name],
                  "%s: %s is %s, was %s" % (what, name, out.types.get(name), src.types[name]))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scanclean", required=True)
    parser.add_argument("--shared", required=True)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work:
        data = os.path.join(work, "data")

        def cli(*a):
            proc = subprocess.run([args.scanclean, "--json", "--data-dir", data] + list(a),
                                  capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                raise Failure("scanclean %s: %s %s" % (" ".join(a), proc.stdout, proc.stderr))
            return [json.loads(l) for l in proc.stdout.splitlines() if l.strip()]

        checked = 0
        for source in make_sources(cli, work, args.shared):
            src = canonical(source.path, with_open3d=source.path.endswith(".ply"))
            cli("import", source.path, "--name", source.name)
            for writer, file_name, flags in WRITERS:
                what = "%s -> %s" % (source.name, writer)
                out_path = os.path.join(work, "%s-%s" % (source.name, file_name))
                exported = cli("export", source.name, out_path, *flags)[0]
                out = canonical(out_path)
                compare(what, src, out, writer, exported.get("las"), source.exact_positions)
                # Our reader of that file: import it, write binary PLY, read that independently.
                again = "%s-%s" % (source.name, writer)
                cli("import", out_path, "--name", again)
                back_path = os.path.join(work, again + "-back.ply")
                cli("export", again, back_path)
                # A session holds float32 offsets from a double origin (docs/architecture.md):
                # what a file stores as float32 comes back exactly, doubles, decimals and LAS
                # integers to the float32 precision of the offsets.
                compare(what + " -> ours -> ply", out, canonical(back_path), "ply", None,
                        stores_float32_positions(out_path))
                checked += 2
            print("%s: every writer, and our reader of each, agree with the independent readers"
                  % source.name, flush=True)
        print("roundtrip_matrix: %d file comparisons passed" % checked)


if __name__ == "__main__":
    try:
        main()
    except Failure as e:
        print("FAILED: %s" % e)
        sys.exit(1)
