#!/usr/bin/python3
"""Paper Fig. 13 as a workflow test: removing an undesired bump with the eraser (§5.2), the MLS
spray can (§5.6), point relaxation (§5.5) and the MLS smoother attenuated towards the border of
the edited region (§5.4, parameter D), on a real range scan through the `scanclean` command line.

The bump is made here: on a flat, fully sampled spot of the scan the points within 4 spacings
are lifted along the surface normal by a Gaussian of height 4 spacings. Then:
1. import the bumped scan, estimate splat radii;
2. erase a ball of radius R = 6 spacings around the bump;
3. spray into the hole until a stroke adds nothing (at most 8 strokes), relax the brush region
   (ball of 1.3 R), smooth it with alpha = 1 and border = D = 0.4 R;
4. export and check: the region is covered again (>= 90 % of the area within R, sampled on the
   original, unbumped surface, has a point within 1.5 spacings); the bump is gone (no point
   within R lies more than 1 spacing off the original surface, against 4 spacings before);
   every point outside the edited ball is exactly where it was; and the roughness inside R
   (mean distance of a point to the plane of its 10 nearest neighbours) is not worse than in
   the untouched ring between 1.5 R and 2.5 R.

Exit status: 0 pass, 1 fail, 77 skip (the scan is not available).
"""

import argparse
import math
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fig12_13_workflow as wf  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scanclean", required=True, help="path of the scanclean binary")
    p.add_argument("--scan", required=True, help="PLY range scan")
    args = p.parse_args()
    wf.require_file(args.scan)

    original = wf.read_ply_points(args.scan)
    coarse = wf.Grid(original, 0.002)
    spacing = wf.median_spacing(original, coarse)
    grid = wf.Grid(original, 2 * spacing)
    radius = 6 * spacing
    brush_radius = 1.3 * radius
    border = 0.4 * radius
    spot = wf.find_flat_interior_spot(original, grid, 1.3 * radius)
    if spot is None:
        print("FAIL no flat, fully sampled spot found")
        return 1
    centre, normal = spot
    # Orient the normal consistently (towards +z of the scanner frame) for the lift.
    if normal[2] < 0:
        normal = wf.scale(normal, -1.0)
    bump_height = 4 * spacing
    bump_radius = 4 * spacing
    bumped = []
    for q in original:
        d = wf.dist(q, centre)
        if d < bump_radius:
            lift = bump_height * math.exp(-((d / (0.5 * bump_radius)) ** 2))
            q = wf.add(q, wf.scale(normal, lift))
        bumped.append(wf.as_float32(q))
    print(f"spacing {spacing:.6g}, region radius {radius:.6g} at {centre}")

    checks = wf.Checks()
    with tempfile.TemporaryDirectory() as tmp:
        scan = os.path.join(tmp, "bumped.ply")
        wf.write_ply_points(scan, bumped)
        cli = wf.Cli(args.scanclean, os.path.join(tmp, "data"))
        cli("import", scan, "--name", "scan")
        cli("radii", "scan")
        erased = cli("erase", "scan", "--brush", wf.ball(centre, radius))
        print(f"erased {erased['removed']} points")
        strokes = 0
        added = 0
        for _ in range(8):
            r = cli("apply", "scan", "spray", "--brush", wf.ball(centre, brush_radius))
            strokes += 1
            added += r["added"]
            if r["added"] == 0:
                break
        cli("apply", "scan", "relax", "--brush", wf.ball(centre, brush_radius))
        smoothed = cli("apply", "scan", "smooth", "alpha=1", "border=%.9g" % border,
                       "--brush", wf.ball(centre, brush_radius))
        print(f"{strokes} spray strokes added {added} points; smooth changed "
              f"{smoothed['changed']}")
        out_file = os.path.join(tmp, "result.ply")
        cli("export", "scan", out_file)
        result = wf.read_ply_points(out_file)

    result_grid = wf.Grid(result, 2 * spacing)
    # Coverage of the region on the original (unbumped) surface.
    samples = wf.disc_samples(centre, normal, radius, spacing / 3, grid)
    cov = wf.coverage(samples, result_grid, 1.5 * spacing)
    checks.check(cov >= 0.9, f"coverage of the edited region {cov:.3f} >= 0.9")

    # The bump is gone: heights over the original surface inside the region.
    region = [i for i, q in enumerate(result) if wf.dist(q, centre) < radius]
    before = max(wf.distance_to_surface(q, grid) for q in bumped if wf.dist(q, centre) < radius)
    after = max((wf.distance_to_surface(result[i], grid) for i in region), default=0.0)
    checks.check(before > 3 * spacing, f"bump height before {before / spacing:.2f} spacings > 3")
    checks.check(after < 1.0 * spacing,
                 f"largest distance to the original surface inside the region "
                 f"{after / spacing:.3f} spacings < 1")

    # Nothing outside the edited ball moved or vanished.
    same = 1e-6
    far = [q for q in bumped if wf.dist(q, centre) > brush_radius * 1.001]
    moved = sum(1 for q in far if result_grid.nearest_distance(q, same) is None)
    checks.check(moved == 0, f"{moved} of {len(far)} points outside the edited ball moved")

    # Roughness inside the region against the untouched ring around it.
    ring = [i for i, q in enumerate(result) if 1.5 * radius < wf.dist(q, centre) < 2.5 * radius]
    rough_in = wf.roughness(result, result_grid, region)
    rough_ring = wf.roughness(result, result_grid, ring)
    checks.check(len(region) > 20 and len(ring) > 50,
                 f"{len(region)} points in the region, {len(ring)} in the ring")
    checks.check(rough_in <= rough_ring,
                 f"roughness in the region {rough_in / spacing:.4f} spacings <= ring "
                 f"{rough_ring / spacing:.4f}")
    return checks.exit_code()


if __name__ == "__main__":
    sys.exit(main())
