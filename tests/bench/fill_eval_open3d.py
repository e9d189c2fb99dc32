#!/usr/bin/env python3
"""Open3D's screened Poisson reconstruction over a grid of settings, for tests/bench/fill_eval.

Usage: fill_eval_open3d.py CLOUD.ply OUT_PREFIX SPACING DEPTHS TRIMS [NORMAL_K]

Reads the points (and normals) of CLOUD.ply; with NORMAL_K > 0 the normals are estimated
instead (estimate_normals over the NORMAL_K nearest, orient_normals_consistent_tangent_plane).
For every depth of the comma-separated DEPTHS (varying slowest) and density trim of TRIMS it
reconstructs a mesh (TriangleMesh.create_from_point_cloud_poisson), removes the vertices whose
density is below that quantile (0: none), samples the mesh uniformly back to points at one per
SPACING^2 of area, and writes them as little-endian float32 x y z to OUT_PREFIX_<i>.bin. Prints
one JSON object on stdout: {"version": "...", "settings": [[depth, trim, ms, points], ...]}.
Which sampled points count as new (the peer's fill) is decided by the caller, with the same rule
as for the other methods.
"""
import json
import sys
import time

import numpy as np
import open3d as o3d


def main(argv):
    if len(argv) not in (6, 7):
        sys.stderr.write(__doc__)
        return 2
    cloud_path, prefix = argv[1], argv[2]
    spacing = float(argv[3])
    depths = [int(v) for v in argv[4].split(",") if v]
    trims = [float(v) for v in argv[5].split(",") if v]
    normal_k = int(argv[6]) if len(argv) == 7 else 0
    o3d.utility.random.seed(1)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.io.read_point_cloud(cloud_path)
    estimate_ms = 0.0
    if normal_k > 0 or not cloud.has_normals():
        k = normal_k if normal_k > 0 else 16
        start = time.perf_counter()
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=k))
        cloud.orient_normals_consistent_tangent_plane(k)
        estimate_ms = (time.perf_counter() - start) * 1000.0
    settings = []
    index = 0
    for depth in depths:
        start = time.perf_counter()
        mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=depth)
        base_ms = (time.perf_counter() - start) * 1000.0 + estimate_ms
        densities = np.asarray(densities)
        for trim in trims:
            start = time.perf_counter()
            m = o3d.geometry.TriangleMesh(mesh)
            if trim > 0.0 and len(densities) > 0:
                m.remove_vertices_by_mask(densities < np.quantile(densities, trim))
            area = m.get_surface_area()
            count = max(1, int(round(area / (spacing * spacing))))
            points = np.asarray(m.sample_points_uniformly(number_of_points=count).points,
                                dtype=np.float32)
            ms = base_ms + (time.perf_counter() - start) * 1000.0
            with open(f"{prefix}_{index}.bin", "wb") as out:
                out.write(points.astype("<f4").tobytes())
            settings.append([depth, trim, round(ms, 1), int(points.shape[0])])
            index += 1
    print(json.dumps({"version": o3d.__version__, "settings": settings}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
