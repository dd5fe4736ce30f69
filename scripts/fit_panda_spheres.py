#!/usr/bin/env python3
"""Fit the Panda collision spheres of src/domain/panda/spheres.csv (dev-only; not run by CI).

Needs `pip install example-robot-data==6.0.0 trimesh numpy scipy rtree`. The geometry is the
Panda URDF's collision geometry as example-robot-data installs it: the meshes
`meshes/collision/link0..link7.stl` and `hand.stl` (closed meshes of about 200-300 triangles, in
each link's own frame, which is the modified-DH frame of src/domain/panda/kinematics.rs), and the
fingers' collision boxes, swept over the whole finger travel (0 to 0.04 m along the hand's y).
That is the finest collision geometry a registry package ships: ManiSkill 3.0.1 ships the same
STL files (the same sizes) plus their convex hulls (`*.convex.stl`, coarser); the visual meshes
(`meshes/visual/*.dae`, 10-30k triangles) are finer but are not closed, so they have no inside
to fit spheres in or to measure excess from.

The fit, per body (a link, or the hand with both swept fingers: the union of its parts):

* every sphere is centred inside the body at a candidate point `c` of depth `d(c)` (the distance
  to the surface) with radius `d(c) + DELTA`. The ball of radius `d(c)` lies inside the body, so
  no point of the sphere is farther than DELTA from the body: the excess is at most DELTA (plus
  the table's rounding, centres to 0.1 mm and radii up to the next 0.1 mm: about 0.2 mm);
* candidates are points inside the body (a uniform sample of its bounding box, kept where
  inside, and surface samples pushed inwards along their normals at several depths); a
  candidate covers a surface sample within its radius minus SLACK (so that the surface between
  samples is covered too);
* spheres are chosen greedily, the candidate covering the most uncovered samples first, until
  every sample is covered.

Then it checks the fit on fresh samples: coverage of a fresh 40,000-point surface sample (the
fraction inside some sphere of the body, which must be 100%), and the excess (points sampled on
the surface of the sphere union, their distance to the body outside it: maximum and 95th
percentile). It prints the table (CSV, the report as `#` comments; the file's provenance header
above them is kept by hand) and writes the report as JSON where `--report` says.

Usage: python3 scripts/fit_panda_spheres.py --report docs/panda/spheres_fit.json > docs/panda/spheres_fit.csv
       python3 scripts/fit_panda_spheres.py --measure src/domain/panda/spheres.csv   # any table
"""
import argparse
import json
import math
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np
import trimesh
from scipy.spatial import cKDTree

ROOT = None
for base in sys.path:
    cand = os.path.join(base, "cmeel.prefix/share/example-robot-data/robots/panda_description")
    if os.path.isdir(cand):
        ROOT = cand
        break
if ROOT is None:
    sys.exit("example-robot-data is not installed (pip install example-robot-data)")

DELTA = 0.0095  # metres: every sphere reaches at most this far beyond the body (target: 1 cm)
SLACK = 0.0015  # metres: a sample counts as covered only this far inside a sphere
FINGER_TRAVEL = 0.04  # metres: each finger slides 0..0.04 along the hand's +-y
FINGER_JOINT_Z = 0.0584  # the finger joints' origin in the hand frame (URDF)


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def finger_parts():
    """Both fingers' collision boxes in the hand frame, each swept over the finger's travel (a
    box moved along y is the box lengthened by the travel, when it is not rotated about x or
    z; the one tilted box is swept as the hull of its two end positions)."""
    tree = ET.parse(os.path.join(ROOT, "urdf", "panda.urdf"))
    parts = []
    for link, sign in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
        el = tree.find(f"link[@name='{link}']")
        for col in el.findall("collision"):
            box = col.find("geometry/box")
            if box is None:
                continue
            size = np.array([float(v) for v in box.get("size").split()])
            org = col.find("origin")
            xyz = np.array([float(v) for v in org.get("xyz").split()]) if org is not None else np.zeros(3)
            rpy = [float(v) for v in org.get("rpy").split()] if org is not None else [0, 0, 0]
            m = trimesh.creation.box(extents=size)
            m.apply_transform(np.vstack([np.hstack([rpy_matrix(*rpy), xyz[:, None]]), [0, 0, 0, 1]]))
            ends = [m.vertices + np.array([0.0, sign * o, FINGER_JOINT_Z]) for o in (0.0, FINGER_TRAVEL)]
            parts.append(trimesh.convex.convex_hull(np.vstack(ends)))
    return parts


def body_parts(body):
    name = "hand" if body == 8 else f"link{body}"
    parts = [trimesh.load(os.path.join(ROOT, "meshes", "collision", f"{name}.stl"))]
    if body == 8:
        parts += finger_parts()
    return parts


def depth(parts, pts):
    """Signed distance to the body's surface, positive inside: the largest over its parts (the
    ball of that radius lies inside one part, hence inside the body)."""
    return np.max([trimesh.proximity.signed_distance(p, pts) for p in parts], axis=0)


def surface(parts, n, rng):
    """About n points on the body's surface (area-weighted over the parts; the parts' points
    inside another part are dropped), with their outward normals."""
    areas = np.array([p.area for p in parts])
    pts, nrm = [], []
    for i, p in enumerate(parts):
        k = max(64, int(n * areas[i] / areas.sum()))
        s, f = trimesh.sample.sample_surface(p, k, seed=int(rng.integers(1 << 30)))
        keep = np.ones(len(s), dtype=bool)
        for j, q in enumerate(parts):
            if j != i:
                keep &= trimesh.proximity.signed_distance(q, s) < 1e-9
        pts.append(s[keep])
        nrm.append(p.face_normals[f][keep])
    return np.vstack(pts), np.vstack(nrm)


