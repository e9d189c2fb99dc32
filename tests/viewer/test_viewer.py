#!/usr/bin/python3
"""Integration tests of scanclean-viewer's headless script mode under Xvfb (Mesa llvmpipe).

  silhouette   `scanclean-viewer scan.ply` (its private server) screenshots the scan; the
               silhouette (pixels that are not background) matches `scanclean render` of the same
               camera with intersection over union >= 0.9; picking returns the point of the
               file (by id) drawn under the pixel, and nothing on the background.
  stroke       a viewer joins a session of a real server and erases along a scripted stroke;
               the export holds exactly the points outside every brush of the stroke, and the
               screenshot changes where the stroke went.
  two-viewers  a second viewer on the same session waits for the first one's stroke; its
               screenshot shows the stroke as the first viewer's does.
  drag         a scripted mouse drag with the brush following the surface (paper 5.1): every
               brush centre it sent lies on the scan (points inside each brush), the export
               holds exactly the points outside every brush it reports; a selection by the brush
               is mirrored exactly, erasing it and undoing / redoing show in the pictures.
  outliers     the outlier slider (paper 5.3.4, Fig. 5): at a percentage and at a threshold the
               red preview holds exactly the ids that the scores `scanclean classify --out`
               reports give under the tool's cut, and at the threshold exactly the points the
               `outliers` tool then removes; the red pixels appear with the preview only.
  cancel       a long tool run from the panel's path reports progress and is cancelled: the
               answer is CANCELLED and the session version does not move.
  presence     two viewers on one session see each other in the presence list, and the second
               draws the first one's brush where it is (orange pixels around its centre).

Exit status: 0 pass, 1 fail, 77 skip (no scan, or no xvfb-run).
"""

import argparse
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib

BACKGROUND = (250, 250, 250)


def parse_args():
    p = argparse.ArgumentParser()
    p.add_argument("--viewer", required=True)
    p.add_argument("--server", required=True, help="scanclean-server binary")
    p.add_argument("--scanclean", required=True, help="scanclean command line binary")
    p.add_argument("--scan", required=True, help="ASCII PLY scan (skip when missing)")
    p.add_argument("--case", required=True, choices=["silhouette", "stroke", "two-viewers", "drag", "outliers", "cancel", "fill",
                            "presence"])
    return p.parse_args()


