"""Pictures from the domains' own geometry: small RGB rasters of a state (what
``PachsEnv.render()`` returns: ``raster`` for PushT, ``toy_raster``, ``panda_raster``) and an SVG
of a whole PushT plan.

    import pachs, pachs.draw
    problem = {"domain": "pusht", "instance": 0}
    r = pachs.Planner().plan(problem)
    pachs.draw.plan_svg(problem, r.states, "plan.svg")
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import _native

_GOAL = (60, 160, 60)
_BLOCK = (70, 110, 200)
_PUSHER = (220, 60, 40)
_OBSTACLE = (90, 90, 90)


def config(problem: Mapping[str, Any]) -> dict[str, Any]:
    """The whole PushT configuration of ``problem`` (workspace, start, goal, obstacles,
    physics), as the domain builds it."""
    return json.loads(_native.pusht_config(json.dumps(dict(problem))))


def t_polygons(x: float, y: float, yaw: float) -> list[np.ndarray]:
    """The T's two rectangles (4x2 corner arrays, metres) at pose (x, y, yaw)."""
    return [np.asarray(p, dtype=np.float64) for p in _native.t_polygons_at(x, y, yaw)]


def _inside(poly: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Points inside the convex polygon ``poly`` (corners in either winding)."""
    sign = None
    inside = np.ones(px.shape, dtype=bool)
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % len(poly)]
        c = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
        if sign is None:
            sign = np.sign(np.sum((x1 - x0) * (poly[:, 1] - y0) - (y1 - y0) * (poly[:, 0] - x0)))
        inside &= c * sign >= 0
    return inside


def raster(cfg: Mapping[str, Any], state: Sequence[float], size: int = 96) -> np.ndarray:
    """A (size, size, 3) uint8 top view of PushT state ``[pusher x, y, block x, y, yaw]``:
    ``cfg``'s workspace at one scale on both axes (centred; the margin of the shorter side is
    white), the goal T (green), obstacles (grey), the block (blue), the pusher (red); +y up."""
    x0, y0, x1, y1 = cfg["workspace"]
    span = max(x1 - x0, y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    x0, x1, y0, y1 = cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2
    xs = x0 + (np.arange(size) + 0.5) * (x1 - x0) / size
    ys = y1 - (np.arange(size) + 0.5) * (y1 - y0) / size
    px, py = np.meshgrid(xs, ys)
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    g = cfg["goal"]
    for poly in t_polygons(g["x"], g["y"], g["yaw"]):
        img[_inside(poly, px, py)] = _GOAL
    for o in cfg.get("obstacles", []):
        if o["type"] == "disc":
            (cx, cy), r = o["center"], o["radius"]
            img[(px - cx) ** 2 + (py - cy) ** 2 <= r * r] = _OBSTACLE
        elif o["type"] == "box":
            (cx, cy), (hx, hy), a = o["center"], o["half"], o.get("yaw", 0.0)
            u, v = np.cos(a) * (px - cx) + np.sin(a) * (py - cy), -np.sin(a) * (px - cx) + np.cos(a) * (py - cy)
            img[(np.abs(u) <= hx) & (np.abs(v) <= hy)] = _OBSTACLE
    s = list(map(float, state))
    for poly in t_polygons(s[2], s[3], s[4]):
        img[_inside(poly, px, py)] = _BLOCK
    r = cfg["physics"]["pusher_radius"]
    img[(px - s[0]) ** 2 + (py - s[1]) ** 2 <= max(r, (x1 - x0) / size) ** 2] = _PUSHER
    return img


def _segment_distance(px: np.ndarray, py: np.ndarray, a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Each pixel's distance to the segment a-b."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(dx * dx + dy * dy, 1e-18), 0.0, 1.0)
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def _grid(x0: float, x1: float, y0: float, y1: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres of a (size, size) view of [x0, x1] x [y0, y1], +y up."""
    xs = x0 + (np.arange(size) + 0.5) * (x1 - x0) / size
    ys = y1 - (np.arange(size) + 0.5) * (y1 - y0) / size
    return np.meshgrid(xs, ys)


