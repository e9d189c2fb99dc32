#!/usr/bin/python3
"""Integration tests of scanclean-viewer's headless script mode under Xvfb (Mesa llvmpipe).

  silhouette   `scanclean-viewer scan.ply` (its private server) screenshots the scan; the
               silhouette (pixels that are not background) matches `scanclean render` of the same
               camera with intersection over union >= 0.9.
  stroke       a viewer joins a session of a real server and erases along a scripted stroke;
               the export holds exactly the points outside every brush of the stroke, and the
               screenshot changes where the stroke went.
  two-viewers  a second viewer on the same session waits for the first one's stroke; its
               screenshot shows the stroke as the first viewer's does.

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
    p.add_argument("--case", required=True, choices=["silhouette", "stroke", "two-viewers"])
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


def case_silhouette(args, tmp):
    shot = os.path.join(tmp, "viewer.png")
    run_viewer(args, f"size {SIZE[0]}x{SIZE[1]}\nup y\nview front\nscreenshot {shot}\nquit\n",
               extra=[args.scan])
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