def read_png(path):
    """(width, height, rows of RGB tuples) of an 8-bit RGB or RGBA non-interlaced PNG."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, color_type, _, _, interlace = header
    if depth != 8 or color_type not in (2, 6) or interlace != 0:
        raise ValueError(f"{path}: only 8-bit RGB/RGBA non-interlaced PNG files are read here")
    bpp = 3 if color_type == 2 else 4
    raw = zlib.decompress(idat)
    stride = width * bpp
    prev = bytearray(stride)
    rows = []
    for y in range(height):
        filt = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if filt == 1:
                line[i] = (line[i] + a) & 255
            elif filt == 2:
                line[i] = (line[i] + b) & 255
            elif filt == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif filt == 4:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pred) & 255
        rows.append([tuple(line[x * bpp:x * bpp + 3]) for x in range(width)])
        prev = line
    return width, height, rows


def mask(rows):
    return [[px != BACKGROUND for px in row] for row in rows]


def iou(a, b):
    inter = union = 0
    for ra, rb in zip(a, b):
        for x, y in zip(ra, rb):
            inter += x and y
            union += x or y
    return inter / union if union else 1.0


def read_ascii_ply_vertices(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header")
    header = data[:end].decode("ascii", "replace").splitlines()
    if not any(line.startswith("format ascii") for line in header):
        raise ValueError(f"{path}: not an ASCII PLY file")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    body = data[end:].split(b"\n", 1)[1].split(b"\n")
    return [tuple(float(v) for v in line.split()[:3]) for line in body[:count]]


def run_viewer(args, script, extra=(), tmp=None, check=True):
    """Runs the viewer headless under Xvfb with `script` on stdin."""
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", args.viewer,
           "--server-binary", args.server, "--script", "-", *extra]
    proc = subprocess.run(cmd, input=script.encode(), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, timeout=300, cwd=tmp)
    if check and proc.returncode != 0:
        raise AssertionError(f"viewer failed ({proc.returncode}):\n{script}\n"
                             f"{proc.stderr.decode(errors='replace')}")
    return proc


class Server:
    """A scanclean-server on a free loopback port with a temporary data dir."""

    def __init__(self, binary, tmp):
        port_file = os.path.join(tmp, "port")
        self.proc = subprocess.Popen(
            [binary, "--listen", "127.0.0.1:0", "--port-file", port_file,
             "--data-dir", os.path.join(tmp, "data")],
            stdout=subprocess.DEVNULL, stderr=open(os.path.join(tmp, "server.log"), "w"))
        deadline = time.time() + 30
        while time.time() < deadline:
            if os.path.exists(port_file) and open(port_file).read().strip():
                self.target = "127.0.0.1:" + open(port_file).read().strip()
                return
            if self.proc.poll() is not None:
                raise AssertionError("scanclean-server exited early")
            time.sleep(0.05)
        raise AssertionError("scanclean-server did not start")

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)


def cli(args, server, *words):
    proc = subprocess.run([args.scanclean, "--server", server.target, *words],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=300)
    if proc.returncode != 0:
        raise AssertionError(f"scanclean {' '.join(words)} failed: {proc.stderr.decode()}")
    return proc.stdout.decode()


SIZE = (400, 300)
# A stroke across the bunny's front scan (y up, metres), an ellipsoid brush.
STROKE_FROM = (-0.06, 0.12, 0.04)
STROKE_TO = (0.02, 0.12, 0.04)
STEPS = 5
RADII = (0.012, 0.012, 0.05)


def stroke_centres():
    return [tuple(STROKE_FROM[k] + i / (STEPS - 1) * (STROKE_TO[k] - STROKE_FROM[k])
                  for k in range(3)) for i in range(STEPS)]


def normalized_radius(p, c):
    return sum(((p[k] - c[k]) / RADII[k]) ** 2 for k in range(3)) ** 0.5


def stroke_script(target, session, shot):
    brush = "ellipsoid:%g,%g,%g,%g,%g,%g" % (*STROKE_FROM, *RADII)
    return (f"connect {target} {session}\nsize {SIZE[0]}x{SIZE[1]}\nup y\nview front\n"
            f"screenshot {shot}-before.png\nbrush {brush}\n"
            "stroke erase from %g,%g,%g to %g,%g,%g steps %d\n" % (*STROKE_FROM, *STROKE_TO, STEPS)
            + f"screenshot {shot}-after.png\nquit\n")


def changed_pixels(a, b):
    return sum(pa != pb for ra, rb in zip(a, b) for pa, pb in zip(ra, rb))


def front_pixel(points, p):
    """Where world point p lands in a front view (y up) of `points` framed like the viewer."""
    xs, ys = [q[0] for q in points], [q[1] for q in points]
    scale = min(SIZE[0] * 0.92 / (max(xs) - min(xs)), SIZE[1] * 0.92 / (max(ys) - min(ys)))
    return (SIZE[0] / 2 + (p[0] - (max(xs) + min(xs)) / 2) * scale,
            SIZE[1] / 2 - (p[1] - (max(ys) + min(ys)) / 2) * scale)


def case_silhouette(args, tmp):
    import json
    shot = os.path.join(tmp, "viewer.png")
    wide = os.path.join(tmp, "viewer-perspective.png")
    out = run_viewer(args, f"size {SIZE[0]}x{SIZE[1]}\nup y\nview front\nscreenshot {shot}\n"
                     "pick 200.5,150.5\npick 3,3\nprojection perspective\n"
                     f"screenshot {wide}\npick 200.5,150.5\nquit\n",
                     extra=[args.scan]).stdout.decode()
    picks = [json.loads(l) for l in out.splitlines() if l.startswith('{"pick"')]
    points = read_ascii_ply_vertices(args.scan)
    hit = picks[0]["point"]
    print(f"pick: {hit}")
    assert hit is not None and picks[1]["point"] is None
    # An unedited scan's ids are its file order: the id names the point reported.
    assert all(abs(a - b) < 1e-6 for a, b in zip(points[hit["id"]], hit["position"]))
    px = front_pixel(points, hit["position"])
    assert abs(px[0] - 200.5) < 3 and abs(px[1] - 150.5) < 3, f"picked a point at {px}"
    ref = os.path.join(tmp, "render.png")
    subprocess.run([args.scanclean, "render", args.scan, "-o", ref, "--view", "front", "--up", "y",
                    "--size", f"{SIZE[0]}x{SIZE[1]}"], check=True, stdout=subprocess.DEVNULL)
    _, _, a = read_png(shot)
    _, _, b = read_png(ref)
    score = iou(mask(a), mask(b))
    covered = sum(map(sum, mask(a)))
    print(f"silhouette IoU {score:.3f} ({covered} pixels covered by the viewer)")
    assert covered > 0.05 * SIZE[0] * SIZE[1], "the viewer drew (almost) nothing"
    assert score >= 0.9, f"IoU {score:.3f} < 0.9"
    # Perspective (40 degrees, the default), fitted again: the same bunny, not the same picture, and a
    # click still picks a point of it.
    _, _, c = read_png(wide)
    alike = iou(mask(a), mask(c))
    print(f"perspective: IoU {alike:.3f} with the orthographic picture, pick {picks[2]['point']}")
    assert 0.5 < alike < 0.995, f"perspective silhouette IoU {alike:.3f}"
    assert picks[2]["point"] is not None


def case_stroke(args, tmp, second_viewer):
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", args.scan, "--name", "bunny")
        points = read_ascii_ply_vertices(args.scan)
        centres = stroke_centres()
        inside = [p for p in points if min(normalized_radius(p, c) for c in centres) <= 1.0]
        unsure = [p for p in points
                  if abs(min(normalized_radius(p, c) for c in centres) - 1.0) < 1e-5]
        assert len(inside) > 100, f"the stroke covers only {len(inside)} points"
        assert not unsure, f"{len(unsure)} points lie on a brush boundary; move the stroke"
        follower = None
        if second_viewer:
            other = os.path.join(tmp, "other.png")
            follower = subprocess.Popen(
                ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", args.viewer, "--script", "-"],
                stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            follower.stdin.write(
                (f"connect {server.target} bunny\nsize {SIZE[0]}x{SIZE[1]}\nup y\nview front\n"
                 f"wait-version {STEPS}\nscreenshot {other}\nquit\n").encode())
            follower.stdin.close()
        shot = os.path.join(tmp, "stroke")
        run_viewer(args, stroke_script(server.target, "bunny", shot))
        exported = os.path.join(tmp, "export.ply")
        cli(args, server, "export", "bunny", exported, "--ascii")
        kept = read_ascii_ply_vertices(exported)
        expected = len(points) - len(inside)
        print(f"stroke: {len(inside)} of {len(points)} points inside, {len(kept)} exported")
        assert len(kept) == expected, f"export has {len(kept)} points, expected {expected}"
        key = lambda p: tuple(round(v, 5) for v in p)
        inside_keys = {key(p) for p in inside}
        assert not any(key(p) in inside_keys for p in kept), "an erased point was exported"
        _, _, before = read_png(shot + "-before.png")
        _, _, after = read_png(shot + "-after.png")
        changed = changed_pixels(before, after)
        print(f"stroke: {changed} pixels changed")
        assert changed > 200, f"only {changed} pixels changed after the stroke"
        if follower is not None:
            err = follower.stderr.read()
            follower.wait(timeout=300)
            assert follower.returncode == 0, f"second viewer failed: {err.decode()}"
            _, _, seen = read_png(other)
            # The pixels the stroke changed in the first viewer: the second one shows them as
            # the first one does after the stroke (not as before it). Its replica may have
            # another slot order (a later snapshot), so a few edge pixels may differ.
            stroke_pixels = [(x, y) for y in range(SIZE[1]) for x in range(SIZE[0])
                             if before[y][x] != after[y][x]]
            same = sum(seen[y][x] == after[y][x] for x, y in stroke_pixels)
            still = sum(seen[y][x] == before[y][x] for x, y in stroke_pixels)
            print(f"two viewers: of {len(stroke_pixels)} stroke pixels the second viewer shows "
                  f"{same} as after the stroke, {still} as before")
            assert same >= 0.9 * len(stroke_pixels), "the second viewer does not show the stroke"
    finally:
        server.stop()


def quaternion_matrix(w, x, y, z):
    n = (w * w + x * x + y * y + z * z) ** 0.5
    w, x, y, z = w / n, x / n, y / n, z / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def in_ellipsoid(p, centre, radii, rot):
    d = [p[k] - centre[k] for k in range(3)]
    local = [sum(rot[r][i] * d[r] for r in range(3)) for i in range(3)]  # R^T d
    return sum((local[i] / radii[i]) ** 2 for i in range(3))


def case_drag(args, tmp):
    import json
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", args.scan, "--name", "bunny")
        points = read_ascii_ply_vertices(args.scan)
        shot = os.path.join(tmp, "drag")
        # Across the bunny's back, left to right, the brush thinner in depth than the surface
        # is curved: it erases the surface only where it follows it.
        script = (f"connect {server.target} bunny\nsize {SIZE[0]}x{SIZE[1]}\nup y\nview front\n"
                  "brush ellipsoid:0,0,0,0.007,0.007,0.004\nfollow surface\n"
                  "drag erase from 140,125 to 250,125 steps 25\n"
                  f"screenshot {shot}-dragged.png\n"
                  "pointer 200,200\nselect add\n"
                  f"screenshot {shot}-selected.png\ntool erase scope=selection\n"
                  f"screenshot {shot}-erased.png\nundo\nscreenshot {shot}-undone.png\n"
                  f"redo\nscreenshot {shot}-redone.png\nundo\nquit\n")
        out = run_viewer(args, script).stdout.decode()
        lines = [json.loads(l) for l in out.splitlines() if l.startswith("{")]
        drag = next(l for l in lines if "drag" in l)
        select = next(l for l in lines if "select" in l)
        spec = [float(v) for v in drag["brush"].split(":")[1].split(",")]
        radii, rot = spec[3:6], quaternion_matrix(*spec[6:10])
        centres = drag["centers"]
        assert len(centres) >= 10, f"the drag sent only {len(centres)} requests"
        per_brush = [sum(in_ellipsoid(p, c, radii, rot) <= 1.0 for p in points) for c in centres]
        print(f"drag: {len(centres)} brushes, scan points inside each: min {min(per_brush)}, "
              f"max {max(per_brush)}")
        # On the surface: every brush holds scan points (free at the start depth, none would).
        assert min(per_brush) >= 5, f"a brush off the surface: {per_brush}"
        inside = [p for p in points if min(in_ellipsoid(p, c, radii, rot) for c in centres) <= 1.0]
        unsure = [p for p in points
                  if abs(min(in_ellipsoid(p, c, radii, rot) for c in centres) - 1.0) < 1e-4]
        exported = os.path.join(tmp, "export.ply")
        cli(args, server, "export", "bunny", exported, "--ascii")
        kept = read_ascii_ply_vertices(exported)
        print(f"drag: {len(inside)} points inside the brushes ({len(unsure)} on a boundary), "
              f"{len(points) - len(kept)} erased; selection shown {select['shown']}, server "
              f"'{select['server']}'")
        # The selection's erase was undone (the script ends with undo): only the drag shows.
        assert abs((len(points) - len(kept)) - len(inside)) <= len(unsure), \
            f"{len(points) - len(kept)} erased, {len(inside)} inside the brushes"
        assert select["shown"] > 20, "the selection took (almost) nothing"
        assert select["server"] == f"{select['shown']} points selected", \
            "the viewer's selection differs from the server's"
        _, _, dragged = read_png(shot + "-dragged.png")
        _, _, selected = read_png(shot + "-selected.png")
        _, _, erased = read_png(shot + "-erased.png")
        _, _, undone = read_png(shot + "-undone.png")
        _, _, redone = read_png(shot + "-redone.png")
        # The selection is drawn in teal, not in the outlier preview's red (and stays so after
        # the undo brings it back). The scan has no normals: its discs are not shaded.
        shown_red = changed_pixels(dragged, selected)
        teal = lambda rows: sum(px == (0, 165, 165) for row in rows for px in row)
        red = lambda rows: sum(px == (230, 30, 40) for row in rows for px in row)
        print(f"selection: {teal(selected)} teal pixels, {red(selected)} red")
        assert teal(dragged) == 0 and teal(selected) >= 0.8 * shown_red, "selection colour"
        assert red(selected) == 0, "the selection is drawn in the preview's red"
        erase_change = changed_pixels(selected, erased)
        print(f"selection drawn over {shown_red} pixels, its erase changed {erase_change}; after "
              f"undo {changed_pixels(selected, undone)} differ from before it, after redo "
              f"{changed_pixels(erased, redone)} from the erase")
        assert shown_red > 50, "the selection is not shown"
        assert erase_change > 50, "erasing the selection changed nothing"
        assert changed_pixels(selected, undone) < 0.2 * erase_change, "undo did not restore"
        assert changed_pixels(erased, redone) < 0.2 * erase_change, "redo did not erase again"
    finally:
        server.stop()


def read_ascii_ply(path):
    """(property names, rows of floats) of the vertices of an ASCII PLY file."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header")
    header = data[:end].decode("ascii", "replace").splitlines()
    count, names, in_vertex = 0, [], False
    for line in header:
        words = line.split()
        if words[:2] == ["element", "vertex"]:
            count, in_vertex = int(words[2]), True
        elif words and words[0] == "element":
            in_vertex = False
        elif in_vertex and words and words[0] == "property":
            names.append(words[-1])
    body = data[end:].split(b"\n", 1)[1].split(b"\n")
    return names, [[float(v) for v in line.split()] for line in body[:count]]


