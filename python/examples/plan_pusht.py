"""Plans a PushT problem with the shipped model and draws the plan.

    python python/examples/plan_pusht.py [--variant random] [--instance-seed 7] [--out plan.svg]
"""

import argparse

import pachs
import pachs.draw


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", default="random", choices=["fixed", "random", "obstacles"])
    ap.add_argument("--instance-seed", type=int, default=7)
    ap.add_argument("--budget-s", type=float, default=10.0, help="wall-clock limit")
    ap.add_argument("--max-edges", type=int, help="an edge budget as well")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="plan.svg")
    a = ap.parse_args()
    planner = pachs.Planner()
    problem = {"domain": "pusht", "variant": a.variant, "instance_seed": a.instance_seed}
    budget = {"time_limit_s": a.budget_s}
    if a.max_edges is not None:
        budget = {"time_limit_s": 60.0, "max_edges": a.max_edges}
    r = planner.plan(problem, budget=budget, params={"threads": a.threads, "seed": 1})
    print(f"{r.status}: {r.steps} actions, cost {r.cost:.3f}, {r.planning_time_s:.2f} s, "
          f"{r.report['edges_evaluated']} edges")
    if r.solved:
        planner.verify(r)  # replays the plan through the domain
    title = f"PushT {a.variant}, fresh instance {a.instance_seed}: {r.status} in {r.steps} actions"
    print("drew", pachs.draw.plan_svg(problem, r.states, a.out, title))


if __name__ == "__main__":
    main()
