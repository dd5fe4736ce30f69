#!/usr/bin/env python3
"""One-step prediction error of the planning model against an execution: for every executed
action that moved the block (contact steps), the planning model's successor of the observed
state (POST /v1/simulate on a running `pachs serve`, one action) against the state observed
after it. Takes the bridge's `--trace` JSON (ManiSkill executing) or `pachs closed-loop --json`
outputs (one of our execution worlds), so that the two are measured the same way.

  python prediction_error.py --server http://127.0.0.1:PORT --bridge run.json
  python prediction_error.py --server ... --closed-loop ep0.json ep1.json ...

Prints JSON: contact steps, the block's position error (median, p90, metres), its yaw error
(median, p90, radians), and per push direction (+x, -x, +y, -y: the pusher's dominant
displacement) the realised-over-predicted block motion along the predicted motion (median).
"""

import argparse
import json
import math
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from pachs_maniskill import Pachs, PachsError, problem_for, wrap  # noqa: E402


def quantile(v, q):
    v = sorted(v)
    return v[int(q * (len(v) - 1))] if v else None


def direction(s0, s1):
    dx, dy = s1[0] - s0[0], s1[1] - s0[1]
    if abs(dx) >= abs(dy):
        return "+x" if dx > 0 else "-x"
    return "+y" if dy > 0 else "-y"


def measure(client, steps, problem_of):
    """steps: (state before, action, state observed after, goal/obstacles instance)."""
    pos, yaw, ratio = [], [], {"+x": [], "-x": [], "+y": [], "-y": []}
    refused = 0
    for s0, a, s1, inst in steps:
        try:
            sim = client.simulate(problem_of(s0, inst), [a])
        except PachsError as e:
            if e.status != 400:
                raise
            refused += 1  # a state the planning model refuses
            continue
        if sim["refused_at"] is not None:
            continue
        p = sim["states"][1]
        moved_pred = math.hypot(p[2] - s0[2], p[3] - s0[3])
        moved_obs = math.hypot(s1[2] - s0[2], s1[3] - s0[3])
        if max(moved_pred, moved_obs) < 5e-4:
            continue
        pos.append(math.hypot(p[2] - s1[2], p[3] - s1[3]))
        yaw.append(abs(wrap(p[4] - s1[4])))
        if moved_pred >= 2e-3:
            along = ((s1[2] - s0[2]) * (p[2] - s0[2]) + (s1[3] - s0[3]) * (p[3] - s0[3])) / moved_pred
            ratio[direction(s0, p)].append(along / moved_pred)
    return {
        "contact_steps": len(pos),
        "refused_states": refused,
        "block_position_error_m": {"median": quantile(pos, 0.5), "p90": quantile(pos, 0.9)},
        "block_yaw_error_rad": {"median": quantile(yaw, 0.5), "p90": quantile(yaw, 0.9)},
        "realised_over_predicted": {k: {"n": len(v), "median": quantile(v, 0.5)} for k, v in ratio.items()},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--server", required=True)
    ap.add_argument("--bridge", help="the bridge's --trace JSON")
    ap.add_argument("--closed-loop", nargs="*", default=[], help="`pachs closed-loop --json` outputs")
    a = ap.parse_args()
    client = Pachs(a.server)
    steps = []
    if a.bridge:
        d = json.load(open(a.bridge))
        cfg = d["config"]
        args = argparse.Namespace(variant=cfg["variant"], success=cfg["success"], physics=cfg["physics"])
        for e in d["episodes"]:
            for t in e["trace"]:
                if t.get("actions") == 1:
                    steps.append((t["before"], t["executed"][0], t["observed"], None))
        out = measure(client, steps, lambda s, _i: problem_for(args, s, None))
        out["source"] = f"ManiSkill PushT-v1 ({a.bridge})"
    else:
        for path in a.closed_loop:
            e = json.load(open(path))
            st, ac = e["states"], e["actions"]
            for i, act in enumerate(ac):
                steps.append((st[i], act, st[i + 1], None))
        args = argparse.Namespace(variant="fixed", success="exact", physics='{}')
        out = measure(client, steps, lambda s, _i: problem_for(args, s, None))
        out["source"] = f"pachs closed-loop ({len(a.closed_loop)} episodes)"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
