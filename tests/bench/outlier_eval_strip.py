#!/usr/bin/env python3
"""Joins PNG panels side by side into one strip (used by scripts/eval-outliers.sh).

Usage: outlier_eval_strip.py OUT.png PANEL.png [PANEL.png ...]

Panels are placed left to right with a 6-pixel white gap, top-aligned, on white. Reading and
writing go through Open3D's image I/O (the evaluation already needs python3-open3d).
"""
import sys

import numpy as np
import open3d as o3d


def main(argv):
    if len(argv) < 3:
        sys.stderr.write(__doc__)
        return 2
    images = [np.asarray(o3d.io.read_image(p)) for p in argv[2:]]
    images = [im[:, :, :3] if im.ndim == 3 else np.repeat(im[:, :, None], 3, axis=2) for im in images]
    gap = 6
    height = max(im.shape[0] for im in images)
    width = sum(im.shape[1] for im in images) + gap * (len(images) - 1)
    strip = np.full((height, width, 3), 255, dtype=np.uint8)
    x = 0
    for im in images:
        strip[: im.shape[0], x : x + im.shape[1]] = im
        x += im.shape[1] + gap
    o3d.io.write_image(argv[1], o3d.geometry.Image(np.ascontiguousarray(strip)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
