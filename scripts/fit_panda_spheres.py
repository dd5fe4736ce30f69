#!/usr/bin/env python3
"""Fit the Panda collision spheres of src/domain/panda/spheres.csv (dev-only; not run by CI).

Needs `pip install example-robot-data trimesh numpy scipy`. Reads the collision meshes
(link0..link7, hand) and the fingers' collision boxes of the Panda URDF that example-robot-data
installs, samples points on their surfaces (in each link's own frame, which is the modified-DH
frame of src/domain/panda/kinematics.rs), clusters them with k-means, and gives every cluster the
sphere that contains all of its points, plus a margin. Then it checks coverage on a fresh,
denser sample and prints the table's rows (CSV, with the coverage report as `#` comments; the
file's provenance header above them is kept by hand). Nothing of the meshes is committed: only
the fitted spheres (our own numbers).

Usage: python3 scripts/fit_panda_spheres.py > /tmp/spheres.csv
"""
import math
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np
import trimesh
from scipy.cluster.vq import kmeans2

ROOT = None
for base in sys.path:
    cand = os.path.join(base, "cmeel.prefix/share/example-robot-data/robots/panda_description")
    if os.path.isdir(cand):
        ROOT = cand
        break
if ROOT is None:
    sys.exit("example-robot-data is not installed (pip install example-robot-data)")

# Spheres per link: more where links are long.
COUNTS = {0: 5, 1: 8, 2: 8, 3: 8, 4: 8, 5: 10, 6: 8, 7: 6, 8: 10}
MARGIN = 0.004  # metres added to every radius (covers the mesh between samples)
FINGER_OPENINGS = (0.0, 0.02, 0.04)  # cover the fingers at every opening


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def finger_points(n, rng):
    """Surface samples of both fingers' collision boxes, in the hand frame."""
    tree = ET.parse(os.path.join(ROOT, "urdf", "panda.urdf"))
    pts = []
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
            s = m.sample(n // 8, seed=int(rng.integers(1 << 30)))
            s = s @ rpy_matrix(*rpy).T + xyz
            for opening in FINGER_OPENINGS:
                # finger joint: origin (0, 0, 0.0584) in the hand frame, sliding along +-y
                pts.append(s + np.array([0.0, sign * opening, 0.0584]))
    return np.vstack(pts)


def link_points(link, n, rng):
    name = "hand" if link == 8 else f"link{link}"
    mesh = trimesh.load(os.path.join(ROOT, "meshes", "collision", f"{name}.stl"))
    pts = [mesh.sample(n, seed=int(rng.integers(1 << 30))), np.asarray(mesh.vertices)]
    if link == 8:
        pts.append(finger_points(n, rng))
    return np.vstack(pts)


def fit(points, k, seed):
    centers, labels = kmeans2(points, k, seed=seed, minit="++")
    spheres = []
    for i in range(k):
        mine = points[labels == i]
        if len(mine) == 0:
            continue
        # Shrink the enclosing sphere a little by moving the centre to the bounding-box middle.
        c = 0.5 * (mine.min(axis=0) + mine.max(axis=0))
        r = np.linalg.norm(mine - c, axis=1).max()
        c2 = centers[i]
        r2 = np.linalg.norm(mine - c2, axis=1).max()
        if r2 < r:
            c, r = c2, r2
        spheres.append((c, r + MARGIN))
    return spheres


def coverage(points, spheres):
    c = np.array([s[0] for s in spheres])
    r = np.array([s[1] for s in spheres])
    d = np.linalg.norm(points[:, None, :] - c[None, :, :], axis=2) - r[None, :]
    worst = d.min(axis=1)
    return float((worst <= 0).mean()), float(worst.max())


def main():
    rng = np.random.default_rng(20261213)
    rows = []
    report = []
    for link in range(9):
        pts = link_points(link, 6000, rng)
        spheres = fit(pts, COUNTS[link], seed=link + 1)
        check = link_points(link, 40000, rng)
        frac, worst = coverage(check, spheres)
        report.append(f"# link {link}: {len(spheres)} spheres, covers {100 * frac:.3f}% of a fresh 40k-point sample (worst miss {1000 * max(worst, 0):.2f} mm)")
        for c, r in spheres:
            rows.append(f"{link},{c[0]:.4f},{c[1]:.4f},{c[2]:.4f},{r:.4f}")
    print("\n".join(report))
    print("#")
    print("link,x,y,z,radius")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
