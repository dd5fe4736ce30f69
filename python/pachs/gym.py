"""Our domains as Gymnasium environments, stepped in Rust.

    import gymnasium as gym
    import pachs.gym  # registers the ids below
    env = gym.make("pachs/PushT-v0", variant="random")
    obs, info = env.reset(seed=3)

* ``pachs/PushT-v0`` (``variant``: ``fixed``, ``random``, ``obstacles``): ``reset(seed=k)``
  starts the fresh instance ``k`` of the variant (``instance_seed``, as ``pachs plan
  --instance-seed`` draws it: held out from the test set); without a seed, one drawn from the
  environment's generator.
* ``pachs/PandaShelf-v0``: ``reset(seed=k)`` starts instance ``k`` of the shelf task (the
  test set is instances 0-99).
* ``pachs/Toy-v0``: the toy domain's ``wall`` problem whatever the seed (one problem).

Observations are the domain's own (what the shipped models read: 6 values on the toy, 16 on
the Panda, 14 on PushT), float32. Actions are the domain's (a 2-D pusher displacement, 7 joint
increments), clipped to their bounds. The reward is the negated edge cost (the cost the search
accumulates); a refused edge (a collision, leaving the workspace) is not taken, as in the
trainer's environments: the state stays, at the reward ``-collision_cost`` of the domain's
training config (1 on the toy and the Panda, 5 on PushT); ``terminated`` at the goal, ``truncated`` after the
domain's default horizon (PushT 200 steps, the others 100) unless ``horizon`` is given.
``info`` holds ``valid``, ``cost``, ``distance_to_goal`` and ``state`` (the domain's state
layout, what ``Planner.plan(start=...)`` takes).

:class:`PachsVectorEnv` and :func:`make_vec` step many environments in one Rust call per
vector step (``gymnasium.vector.VectorEnv``, next-step autoreset: one more call per environment
that starts a new episode).
"""

from __future__ import annotations

import json
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from . import _native

def _problem_of(domain: str, variant: Optional[str]) -> Callable[[int], dict[str, Any]]:
    if domain == "pusht":
        v = variant or "fixed"
        if v not in ("fixed", "random", "obstacles"):
            raise ValueError(f"unknown PushT variant {v!r} (fixed, random, obstacles)")
        return lambda seed: {"domain": "pusht", "variant": v, "instance_seed": seed}
    if variant is not None:
        raise ValueError(f"variant is PushT's, not {domain}'s")
    if domain == "panda-shelf":
        return lambda seed: {"domain": "panda-shelf", "instance": seed}
    if domain == "toy":
        return lambda seed: {"domain": "toy"}
    raise ValueError(f"unknown domain {domain!r} (toy, panda-shelf, pusht)")


def _spaces(env: Any) -> tuple[spaces.Box, spaces.Box]:
    """The observation and action spaces of a native environment that has been reset."""
    obs_dim, low, high = env.spaces()
    obs = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act = spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)
    return obs, act


class PachsEnv(gym.Env):
    """One environment of a domain (see the module's docs). Each renders ``rgb_array``: PushT
    and the toy a 96x96 top view (``pachs.draw.raster``, ``pachs.draw.toy_raster``), the Panda a
    96x192 top and side view (``pachs.draw.panda_raster``)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, domain: str = "pusht", variant: Optional[str] = None, horizon: Optional[int] = None,
                 render_mode: Optional[str] = None):
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: the environments render 'rgb_array'")
        self.domain = domain
        self.render_mode = render_mode
        self._problem = _problem_of(domain, variant)
        self._env = _native.Env(horizon)
        self._env.reset(json.dumps(self._problem(0)))
        self.observation_space, self.action_space = _spaces(self._env)
        self._picture: Optional[dict] = None
        self._state = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        k = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31))
        problem = (options or {}).get("problem") or self._problem(k)
        if problem.get("domain") != self.domain:
            raise ValueError(f"options['problem'] is a {problem.get('domain')} problem; this environment is {self.domain}")
        obs, state = self._env.reset(json.dumps(problem))
        self._state = state
        # What render() draws the states on (the domain's own geometry, read once an episode).
        self._picture = json.loads(self._env.picture()) if self.render_mode == "rgb_array" else None
        return obs, {"state": state, "problem": problem}

    def step(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        obs, reward, terminated, truncated, (valid, cost, dist, state) = self._env.step(a.tolist())
        info = {"valid": valid, "cost": cost, "distance_to_goal": dist, "state": state}
        self._state = state
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array" or self._picture is None:
            return None
        from . import draw

        draw_state = {"pusht": draw.raster, "toy": draw.toy_raster, "panda-shelf": draw.panda_raster}[self.domain]
        return draw_state(self._picture, self._state)


class PachsVectorEnv(VectorEnv):
    """``num_envs`` environments of one domain, stepped together in Rust. Next-step autoreset:
    the step after an episode ended resets that environment (its action is ignored) and
    returns the new episode's first observation with reward 0."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, domain: str = "pusht", variant: Optional[str] = None,
                 horizon: Optional[int] = None):
        self.num_envs = num_envs
        self.domain = domain
        self._problem = _problem_of(domain, variant)
        self._env = _native.VecEnv(num_envs, horizon)
        probe = _native.Env(horizon)
        probe.reset(json.dumps(self._problem(0)))
        self.single_observation_space, self.single_action_space = _spaces(probe)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._done = np.zeros(num_envs, dtype=bool)

    def _seeds(self, seed: Any) -> list[int]:
        if seed is None:
            return [int(self.np_random.integers(0, 2**31)) for _ in range(self.num_envs)]
        if isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != self.num_envs:
                raise ValueError(f"{len(seed)} seeds for {self.num_envs} environments")
            return [int(s) for s in seed]
        return [int(seed) + i for i in range(self.num_envs)]

    def reset(self, *, seed: Any = None, options: Optional[dict] = None):
        """Resets every environment: environment ``i`` with ``seed + i`` (or ``seed[i]`` of a
        list); later autoresets draw their seeds from ``np_random``, which this seed (or the
        list's first) seeds."""
        if seed is not None:
            super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else int(seed[0]))
        seeds = self._seeds(seed)
        obs = np.stack([self._env.reset(i, json.dumps(self._problem(s))) for i, s in enumerate(seeds)])
        self._done[:] = False
        return obs, {}

    def step(self, actions):
        a = np.ascontiguousarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        # Next-step autoreset: the environments whose episode ended last step are not stepped
        # (their actions are ignored); they start anew and answer their first observation.
        done = self._done.copy()
        obs, reward, terminated, truncated, valid = self._env.step(a, done.tolist())
        for i in np.flatnonzero(done):
            obs[i] = self._env.reset(int(i), json.dumps(self._problem(int(self.np_random.integers(0, 2**31)))))
        self._done = terminated | truncated
        ones = np.ones(self.num_envs, dtype=bool)
        return obs, reward, terminated, truncated, {"valid": valid, "_valid": ones}


def make_vec(num_envs: int, domain: str = "pusht", **kw: Any) -> PachsVectorEnv:
    """``num_envs`` environments of ``domain`` stepped together in Rust."""
    return PachsVectorEnv(num_envs, domain, **kw)


def _register() -> None:
    for env_id, kwargs in (("pachs/PushT-v0", {"domain": "pusht"}),
                           ("pachs/PandaShelf-v0", {"domain": "panda-shelf"}),
                           ("pachs/Toy-v0", {"domain": "toy"})):
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="pachs.gym:PachsEnv", kwargs=kwargs,
                         vector_entry_point="pachs.gym:PachsVectorEnv")


_register()