def candidates(parts, pts, nrm, rng):
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    box = lo + rng.random((6000, 3)) * (hi - lo)
    inward = [pts[::4] - d * nrm[::4] for d in np.arange(0.002, 0.07, 0.004)]
    c = np.vstack([box] + inward)
    d = depth(parts, c)
    keep = d > 0.0
    return c[keep], d[keep]


def greedy(pts, cand, radius):
    """Greedy set cover of `pts` by the balls (cand, radius - SLACK)."""
    tree = cKDTree(pts)
    covers = [np.asarray(ix, dtype=np.int64) for ix in tree.query_ball_point(cand, radius - SLACK)]
    uncovered = np.ones(len(pts), dtype=bool)
    chosen = []
    while uncovered.any():
        gain = np.array([uncovered[ix].sum() for ix in covers])
        best = int(gain.argmax())
        if gain[best] == 0:
            sys.exit(f"{int(uncovered.sum())} samples no candidate covers: add candidates")
        chosen.append(best)
        uncovered[covers[best]] = False
    return chosen


def union_surface(centres, radii, n_per, rng):
    """Points on the surface of the union of the spheres (each sphere's surface sampled, the
    points inside another sphere dropped)."""
    out = []
    for i, (c, r) in enumerate(zip(centres, radii)):
        v = rng.normal(size=(n_per, 3))
        p = c + r * v / np.linalg.norm(v, axis=1, keepdims=True)
        inside = np.linalg.norm(p[:, None, :] - centres[None], axis=2) < radii[None] - 1e-9
        inside[:, i] = False
        out.append(p[~inside.any(axis=1)])
    return np.vstack(out)


def measure(body, parts, centres, radii, rng):
    """Coverage of a fresh 40k-point surface sample and the excess of the sphere union."""
    check, _ = surface(parts, 40000, rng)
    dist = np.linalg.norm(check[:, None, :] - centres[None], axis=2) - radii[None]
    covered = float((dist.min(axis=1) <= 0.0).mean())
    worst_miss = float(max(dist.min(axis=1).max(), 0.0))
    shell = union_surface(centres, radii, 400, rng)
    excess = np.maximum(-depth(parts, shell), 0.0)
    return {
        "body": body,
        "spheres": len(centres),
        "coverage": covered,
        "worst_miss_mm": 1000 * worst_miss,
        "excess_max_mm": 1000 * float(excess.max()),
        "excess_p95_mm": 1000 * float(np.percentile(excess, 95)),
    }


def fit_body(body, rng):
    parts = body_parts(body)
    pts, nrm = surface(parts, 30000, rng)
    pts = np.vstack([pts] + [p.vertices for p in parts])
    nrm = np.vstack([nrm] + [p.vertex_normals for p in parts])
    cand, d = candidates(parts, pts, nrm, rng)
    radius = d + DELTA
    chosen = greedy(pts, cand, radius)
    centres, radii = cand[chosen], radius[chosen]
    # Rounded as the table writes them (centres to 0.1 mm, radii up to the next 0.1 mm), then
    # checked on fresh samples.
    centres, radii = np.round(centres, 4), np.ceil(radii * 1e4) / 1e4
    return centres, radii, measure(body, parts, centres, radii, rng)


def read_table(path):
    rows = [l for l in open(path) if l.strip() and not l.startswith("#")][1:]
    t = np.array([[float(v) for v in l.split(",")] for l in rows])
    return {b: (t[t[:, 0] == b, 1:4], t[t[:, 0] == b, 4]) for b in range(9)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--report", help="write the coverage and excess report here (JSON)")
    ap.add_argument("--measure", help="measure this sphere table (CSV) instead of fitting one")
    ap.add_argument("--bodies", default="0-8", help="fit these bodies only (a trial), e.g. 1 or 1-3")
    args = ap.parse_args()
    lo, _, hi = args.bodies.partition("-")
    bodies = range(int(lo), int(hi or lo) + 1)
    # One generator per body: a body fits the same alone (--bodies) as in the full run.
    rng_of = lambda body: np.random.default_rng([20261222, body])  # noqa: E731
    if args.measure:
        table = read_table(args.measure)
        for body in bodies:
            print(json.dumps(measure(body, body_parts(body), *table[body], rng_of(body))))
        return
    rows, report = [], []
    for body in bodies:
        centres, radii, r = fit_body(body, rng_of(body))
        report.append(r)
        for c, rad in zip(centres, radii):
            rows.append(f"{body},{c[0]:.4f},{c[1]:.4f},{c[2]:.4f},{rad:.4f}")
        print(f"body {body}: {r}", file=sys.stderr)
    for r in report:
        print(f"# link {r['body']}: {r['spheres']} spheres, covers {100 * r['coverage']:.3f}% of a fresh "
              f"40k-point sample (worst miss {r['worst_miss_mm']:.2f} mm); excess max {r['excess_max_mm']:.1f} mm, "
              f"p95 {r['excess_p95_mm']:.1f} mm")
    print("#")
    print("link,x,y,z,radius")
    print("\n".join(rows))
    if args.report:
        with open(args.report, "w") as f:
            json.dump({"source": "example-robot-data 6.0.0, panda_description collision geometry",
                       "delta_m": DELTA, "slack_m": SLACK, "bodies": report}, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
