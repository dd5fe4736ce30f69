"""The two examples a new user runs: plan PushT with the shipped model and draw the plan; a
random policy on our PushT as a Gymnasium environment. And the environments' pictures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import pachs
import pachs.draw
import pachs.gym  # noqa: F401

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str, cwd: Path) -> str:
    out = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_the_planning_example_plans_and_draws(tmp_path):
    text = run("plan_pusht.py", "--variant", "fixed", "--instance-seed", "1", "--max-edges", "60000",
               "--threads", "1", "--out", "plan.svg", cwd=tmp_path)
    assert text.startswith("solved:"), text
    svg = (tmp_path / "plan.svg").read_text()
    assert svg.startswith("<svg") and svg.count("<polygon") >= 6 and "<polyline" in svg


def test_the_random_policy_example_runs_and_writes_a_frame(tmp_path):
    text = run("random_policy.py", "--episodes", "2", "--frame", "frame.png", cwd=tmp_path)
    assert text.count("episode ") == 2, text
    assert (tmp_path / "frame.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_draws_the_goal_the_block_and_the_pusher():
    env = gym.make("pachs/PushT-v0", variant="obstacles", render_mode="rgb_array")
    _, info = env.reset(seed=4)
    img = env.render()
    assert img.shape == (96, 96, 3) and img.dtype == np.uint8
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    for c in (pachs.draw._GOAL, pachs.draw._BLOCK, pachs.draw._PUSHER, pachs.draw._OBSTACLE):
        assert c in colours, c
    # The block is drawn where the state puts it: the pixel under its pose origin is blue
    # (the origin lies inside the T's crossbar or stem).
    cfg = pachs.draw.config(info["problem"])
    x0, y0, x1, y1 = cfg["workspace"]
    span = max(x1 - x0, y1 - y0)  # one scale on both axes, centred
    left, top = (x0 + x1 - span) / 2, (y0 + y1 + span) / 2
    s = info["state"]
    col = int((s[2] - left) / span * 96)
    row = int((top - s[3]) / span * 96)
    near = img[max(0, row - 1):row + 2, max(0, col - 1):col + 2].reshape(-1, 3)
    assert any(tuple(c) == pachs.draw._BLOCK for c in near)


def pixel(value: float, lo: float, hi: float, size: int = 96) -> int:
    return min(size - 1, max(0, int((value - lo) / (hi - lo) * size)))


def colours_near(img: np.ndarray, row: int, col: int) -> set[tuple[int, ...]]:
    return {tuple(c) for c in img[max(0, row - 1):row + 2, max(0, col - 1):col + 2].reshape(-1, 3)}


def test_the_toy_renders_its_point_where_the_state_is():
    env = gym.make("pachs/Toy-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    pic = env._picture
    w, h = pic["width"], pic["height"]
    span = max(w, h)
    frames = []
    for a in ([1.0, 0.3], [1.0, 0.3], [0.2, 1.0]):
        _, _, _, _, info = env.step(np.asarray(a, np.float32))
        img = env.render()
        assert img.shape == (96, 96, 3) and img.dtype == np.uint8
        x, y = info["state"][:2]
        row = pixel(-(y - (h + span) / 2), 0, span)
        col = pixel(x, (w - span) / 2, (w + span) / 2)
        assert pachs.draw._PUSHER in colours_near(img, row, col), (x, y)
        frames.append(img)
    assert pachs.draw._GOAL in {tuple(c) for c in frames[0].reshape(-1, 3)}
    assert not np.array_equal(frames[0], frames[-1]), "the point moved"


def test_the_panda_renders_its_tcp_where_forward_kinematics_puts_it():
    env = gym.make("pachs/PandaShelf-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=3)
    pic = env._picture
    assert {o.get("name") for o in pic["obstacles"]} >= {"table"}
    frames = []
    for _ in range(3):
        _, _, _, _, info = env.step(np.full(7, 0.5, np.float32))
        img = env.render()
        assert img.shape == (96, 192, 3) and img.dtype == np.uint8
        chain = pachs.draw.panda_chain(info["state"])
        tcp, goal = chain[-1], np.asarray(pic["goal"])
        # The chain's TCP is the one the domain measures the goal distance from.
        assert abs(max(np.linalg.norm(tcp - goal) - pic["goal_tolerance"], 0.0) - info["distance_to_goal"]) < 1e-9
        for k, (a, b, (u0, u1, v0, v1)) in enumerate(pachs.draw._PANDA_VIEWS):
            row = pixel(-(tcp[b] - v1), 0, v1 - v0)
            col = 96 * k + pixel(tcp[a], u0, u1)
            assert pachs.draw._PUSHER in colours_near(img, row, col), (k, tcp)
        colours = {tuple(c) for c in img.reshape(-1, 3)}
        assert {pachs.draw._ARM, pachs.draw._SHELF, pachs.draw._TABLE} <= colours
        frames.append(img)
    assert not np.array_equal(frames[0], frames[-1]), "the arm moved"
    with pytest.raises(pachs.BadRequestError, match="finite"):
        pachs.draw.panda_chain([float("nan")] * 7)
