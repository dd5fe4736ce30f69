"""The Planner from Python: the same plans as `pachs plan --json`, NumPy out, typed errors that
leave the planner usable, the GIL released while a search runs, cancellation from another
thread, and verification of the plans it returns."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pytest

import pachs

ROOT = Path(__file__).resolve().parents[2]


def plan_in_thread(planner: pachs.Planner, problem: Mapping[str, Any], **kw: Any):
    """Starts ``planner.plan(problem, **kw)`` on a thread with a fresh :class:`CancelToken`;
    returns ``(thread, token, box)`` where ``box["result"]`` (or ``box["error"]``) is filled
    when the thread ends."""
    token = pachs.CancelToken()
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["result"] = planner.plan(problem, cancel=token, **kw)
        except pachs.PachsError as e:
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, token, box


@pytest.fixture(scope="module")
def planner() -> pachs.Planner:
    return pachs.Planner()


def test_the_shipped_models_travel_in_the_package(planner):
    w = pachs.shipped_weights()
    assert set(w) == {"panda-shelf", "pusht"}, w
    for path in w.values():
        assert path.exists() and path.with_suffix(".json").exists(), path
    assert planner.model_domains == ["panda-shelf", "pusht"]


def test_a_toy_plan_is_numpy_and_replays(planner):
    r = planner.plan({"domain": "toy"}, params={"threads": 1, "seed": 3}, budget={"max_edges": 20000})
    assert r.solved and r.status == "solved"
    assert r.states.dtype == np.float64 and r.states.shape == (r.steps + 1, 2)
    assert r.actions.dtype == np.float32 and r.actions.shape == (r.steps, 2)
    assert r.costs.shape == (r.steps,) and r.heuristic.shape == (r.steps,)
    assert abs(r.costs.sum() - r.cost) < 1e-9
    planner.verify(r)
    # A plan that was tampered with fails verification, by name.
    bad = pachs.PlanResult(**{**r.__dict__, "actions": r.actions * 0.5})
    with pytest.raises(pachs.BadRequestError, match="does not replay"):
        planner.verify(bad)


def test_rollouts_rank_no_edges(planner):
    r = planner.plan({"domain": "toy", "toy": {}}, algorithm="single-rollout")
    assert r.solved and r.heuristic is None


def _pachs_binary() -> Path | None:
    given = os.environ.get("PACHS_BIN")
    if given:
        return Path(given)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    for p in (target / "release" / "pachs", target / "debug" / "pachs"):
        if p.exists():
            return p
    return None


def test_a_seeded_one_thread_request_plans_as_the_command_line_does(planner):
    """PushT instance 3 with the shipped model, one thread, seed 5, 3000 edges: the same
    actions, costs and edge count from Python as from `pachs plan --json`."""
    binary = _pachs_binary()
    if binary is None:
        if os.environ.get("PACHS_REQUIRE_BINARY") == "1":
            pytest.fail("PACHS_REQUIRE_BINARY=1 but no pachs binary was found (PACHS_BIN)")
        pytest.skip("no pachs binary (set PACHS_BIN)")
    out = subprocess.run(
        [str(binary), "plan", "--domain", "pusht", "--instance", "3", "--threads", "1",
         "--seed", "5", "--budget-edges", "3000", "--json",
         "--weights", str(pachs.shipped_weights()["pusht"])],
        cwd=ROOT, capture_output=True, text=True, check=True,
    )
    cli = json.loads(out.stdout)
    r = planner.plan({"domain": "pusht", "instance": 3}, params={"threads": 1, "seed": 5},
                     budget={"max_edges": 3000})
    assert r.report["edges_evaluated"] == cli["edges_evaluated"]
    assert r.status == cli["status"]
    np.testing.assert_array_equal(r.actions, np.asarray(cli["plan"]["actions"], dtype=np.float32))
    np.testing.assert_array_equal(r.costs, np.asarray(cli["plan"]["costs"]))
    np.testing.assert_array_equal(r.states, np.asarray(cli["plan"]["states"]))


@pytest.mark.parametrize(
    "problem, kw, error, words",
    [
        ({"domain": "mars"}, {}, pachs.BadRequestError, "mars"),
        ({"domain": "toy", "variant": "fixed"}, {}, pachs.BadRequestError, "variant"),
        ({"domain": "pusht", "instance": 0}, {"params": {"threads": 0}}, pachs.BadRequestError, "threads"),
        ({"domain": "pusht", "instance": 0}, {"params": {"bogus": 1}}, pachs.BadRequestError, "bogus"),
        ({"domain": "pusht", "instance": 0}, {"start": [0.0, 0.0]}, pachs.BadRequestError, "5"),
        ({"domain": "pusht", "instance": 0}, {"start": [float("nan")] * 5}, pachs.BadRequestError, "finite"),
        ({"domain": "pusht", "instance": 0}, {"budget": {"time_limit_s": -1}}, pachs.BadRequestError, "time_limit_s"),
        ({"domain": "panda-shelf", "goal": [9.0, 9.0, 9.0]}, {}, pachs.DomainError, "goal"),
        ({"domain": "toy"}, {"algorithm": "dijkstra"}, pachs.BadRequestError, "dijkstra"),
    ],
)
def test_bad_input_raises_the_typed_error_and_the_planner_still_plans(planner, problem, kw, error, words):
    with pytest.raises(error) as e:
        planner.plan(problem, **kw)
    assert isinstance(e.value, pachs.PachsError)
    assert words in str(e.value), str(e.value)
    assert planner.plan({"domain": "toy", "toy": {}}, algorithm="single-rollout").solved


def test_a_truncated_weights_file_is_a_model_error(tmp_path):
    src = pachs.shipped_weights()["pusht"]
    cut = tmp_path / "pusht.safetensors"
    cut.write_bytes(src.read_bytes()[: 10_000])
    (tmp_path / "pusht.json").write_bytes(src.with_suffix(".json").read_bytes())
    with pytest.raises(pachs.ModelError):
        pachs.Planner({"pusht": cut})
    with pytest.raises(pachs.ModelError, match="unknown domain"):
        pachs.Planner({"mars": src})
    with pytest.raises(pachs.BadRequestError, match="backend"):
        pachs.Planner({}, backend="abacus")
    for t in (0.0, -1.0, float("nan"), 1e20):
        with pytest.raises(pachs.BadRequestError, match="max_time_limit_s"):
            pachs.Planner({}, max_time_limit_s=t)


def test_the_gil_is_released_while_a_search_runs(planner):
    """While a search plans on another thread, this thread keeps running Python."""
    t, token, box = plan_in_thread(
        planner, {"domain": "toy", "toy": _endless_toy()},
        params={"threads": 1}, budget={"time_limit_s": 30})
    time.sleep(0.2)
    ticks, until = 0, time.monotonic() + 0.5
    while time.monotonic() < until:
        ticks += 1
    assert t.is_alive(), box
    assert ticks > 10_000, f"only {ticks} Python loop turns beside the search: the GIL was held"
    assert token.cancel() and token.cancelled
    t.join(10)
    assert not t.is_alive()
    assert box["result"].status == "cancelled"


def test_four_threads_plan_at_once_faster_than_one_after_another():
    """Four one-thread searches of fixed work: four Python threads at once finish in less time
    than the same four one after another (a ratio within one run, not a time)."""
    p = pachs.Planner({})
    problem = {"domain": "toy", "toy": _endless_toy(work=2000)}
    kw = dict(params={"threads": 1}, budget={"max_edges": 1500})
    p.plan(problem, **kw)  # warm
    t0 = time.perf_counter()
    for _ in range(4):
        assert p.plan(problem, **kw).status == "budget_exhausted"
    serial = time.perf_counter() - t0
    out = []
    threads = [threading.Thread(target=lambda: out.append(p.plan(problem, **kw))) for _ in range(4)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    parallel = time.perf_counter() - t0
    assert len(out) == 4 and all(r.status == "budget_exhausted" for r in out)
    cores = len(os.sched_getaffinity(0))
    if cores >= 2:
        assert parallel < 0.85 * serial, f"4 threads at once {parallel:.3f} s, one after another {serial:.3f} s"


def test_simulate_replays_actions_without_a_search(planner):
    r = planner.plan({"domain": "pusht", "instance": 0}, budget={"max_edges": 400}, params={"threads": 1})
    sim = planner.simulate({"domain": "pusht", "instance": 0}, r.actions)
    np.testing.assert_allclose(sim.states, r.states, rtol=0, atol=1e-12)
    assert sim.refused_at is None
    with pytest.raises(pachs.BadRequestError, match=r"\(m, 2\)"):
        planner.simulate({"domain": "pusht"}, np.zeros((3, 7), dtype=np.float32))


def _endless_toy(work: int = 2000) -> dict:
    """The toy problem without a solution (as `ToyConfig::endless`): the wall of the `wall`
    instance closed from y = 0 to 10, a fine lattice, synthetic work per edge."""
    return {
        "obstacles": [{"x": 5.0, "y": i / 2, "r": 0.4} for i in range(0, 21)],
        "start": [1.0, 2.0],
        "goal": [9.0, 2.0],
        "key_resolution": 0.01,
        "work": {"iterations": work},
    }