def key_of(p):
    return tuple(round(v, 5) for v in p[:3])


def case_outliers(args, tmp):
    import json
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", args.scan, "--name", "bunny")
        cli(args, server, "import", args.scan, "--name", "bunny2")
        # An unedited scan's ids are its file order.
        points = read_ascii_ply_vertices(args.scan)
        id_of = {key_of(p): i for i, p in enumerate(points)}
        assert len(id_of) == len(points), "the scan has duplicate points"
        shot = os.path.join(tmp, "outliers")
        script = (f"connect {server.target} bunny\nsize {SIZE[0]}x{SIZE[1]}\nup y\nview front\n"
                  f"screenshot {shot}-plain.png\nslider outliers percent=2\n"
                  f"screenshot {shot}-red.png\nslider outliers threshold=0.9\n"
                  f"slider outliers percent=0\nscreenshot {shot}-none.png\n"
                  # The interactive loop, every panel (one per ListTools entry) drawn.
                  "ui-frames 3\nquit\n")
        out = run_viewer(args, script).stdout.decode()
        sliders = [json.loads(l) for l in out.splitlines() if l.startswith('{"slider"')]
        by_percent, by_threshold = sliders[0], sliders[1]
        threshold = by_threshold["threshold"]
        # What classify reports: every scope point with its combined score.
        scored = os.path.join(tmp, "scored.ply")
        cli(args, server, "classify", "bunny", "percent=2", "--out", scored, "--ascii")
        names, rows = read_ascii_ply(scored)
        col = names.index("outlier_score")
        scores = {id_of[key_of(r)]: r[col] for r in rows}
        assert len(scores) == len(points), f"classify scored {len(scores)} of {len(points)}"
        count = int(0.02 * len(points) + 0.5)
        ranked = sorted(scores, key=lambda i: (-scores[i], i))
        want_percent = sorted(ranked[:count])
        want_threshold = sorted(i for i in scores if scores[i] > threshold)
        print(f"outliers: percent=2 preview {len(by_percent['ids'])} ids (classify's scores: "
              f"{len(want_percent)}, would_remove {by_percent['would_remove']}); threshold="
              f"{threshold:.9g} preview {len(by_threshold['ids'])} (classify's scores: "
              f"{len(want_threshold)})")
        assert by_percent["ids"] == want_percent, "the percent preview differs from classify"
        assert by_threshold["ids"] == want_threshold, "the threshold preview differs from classify"
        assert len(by_threshold["ids"]) > 10, "the threshold preview is (almost) empty"
        # The tool's own cut: at the threshold exactly, at the percentage the same count.
        removed = {}
        for session, word in (("bunny", f"threshold={threshold:.9g}"), ("bunny2", "percent=2")):
            cli(args, server, "apply", session, "outliers", word)
            exported = os.path.join(tmp, f"{session}.ply")
            cli(args, server, "export", session, exported, "--ascii")
            kept = {id_of[key_of(p)] for p in read_ascii_ply_vertices(exported)}
            removed[session] = sorted(set(range(len(points))) - kept)
        same = len(set(removed["bunny2"]) & set(by_percent["ids"]))
        print(f"outliers: the tool removed {len(removed['bunny'])} at the threshold, "
              f"{len(removed['bunny2'])} at 2 % ({same} of them previewed)")
        assert removed["bunny"] == by_threshold["ids"], "the tool removed other points"
        assert len(removed["bunny2"]) == len(by_percent["ids"])
        assert same >= 0.99 * len(by_percent["ids"]), "the percent preview is not the tool's cut"
        red = lambda rows: sum(px == (230, 30, 40) for row in rows for px in row)
        plain, shown, none = (red(read_png(f"{shot}-{n}.png")[2]) for n in ("plain", "red", "none"))
        print(f"outliers: red pixels {plain} before, {shown} with the preview, {none} at 0 %")
        assert any(l.startswith('{"ui_frames":3') for l in out.splitlines())
        assert plain == 0 and none == 0 and shown > 100, "the preview is not what is drawn red"
    finally:
        server.stop()


