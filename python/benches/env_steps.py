"""Environment steps per second: our PushT one environment at a time, the same stepped as a
vector in one Rust call per step, and (when installed) gym-pusht, a pure-Python PushT on pymunk
whose physics differ from ours (another simulator, its own 96x96 action scale and 10-step
frame skip), so its figure is a reference, not a like-for-like comparison.

    python python/benches/env_steps.py [--steps 20000] [--num-envs 16] > docs/bench_env_steps.json

Random actions, episodes reset as they end; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def single(steps: int) -> float:
    import pachs.gym

    env = pachs.gym.PachsEnv("pusht", "random")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    lo, hi = env.action_space.low, env.action_space.high
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(lo, hi).astype(np.float32))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vector(steps: int, n: int) -> float:
    import pachs.gym

    vec = pachs.gym.make_vec(n, "pusht", variant="random")
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    lo, hi = vec.single_action_space.low, vec.single_action_space.high
    rounds = max(1, steps // n)
    t0 = time.perf_counter()
    for _ in range(rounds):
        vec.step(rng.uniform(lo, hi, (n, lo.shape[0])).astype(np.float32))
    return rounds * n / (time.perf_counter() - t0)


def gym_pusht(steps: int) -> float | None:
    try:
        import gym_pusht  # noqa: F401
        import gymnasium as gym
    except ImportError:
        return None
    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--num-envs", type=int, default=16)
    a = ap.parse_args()
    out = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "steps": a.steps,
        "pachs_pusht_single_steps_per_s": single(a.steps),
        "pachs_pusht_vector_steps_per_s": vector(a.steps, a.num_envs),
        "num_envs": a.num_envs,
        "gym_pusht_steps_per_s": gym_pusht(max(1000, a.steps // 10)),
        "note": "gym-pusht is pymunk with its own physics, action scale and frame skip: a reference, not the same task",
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
