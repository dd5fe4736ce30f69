#!/usr/bin/env python3
"""The ManiSkill bridge for real (cli/tests/maniskill.rs runs this with the bridge's venv): short
PushT-v1 episodes, ManiSkill executing, `pachs serve` on 127.0.0.1 planning over HTTP.

Asserts the state mapping (the T's pose the bridge reads equals ManiSkill's own reading, and
the plan starts at the state sent), our `maniskill` success raster against ManiSkill's own
`pseudo_render_intersection` on every observed pose, that the executed TCP follows the planned
pusher path (cross-track), that the obstacles stand where our instance puts them, and that each episode's
result is ManiSkill's own success flag. Exits non-zero on the first failure.
"""

import json
import math
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
BIN = os.environ["PACHS_BIN"]


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


# Median cross-track error allowed on free moves: at pachs's own pace (one 2 cm action per
# 50 ms step) the servo keeps within about 1-3 mm; with the default 3 free actions (6 cm) per step,
# the arm's limit, about 10 mm (this test's obstacle episode, measured 8-10 mm).
TRACK_TOLERANCE = {1: 0.005, 3: 0.015}


def segment_distance(p, a, b):
    ax, ay = b[0] - a[0], b[1] - a[1]
    l2 = ax * ax + ay * ay
    t = 0.0 if l2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / l2))
    return math.hypot(p[0] - a[0] - t * ax, p[1] - a[1] - t * ay)


def run(*args):
    out = subprocess.run(
        [sys.executable, os.path.join(HERE, "pachs_maniskill.py"), "--pachs", BIN, "--trace", "--json", *args],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def raster(pose, goal):
    out = subprocess.run(
        [BIN, "pusht", "overlap", "--pose", ",".join(map(str, pose)), "--goal", ",".join(map(str, goal)),
         "--rule", "maniskill", "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)["overlap"]


def check_episode(e, goal, free_per_step):
    assert e["steps"] >= 1 and e["plans"] >= 1, e
    assert e["state_mapping_error"] < 1e-9, f"a plan does not start at the state sent: {e['state_mapping_error']}"
    free_err = []
    for i, t in enumerate(e["trace"]):
        ms, ob = t["maniskill_tee"], t["observed"]
        # The state mapping, on every step: the T's pose the bridge reads is ManiSkill's own.
        assert abs(ms[0] - ob[2]) < 1e-6 and abs(ms[1] - ob[3]) < 1e-6, (ms, ob)
        assert abs(wrap(ms[2] - ob[4])) < 1e-3, f"yaw: ManiSkill {ms[2]}, the bridge {ob[4]}"
        # Our raster against ManiSkill's `pseudo_render_intersection` (every 4th step and the
        # last: each check is a process), and its success decision against ManiSkill's flag.
        if i % 4 == 0 or i == len(e["trace"]) - 1:
            ours = raster(ob[2:5], goal)
            assert abs(ours - t["inter_area"]) <= 2 / 825 + 1e-9, f"raster: ours {ours}, ManiSkill {t['inter_area']} at {ob}"
            if abs(ours - 0.9) > 2 / 825:
                assert (ours >= 0.9) == t["success"], (ours, t)
        if t.get("free") and t["actions"] > 0:
            # How far the TCP ends from the planned pusher path of its step (the segment from
            # where the step began to its target): the cross-track error of a free move.
            free_err.append(segment_distance(ob[0:2], t["before"][0:2], t["target"]))
    assert free_err, "no free move to measure the tracking on"
    med = statistics.median(free_err)
    assert med < TRACK_TOLERANCE[free_per_step], f"the TCP misses the planned pusher path by {med * 1e3:.1f} mm (median)"
    # The episode's result is ManiSkill's own flag: the last step's `info["success"]` and
    # `evaluate()` of the final scene.
    assert e["success"] == e["trace"][-1]["success"] == e["maniskill_success_final"], e
    assert e["end"] in ("success", "step-limit"), e
    if e["success"]:
        assert e["first_success_step"] == e["steps"], e
    return med


def main():
    fixed = run("--variant", "fixed", "--seeds", "0-0", "--max-steps", "30", "--budget-s", "1",
                "--free-per-step", "1")
    (e,) = fixed["episodes"]
    med = check_episode(e, [-0.156, -0.1, 5 * math.pi / 3], 1)
    print(f"fixed seed 0: {e['end']} after {e['steps']} steps, {e['plans']} plans; tracking {med * 1e3:.2f} mm", file=sys.stderr)
    obst = run("--variant", "obstacles", "--seeds", "3-3", "--max-steps", "20", "--budget-s", "1")
    (e,) = obst["episodes"]
    inst = json.loads(subprocess.run([BIN, "pusht", "instances", "--variant", "obstacles", "--instance-seed", "3"],
                                     check=True, capture_output=True, text=True).stdout)["instances"][0]
    want = [o["center"] for o in inst["obstacles"]]
    got = e["obstacles_in_scene"]
    assert len(got) == len(want) and all(math.dist(a, b) < 1e-6 for a, b in zip(got, want)), (got, want)
    b = inst["start"]["block"]
    first = e["trace"][0]["observed"]
    # The T starts at the instance's start (one 50 ms step of pushing at most has passed).
    assert math.dist(first[2:4], [b["x"], b["y"]]) < 0.03, (first, b)
    g = inst["goal"]
    med = check_episode(e, [g["x"], g["y"], g["yaw"]], 3)
    print(f"obstacles seed 3: {e['end']} after {e['steps']} steps; obstacles at {got}; tracking {med * 1e3:.2f} mm", file=sys.stderr)
    print("bridge test: ok", file=sys.stderr)


if __name__ == "__main__":
    main()
