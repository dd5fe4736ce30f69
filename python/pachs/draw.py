"""PushT pictures from the domain's own geometry: a small RGB raster (what
``PachsEnv.render()`` returns) and an SVG of a whole plan.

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
