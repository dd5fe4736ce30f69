#!/usr/bin/env python3
"""The ManiSkill closed-loop table and plot from the suite's episode files.

  python bridges/maniskill/report.py docs/maniskill/runs --md docs/maniskill/table.md \
      --svg docs/maniskill/success_vs_step.svg

Reads `<variant>_<algo>.jsonl` (one episode per line, as `run.sh --out` writes them), prints a
Markdown table (successes within ManiSkill's 100-step limit, median steps of the successes,
plans and planning time per episode) and draws the cumulative success rate against the
episode's control step, one panel per variant.
"""

import argparse
import glob
import json
import os
import statistics

VARIANTS = ["fixed", "random", "obstacles"]
ALGOS = ["pachs", "parallel-rollout", "single-rollout"]
COLORS = {"pachs": "tab:blue", "parallel-rollout": "tab:orange", "single-rollout": "tab:green"}
PAPER = {  # the paper's closed-loop success, % (fixed / random / obstacles)
    "pachs": (100, 98, 37),
    "parallel-rollout": (87, 80, 21),
    "single-rollout": (90, 22, 10),
}


def load(folder):
    cells = {}
    for path in sorted(glob.glob(os.path.join(folder, "*.jsonl"))):
        name = os.path.basename(path)[: -len(".jsonl")]
        variant, _, algo = name.partition("_")
        with open(path) as f:
            eps = [json.loads(line) for line in f if line.strip()]
        cells[(variant, algo)] = eps
    return cells


def table(cells, limit):
    rows = ["| algorithm | variant | success (ManiSkill, <= %d steps) | paper | median steps (successes) | plans / episode | planning s / episode |" % limit,
            "|---|---|---|---|---|---|---|"]
    for algo in ALGOS:
        for vi, variant in enumerate(VARIANTS):
            eps = cells.get((variant, algo))
            if not eps:
                continue
            ok = [e for e in eps if e["success"] and e["steps"] <= limit]
            steps = [e["steps"] for e in ok]
            rows.append("| %s | %s | **%d / %d** | %d%% | %s | %.1f | %.1f |" % (
                algo, variant, len(ok), len(eps), PAPER[algo][vi],
                statistics.median(steps) if steps else "-",
                statistics.mean(e["plans"] for e in eps),
                statistics.mean(e["planning_time_s"] for e in eps)))
    return "\n".join(rows)


def plot(cells, path, limit):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for ax, variant in zip(axes, VARIANTS):
        for algo in ALGOS:
            eps = cells.get((variant, algo))
            if not eps:
                continue
            n = len(eps)
            ys = [sum(1 for e in eps if e["success"] and e["steps"] <= t) / n for t in range(limit + 1)]
            ax.plot(range(limit + 1), ys, label=f"{algo} ({n})", color=COLORS[algo])
        ax.set_title(f"PushT-v1, {variant}")
        ax.set_xlabel("control step (50 ms)")
        ax.set_xlim(0, limit)
        ax.set_ylim(0, 1.0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("episodes solved (ManiSkill's flag)")
    for ax in axes:
        if ax.lines:
            ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--md")
    ap.add_argument("--svg")
    ap.add_argument("--limit", type=int, default=100)
    a = ap.parse_args()
    cells = load(a.folder)
    t = table(cells, a.limit)
    print(t)
    if a.md:
        with open(a.md, "w") as f:
            f.write(t + "\n")
    if a.svg:
        plot(cells, a.svg, a.limit)


if __name__ == "__main__":
    main()
