#!/usr/bin/python3
"""Paper Fig. 12 as a workflow test: manual hole filling with the MLS spray can (§5.6) and
point relaxation (§5.5) on a real range scan, through the `scanclean` command line.

1. import the scan, estimate splat radii (the spray's coverage test needs them);
2. erase a ball of radius 6 spacings on a flat, fully sampled spot: a disc-shaped hole;
3. spray into the hole until a stroke adds nothing (at most 8 strokes), then relax the
   brush region (its outer neighbours stay fixed);
4. export and check: the hole is covered again (>= 90 % of the true hole area, sampled on the
   original surface, has a point within 1.5 spacings, against < 60 % right after erasing),
   the added points lie on the original surface (RMS distance to the local plane of the
   original points, erased ones included, < 0.35 spacings; maximum < 1.5 spacings), their
   number is within 0.5x-2x of the erased count, and every point outside the edited region is
   exactly where it was.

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
    spot = wf.find_flat_interior_spot(original, grid, radius)
    if spot is None:
        print("FAIL no flat, fully sampled spot found")
        return 1
    centre, normal = spot
    brush_radius = 1.3 * radius
    print(f"spacing {spacing:.6g}, hole radius {radius:.6g} at {centre}")

    checks = wf.Checks()
    with tempfile.TemporaryDirectory() as tmp:
        cli = wf.Cli(args.scanclean, os.path.join(tmp, "data"))
        cli("import", args.scan, "--name", "scan")
        cli("radii", "scan")
        erased = cli("erase", "scan", "--brush", wf.ball(centre, radius))
        inside = len(grid.radius(centre, radius))
        checks.check(abs(erased["removed"] - inside) <= max(2, inside // 100),
                     f"erase removed {erased['removed']} points, {inside} lie in the ball")
        holed_file = os.path.join(tmp, "holed.ply")
        cli("export", "scan", holed_file)
        holed = wf.read_ply_points(holed_file)

        strokes = 0
        added = 0
        for _ in range(8):
            r = cli("apply", "scan", "spray", "--brush", wf.ball(centre, brush_radius))
            strokes += 1
            added += r["added"]
            if r["added"] == 0:
                break
        relaxed = cli("apply", "scan", "relax", "--brush", wf.ball(centre, brush_radius))
        print(f"{strokes} spray strokes added {added} points; relax changed {relaxed['changed']}")
        out_file = os.path.join(tmp, "filled.ply")
        cli("export", "scan", out_file)
        result = wf.read_ply_points(out_file)

    # The true hole: samples over the tangent disc, on the original surface (erased points
    # included, they are the ground truth).
    samples = wf.disc_samples(centre, normal, radius, spacing / 3, grid)
    reach = 1.5 * spacing
    before = wf.coverage(samples, wf.Grid(holed, 2 * spacing), reach)
    result_grid = wf.Grid(result, 2 * spacing)
    after = wf.coverage(samples, result_grid, reach)
    checks.check(before < 0.6, f"coverage right after erasing {before:.3f} < 0.6")
    checks.check(after >= 0.9, f"coverage after spray + relax {after:.3f} >= 0.9")

    # Points not in the original scan (new ones, and originals the relaxation moved).
    # (Positions survive import and export to well below 1e-6 of the scan's units.)
    same = 1e-6
    new = [q for q in result if grid.nearest_distance(q, same) is None]
    removed = erased["removed"]
    checks.check(0.5 * removed <= added <= 2.0 * removed,
                 f"{added} points added where {removed} were erased (within 0.5x-2x)")
    distances = [wf.distance_to_surface(q, grid) for q in new]
    if distances:
        rms = math.sqrt(sum(d * d for d in distances) / len(distances))
        worst = max(distances)
        checks.check(rms < 0.35 * spacing,
                     f"RMS distance of {len(new)} new/moved points to the original surface "
                     f"{rms / spacing:.3f} spacings < 0.35")
        checks.check(worst < 1.5 * spacing,
                     f"maximum distance {worst / spacing:.3f} spacings < 1.5")
    else:
        checks.check(False, "no new points in the result")

    # Outside the brush nothing moved or vanished.
    far = [q for q in original if wf.dist(q, centre) > brush_radius * 1.001]
    moved = sum(1 for q in far if result_grid.nearest_distance(q, same) is None)
    checks.check(moved == 0, f"{moved} of {len(far)} points outside the brush moved or vanished")
    return checks.exit_code()


if __name__ == "__main__":
    sys.exit(main())
