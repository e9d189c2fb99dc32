#!/usr/bin/env python3
"""Open3D's statistical outlier removal over a grid of settings, for tests/bench/outlier_eval.

Usage: outlier_eval_open3d.py CLOUD.ply MASKS.bin NB_LIST STD_LIST

Reads the points of CLOUD.ply, runs PointCloud.remove_statistical_outlier(nb_neighbors,
std_ratio) for every pair of the comma-separated lists (nb_neighbors varies slowest) and writes
one byte per point and setting to MASKS.bin (1 = removed), settings in that order. Prints one
JSON object on stdout: {"points": n, "version": "...", "settings": [[nb, std, ms, cpu_ms], ...]}
(wall and process CPU time of the call).
Scoring against the labels is done by the caller, so both peers and our criteria are scored by
the same code.
"""
import json
import sys
import time

import numpy as np
import open3d as o3d


def main(argv):
    if len(argv) != 5:
        sys.stderr.write(__doc__)
        return 2
    cloud_path, masks_path = argv[1], argv[2]
    nb_list = [int(v) for v in argv[3].split(",") if v]
    std_list = [float(v) for v in argv[4].split(",") if v]
    cloud = o3d.io.read_point_cloud(cloud_path)
    n = len(cloud.points)
    settings = []
    with open(masks_path, "wb") as out:
        for nb in nb_list:
            for std in std_list:
                start = time.perf_counter()
                cpu_start = time.process_time()
                _, kept = cloud.remove_statistical_outlier(nb_neighbors=nb, std_ratio=std)
                ms = (time.perf_counter() - start) * 1000.0
                cpu_ms = (time.process_time() - cpu_start) * 1000.0
                removed = np.ones(n, dtype=np.uint8)
                removed[np.asarray(kept, dtype=np.int64)] = 0
                out.write(removed.tobytes())
                settings.append([nb, std, round(ms, 1), round(cpu_ms, 1)])
    print(json.dumps({"points": n, "version": o3d.__version__, "settings": settings}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
