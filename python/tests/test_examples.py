"""The two examples a new user runs: plan PushT with the shipped model and draw the plan; a
random policy on our PushT as a Gymnasium environment. And the environment's picture."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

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