def toy_raster(cfg: Mapping[str, Any], state: Sequence[float], size: int = 96) -> np.ndarray:
    """A (size, size, 3) uint8 picture of toy state ``[x, y]`` in the configuration ``cfg``
    (``Env.picture()``): the box, the discs (grey), the goal disc (green), the point (red)."""
    w, h = float(cfg["width"]), float(cfg["height"])
    span = max(w, h)
    px, py = _grid((w - span) / 2, (w + span) / 2, (h - span) / 2, (h + span) / 2, size)
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    img[(px < 0) | (px > w) | (py < 0) | (py > h)] = (235, 235, 235)
    for d in cfg["obstacles"]:
        img[(px - d["x"]) ** 2 + (py - d["y"]) ** 2 <= d["r"] ** 2] = _OBSTACLE
    (gx, gy), gr = cfg["goal"], cfg["goal_radius"]
    img[(px - gx) ** 2 + (py - gy) ** 2 <= gr * gr] = _GOAL
    x, y = float(state[0]), float(state[1])
    r = max(0.015 * span, 1.5 * span / size)
    img[(px - x) ** 2 + (py - y) ** 2 <= r * r] = _PUSHER
    return img


# The Panda's two views: (world axes drawn right and up, range [right min, right max, up min,
# up max] in metres), top then side, one scale.
_PANDA_VIEWS = ((0, 1, (-0.4, 1.1, -0.75, 0.75)), (0, 2, (-0.4, 1.1, -0.15, 1.35)))
_TABLE = (217, 203, 179)
_SHELF = (139, 111, 78)
_ARM = (31, 78, 156)


def panda_chain(q: Sequence[float]) -> np.ndarray:
    """The arm's link chain at joint angles ``q`` (7): base, joint frames, flange, TCP, as an
    (n, 3) array of world positions (metres)."""
    return np.asarray(_native.panda_chain([float(v) for v in q]), dtype=np.float64)


def panda_raster(picture: Mapping[str, Any], q: Sequence[float], size: int = 96) -> np.ndarray:
    """A (size, 2 * size, 3) uint8 picture of the Panda at joint angles ``q`` in the problem
    ``picture`` (``Env.picture()``): the top view (x right, y up) beside the side view (x right,
    z up); obstacles as their world bounds (the table tan, left out of the top view, the shelf
    brown; spheres as discs), the goal tolerance (green), the arm's link chain (blue) and the
    TCP (red)."""
    chain = panda_chain(q)
    views = []
    for a, b, (u0, u1, v0, v1) in _PANDA_VIEWS:
        px, py = _grid(u0, u1, v0, v1, size)
        img = np.full((size, size, 3), 255, dtype=np.uint8)
        for o in picture["obstacles"]:
            table = o.get("name") == "table"
            if table and b == 1:
                continue
            if o["type"] == "sphere":
                c, r = o["xyz"], o["radius"]
                img[(px - c[a]) ** 2 + (py - c[b]) ** 2 <= r * r] = _OBSTACLE
            else:
                lo, hi = o["lo"], o["hi"]
                img[(px >= lo[a]) & (px <= hi[a]) & (py >= lo[b]) & (py <= hi[b])] = _TABLE if table else _SHELF
        g, tol = picture["goal"], picture["goal_tolerance"]
        img[(px - g[a]) ** 2 + (py - g[b]) ** 2 <= tol * tol] = _GOAL
        thick = max(0.025, 1.0 * (u1 - u0) / size)
        for p0, p1 in zip(chain[:-1], chain[1:]):
            img[_segment_distance(px, py, (p0[a], p0[b]), (p1[a], p1[b])) <= thick] = _ARM
        t = chain[-1]
        img[(px - t[a]) ** 2 + (py - t[b]) ** 2 <= (1.5 * thick) ** 2] = _PUSHER
        views.append(img)
    return np.concatenate(views, axis=1)


def plan_svg(problem: Mapping[str, Any], states: np.ndarray, path: str | Path, title: str = "") -> Path:
    """An SVG of a PushT plan through ``states`` (n, 5): the workspace, obstacles, the goal T,
    the block's poses fading in and the pusher's path, drawn by the library's renderer (the
    picture ``pachs render`` draws)."""
    s = np.ascontiguousarray(states, dtype=np.float64)
    p = Path(path)
    p.write_text(_native.pusht_plan_svg(json.dumps(dict(problem)), s, title))
    return p


def write_png(img: np.ndarray, path: str | Path) -> Path:
    """Writes an (h, w, 3) uint8 image as PNG (zlib, no imaging library)."""
    import struct
    import zlib

    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    p = Path(path)
    p.write_bytes(png)
    return p