def case_cancel(args, tmp):
    import json
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", args.scan, "--name", "bunny")
        script = (f"connect {server.target} bunny\nrun relax iterations=1000\nwait-progress\n"
                  "cancel\nwait-tool\nquit\n")
        out = run_viewer(args, script).stdout.decode()
        lines = [json.loads(l) for l in out.splitlines() if l.startswith("{")]
        progress = next(l for l in lines if "stage" in l)
        done = next(l for l in lines if "tool" in l)
        print(f"cancel: progress {progress['progress']} ({progress['stage']}), then {done}")
        assert progress["progress"] > 0.0
        assert done["status"] == "CANCELLED", f"the tool was not cancelled: {done}"
        assert done["version"] == 0, "the cancelled tool changed the session"
    finally:
        server.stop()


def case_fill(args, tmp):
    # Hole filling from the tools panel, confined to the brush (paper 5.7, the region above the
    # reindeer): of two holes cut into a sphere, only the one the brush holds is filled.
    import json
    import math
    sphere, holey = os.path.join(tmp, "sphere.ply"), os.path.join(tmp, "holey.ply")
    subprocess.run([args.scanclean, "generate", sphere, "--shape", "sphere", "--points", "20000",
                    "--seed", "5"], check=True, stdout=subprocess.DEVNULL)
    subprocess.run([args.scanclean, "clean", sphere, holey, "--ascii",
                    "--step", "erase brush=ellipsoid:0,0,1,0.25,0.25,0.25",
                    "--step", "erase brush=ellipsoid:0,0,-1,0.25,0.25,0.25"],
                   check=True, stdout=subprocess.DEVNULL)
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", holey, "--name", "holey")
        shot = os.path.join(tmp, "filled.png")
        script = (f"connect {server.target} holey\nsize {SIZE[0]}x{SIZE[1]}\nview top\n"
                  "brush ellipsoid:0,0,1,0.4,0.4,0.4\nscope brush\nrun fill-holes\nwait-tool\n"
                  f"screenshot {shot}\nquit\n")
        out = run_viewer(args, script).stdout.decode()
        done = next(json.loads(l) for l in out.splitlines() if l.startswith('{"tool"'))
        exported = os.path.join(tmp, "filled.ply")
        cli(args, server, "export", "holey", exported, "--ascii")
        before = read_ascii_ply_vertices(holey)
        after = read_ascii_ply_vertices(exported)
        near = lambda pts, z: sum(math.dist(p, (0, 0, z)) < 0.2 for p in pts)
        print(f"fill: {done}; {len(after) - len(before)} points added, {near(after, 1)} near the "
              f"brushed hole (before {near(before, 1)}), {near(after, -1)} near the other")
        assert done["status"] == "OK" and done["version"] == 1, f"fill-holes: {done}"
        assert near(before, 1) == 0 and near(before, -1) == 0, "the holes were not cut"
        assert near(after, 1) > 50, "the hole in the brush was not filled"
        assert near(after, -1) == 0, "a hole outside the brush was filled"
    finally:
        server.stop()


