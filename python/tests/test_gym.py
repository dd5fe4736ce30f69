"""Our domains as Gymnasium environments: Gymnasium's own checker passes, resets are
reproducible, the reward is the negated edge cost, a plan replayed as actions reaches the goal,
and the vectorised form steps as the same environments stepped one by one."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pachs
import pachs.gym  # noqa: F401  (registers the ids)

EDGES = 60_000  # enough for fresh random-goal instance 2 with the shipped model

IDS = [("pachs/PushT-v0", {"variant": "fixed"}), ("pachs/PushT-v0", {"variant": "random"}),
       ("pachs/PushT-v0", {"variant": "obstacles"}), ("pachs/PandaShelf-v0", {}), ("pachs/Toy-v0", {})]


@pytest.mark.parametrize("env_id, kw", IDS)
def test_gymnasiums_checker_passes(env_id, kw):
    env = gym.make(env_id, render_mode="rgb_array", **kw)
    check_env(env.unwrapped)  # its render check included


@pytest.mark.parametrize("env_id, kw", IDS)
def test_reset_with_a_seed_is_reproducible_and_seeds_differ(env_id, kw):
    env = gym.make(env_id, **kw).unwrapped
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    if env_id != "pachs/Toy-v0":  # the toy is one problem
        c, _ = env.reset(seed=6)
        assert not np.array_equal(a, c)


def test_the_reward_is_the_negated_edge_cost_and_a_plan_reaches_the_goal():
    """Plan fresh PushT instance 2 (random goal) with the shipped model, then replay the plan's
    actions in the environment reset with seed 2: the same states, rewards equal to the plan's
    negated costs, terminated at the last action."""
    planner = pachs.Planner()
    env = gym.make("pachs/PushT-v0", variant="random").unwrapped
    obs, info = env.reset(seed=2)
    # One thread, a seed and an edge budget: the same search on any machine, however loaded.
    r = planner.plan(info["problem"], budget={"max_edges": EDGES}, params={"threads": 1, "seed": 1})
    assert r.solved, r.status
    np.testing.assert_allclose(info["state"], r.states[0], atol=1e-12)
    for i, a in enumerate(r.actions):
        obs, reward, terminated, truncated, info = env.step(a)
        assert info["valid"]
        assert reward == pytest.approx(-r.costs[i], abs=1e-9)
        np.testing.assert_allclose(info["state"], r.states[i + 1], atol=1e-9)
        assert terminated == (i == len(r.actions) - 1)
        if terminated:
            break
    assert terminated


def test_a_refused_edge_is_not_taken_at_the_collision_cost():
    """The toy's start faces the wall: pushing into it until an edge is refused gives the toy's
    training collision cost (1) as a negative reward and leaves the state where it was, without
    ending the episode (the trainer's rule)."""
    env = gym.make("pachs/Toy-v0").unwrapped
    _, info = env.reset(seed=0)
    for _ in range(50):
        before = info["state"]
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if not info["valid"]:
            assert not terminated and reward == -1.0
            np.testing.assert_array_equal(info["state"], before)
            return
        assert not terminated
    pytest.fail("the toy's wall never refused an edge")


@pytest.mark.parametrize("domain, variant", [("pusht", "random"), ("panda-shelf", None)])
def test_a_vectorised_rollout_equals_single_environments_stepped_one_by_one(domain, variant):
    n, steps = 4, 60
    vec = pachs.gym.make_vec(n, domain, variant=variant, horizon=25)
    singles = [pachs.gym.PachsEnv(domain, variant, horizon=25) for _ in range(n)]
    obs, _ = vec.reset(seed=10)
    one = [e.reset(seed=10 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(one))
    rng = np.random.default_rng(0)
    # An environment is compared until its first episode ends (the vector then autoresets it
    # with a seed of its own drawing).
    retired = np.zeros(n, dtype=bool)
    compared = 0
    for _ in range(steps):
        a = rng.uniform(vec.single_action_space.low, vec.single_action_space.high,
                        (n, vec.single_action_space.shape[0])).astype(np.float32)
        obs, rew, term, trunc, _ = vec.step(a)
        for i, e in enumerate(singles):
            if retired[i]:
                continue
            o, r, t, tr, _ = e.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (rew[i], term[i], trunc[i]) == (r, t, tr)
            compared += 1
        retired |= term | trunc
        if retired.all():
            break
    assert compared >= n * 10, compared


def test_bad_actions_are_refused():
    env = gym.make("pachs/PushT-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(pachs.BadRequestError, match="2 values"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(pachs.BadRequestError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="variant"):
        pachs.gym.PachsEnv("pusht", "sideways")


def test_gymnasiums_make_vec_builds_the_rust_stepped_vector():
    v = gym.make_vec("pachs/PushT-v0", num_envs=4, vectorization_mode="vector_entry_point", variant="random")
    assert isinstance(v, pachs.gym.PachsVectorEnv) and v.num_envs == 4
    obs, _ = v.reset(seed=1)
    assert obs.shape == (4, 14) and obs.dtype == np.float32
    o, r, t, tr, _ = v.step(v.action_space.sample())
    assert o.shape == (4, 14) and r.shape == (4,) and t.dtype == bool


def test_the_step_after_an_episode_ended_is_the_next_step_autoreset():
    """An environment whose episode ended (a horizon of 3 truncates it) is not stepped on the
    next vector step: it answers a fresh first observation with reward 0, not done, and then
    plays its new episode."""
    vec = pachs.gym.make_vec(2, "pusht", variant="random", horizon=3)
    vec.reset(seed=0)
    a = np.zeros((2, 2), np.float32)
    a[:, 0] = 0.5
    for _ in range(2):
        _, _, term, trunc, _ = vec.step(a)
        assert not (term | trunc).any()
    _, _, term, trunc, _ = vec.step(a)
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, info = vec.step(a)
    assert (rew == 0).all() and not (term | trunc).any() and info["_valid"].all()
    assert obs.shape == (2, 14)
    # The new episodes are the instances of the seeds the vector drew from its np_random
    # (seeded by reset(seed=0)), one per environment in order.
    draw = np.random.default_rng(0)
    for i in range(2):
        first, _ = pachs.gym.PachsEnv("pusht", "random", horizon=3).reset(seed=int(draw.integers(0, 2**31)))
        np.testing.assert_array_equal(obs[i], first)
    for _ in range(2):
        _, rew2, term2, trunc2, _ = vec.step(a)
        assert (rew2 <= 0).all() and not (term2 | trunc2).any()
    _, _, term3, trunc3, _ = vec.step(a)
    assert trunc3.all(), "the new episodes count their own horizon (3 steps)"