def case_presence(args, tmp):
    import json
    server = Server(args.server, tmp)
    try:
        cli(args, server, "import", args.scan, "--name", "bunny")
        common = f"connect {server.target} bunny\nsize {SIZE[0]}x{SIZE[1]}\nup y\nview front\n"
        # Alice's brush on the bunny's back; she stays until Bob says he is done, and he until
        # she has gone (a watcher gets the latest list, so a label followed at once by a leave
        # might never be seen).
        alice = subprocess.Popen(
            ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", args.viewer, "--script", "-"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        alice.stdin.write((common + "brush box:-0.02,0.12,0.04,0.01,0.01,0.01\npresence alice\n"
                           "wait-presence 1 done\nquit\n").encode())
        alice.stdin.close()
        shot = os.path.join(tmp, "bob.png")
        bob = run_viewer(args, common + "brush box:0.05,0.05,0.04,0.001,0.001,0.001\n"
                         "presence bob\nwait-presence 1 alice\n"
                         f"screenshot {shot} brush\npresence done\nwait-presence 0\nquit\n")
        alice_out = alice.stdout.read().decode()
        alice.wait(timeout=300)
        assert alice.returncode == 0, f"alice failed: {alice.stderr.read().decode()}"
        seen_by_bob = next(json.loads(l) for l in bob.stdout.decode().splitlines()
                           if l.startswith('{"present"'))
        seen_by_alice = next(json.loads(l) for l in alice_out.splitlines()
                             if l.startswith('{"present"'))
        print(f"presence: bob saw {seen_by_bob}, alice saw {seen_by_alice}")
        assert seen_by_bob == {"present": ["alice"], "brushes": 1}
        assert seen_by_alice["present"] in (["bob"], ["done"])
        # Alice's box outline (orange) is drawn around her brush's centre in Bob's picture.
        _, _, rows = read_png(shot)
        orange = [(x, y) for y, row in enumerate(rows) for x, px in enumerate(row)
                  if px == (240, 140, 20)]
        assert len(orange) > 20, f"only {len(orange)} orange pixels in bob's picture"
        cx = sum(x for x, _ in orange) / len(orange)
        cy = sum(y for _, y in orange) / len(orange)
        print(f"presence: {len(orange)} orange pixels around ({cx:.1f}, {cy:.1f})")
        # Where Alice's centre lands.
        ex, ey = front_pixel(read_ascii_ply_vertices(args.scan), (-0.02, 0.12, 0.04))
        assert abs(cx - ex) < 3 and abs(cy - ey) < 3, f"the brush is drawn at ({cx}, {cy}), " \
            f"expected ({ex:.1f}, {ey:.1f})"
    finally:
        server.stop()


def main():
    args = parse_args()
    if not os.path.exists(args.scan):
        print(f"skip: {args.scan} not found")
        return 77
    if shutil.which("xvfb-run") is None:
        print("skip: xvfb-run not installed")
        return 77
    tmp = tempfile.mkdtemp(prefix="scanclean-viewer-test-")
    try:
        if args.case == "silhouette":
            case_silhouette(args, tmp)
        elif args.case == "drag":
            case_drag(args, tmp)
        elif args.case == "outliers":
            case_outliers(args, tmp)
        elif args.case == "cancel":
            case_cancel(args, tmp)
        elif args.case == "fill":
            case_fill(args, tmp)
        elif args.case == "presence":
            case_presence(args, tmp)
        else:
            case_stroke(args, tmp, second_viewer=args.case == "two-viewers")
    except AssertionError as e:
        print(f"FAIL: {e}")
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("pass")
    return 0


if __name__ == "__main__":
    sys.exit(main())
