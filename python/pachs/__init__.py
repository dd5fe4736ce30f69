"""pachs: Parallel Actor-Critic Heuristic Search, from Python.

The planner keeps a trained actor-critic's critic: the actor proposes actions for a state, the
critic's Q(s, a) ranks them as a cost-to-go, and a parallel best-first search over edges
decides which state-action pair to simulate next. The searches run in Rust with the GIL
released, so Python threads plan at once and share the planner's batching dispatchers.

    import pachs
    planner = pachs.Planner()                       # the shipped models, on the CPU
    result = planner.plan({"domain": "pusht", "variant": "fixed", "instance": 0},
                          budget={"time_limit_s": 3})
    result.solved, result.states.shape, result.actions.shape
    planner.verify(result)                          # replays the plan through the domain

A problem is a dict with its ``"domain"`` (``toy``, ``panda-shelf``, ``pusht``) and that
domain's fields, exactly as the HTTP service (``POST /v1/plan``) and ``pachs plan --json`` read
them (docs/service.md): e.g. ``{"domain": "pusht", "variant": "random", "instance_seed": 7}``,
``{"domain": "panda-shelf", "instance": 3}``, ``{"domain": "toy", "toy": {...}}``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from . import _native
from ._native import (
    BadRequestError,
    BusyError,
    CancelToken,
    DomainError,
    ModelError,
    PachsError,
    SearchError,
)

__all__ = [
    "Planner",
    "PlanResult",
    "Simulation",
    "CancelToken",
    "PachsError",
    "BadRequestError",
    "DomainError",
    "BusyError",
    "SearchError",
    "ModelError",
    "ALGORITHMS",
    "shipped_weights",
]

__version__ = _native.__version__

#: The algorithms by name (as ``pachs plan --algo`` takes them).
ALGORITHMS = ("pachs", "epase", "single-rollout", "parallel-rollout", "beam")

#: The shipped model of each domain, by file name in the package's ``weights/``.
_SHIPPED = {"panda-shelf": "panda_shelf.safetensors", "pusht": "pusht.safetensors"}


def shipped_weights() -> dict[str, Path]:
    """The shipped models that travel in this package: a weights file per domain."""
    here = Path(__file__).resolve().parent / "weights"
    return {d: here / f for d, f in _SHIPPED.items() if (here / f).exists()}


@dataclass(frozen=True)
class PlanResult:
    """One search's answer.

    ``states`` (n+1, state_dim) float64 from the start, ``actions`` (n, action_dim) float32,
    ``costs`` (n,) float64, ``heuristic`` (n,) float64: the cost-to-go each plan edge was ranked
    by (PACHS and ePA*SE; ``None`` for the rollouts and beam). ``status`` says how the search
    stopped (``solved``, ``budget_exhausted``, ``timed_out``, ``cancelled``, ``no_solution``);
    ``report`` is the rest of the JSON answer (``stats``, ``goal``, ``proposer``, ...; the plan
    is the arrays).
    """

    status: str
    solved: bool
    cost: float
    states: np.ndarray
    actions: np.ndarray
    costs: np.ndarray
    heuristic: Optional[np.ndarray]
    planning_time_s: float
    stats: dict[str, Any]
    report: dict[str, Any]
    request: dict[str, Any] = field(repr=False)

    @property
    def steps(self) -> int:
        """The number of actions in the plan."""
        return int(self.actions.shape[0])


@dataclass(frozen=True)
class Simulation:
    """Actions replayed from a start: the states reached (the start first), the cost of each
    accepted edge, the index of the first refused action and of the first goal state (or
    ``None``), and every state's distance to the goal."""

    states: np.ndarray
    costs: np.ndarray
    refused_at: Optional[int]
    goal_at: Optional[int]
    distance_to_goal: np.ndarray


def _request(
    problem: Mapping[str, Any],
    algorithm: str,
    budget: Optional[Mapping[str, Any]],
    params: Optional[Mapping[str, Any]],
    start: Any,
    proposer: str,
) -> dict[str, Any]:
    if not isinstance(problem, Mapping) or "domain" not in problem:
        raise BadRequestError(
            "problem must be a dict with its 'domain' (toy, panda-shelf, pusht) and that "
            f"domain's fields, got {problem!r}"
        )
    req = dict(problem)
    req["algorithm"] = algorithm
    req["proposer"] = proposer
    if budget is not None:
        req["budget"] = dict(budget)
    if params is not None:
        req["params"] = dict(params)
    if start is not None:
        s = np.asarray(start, dtype=np.float64)
        if s.ndim != 1:
            raise BadRequestError(f"start must be one state (a 1-D array), got shape {s.shape}")
        if not np.all(np.isfinite(s)):
            raise BadRequestError(f"start must be finite, got {s.tolist()}")
        req["start"] = s.tolist()
    return req


def _dumps(req: Mapping[str, Any]) -> str:
    try:
        return json.dumps(req, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise BadRequestError(f"the request is not JSON: {e}") from None


class Planner:
    """The long-lived planner: models loaded once, one batching dispatcher per model, ``plan``
    from any thread.

    ``weights``: a weights file per domain (``{"pusht": "model.safetensors"}``; a PyTorch
    ``.pt`` too); default: the shipped models. ``layouts``: a key layout per domain
    (``pachs``, ``cleanrl``, ``maniskill``). ``backend``: ``cpu``, ``auto`` (the GPU when one
    answers, else the CPU) or ``wgpu``. ``max_concurrent`` requests plan at once (more raise
    ``BusyError``); ``max_time_limit_s`` bounds a request's time limit (and is the limit of a
    request that names none). ``batch_invariant``: a request's answer does not depend on the
    other requests sharing its batches (a seeded one-thread request then plans exactly as it
    does alone).
    """

    def __init__(
        self,
        weights: Optional[Mapping[str, Any]] = None,
        *,
        layouts: Optional[Mapping[str, str]] = None,
        backend: str = "cpu",
        max_concurrent: int = 64,
        max_time_limit_s: float = 60.0,
        batch_invariant: bool = False,
    ) -> None:
        w = shipped_weights() if weights is None else dict(weights)
        self._inner = _native.Planner(
            {k: str(v) for k, v in w.items()},
            dict(layouts) if layouts is not None else None,
            backend,
            max_concurrent,
            float(max_time_limit_s),
            batch_invariant,
        )
        self.weights = {k: Path(v) for k, v in w.items()}

    @property
    def model_domains(self) -> list[str]:
        """The domains with a loaded model."""
        return self._inner.model_domains()

    def plan(
        self,
        problem: Mapping[str, Any],
        *,
        algorithm: str = "pachs",
        budget: Optional[Mapping[str, Any]] = None,
        params: Optional[Mapping[str, Any]] = None,
        start: Any = None,
        proposer: str = "auto",
        cancel: Optional[CancelToken] = None,
    ) -> PlanResult:
        """Plans ``problem`` with ``algorithm``.

        ``budget``: ``{"max_edges", "max_expansions", "time_limit_s"}`` (any of them; the
        planner's ``max_time_limit_s`` holds always). ``params``: the algorithm's settings
        (``threads``, ``k``, ``w``, ``seed``, ``horizon``, ...; docs/service.md). ``start``: a
        state in the domain's layout instead of the instance's. ``proposer``: ``auto`` (the
        domain's model, else its hand-made proposer), ``model`` or ``hand``. ``cancel``: a
        :class:`CancelToken` another thread may cancel. The search runs with the GIL released.
        """
        req = _request(problem, algorithm, budget, params, start, proposer)
        text, (states, actions, costs, heuristic) = self._inner.plan(_dumps(req), cancel)
        report = json.loads(text)
        return PlanResult(
            status=report["status"],
            solved=bool(report["solved"]),
            cost=float(report["cost"]),
            states=states,
            actions=actions,
            costs=costs,
            heuristic=heuristic,
            planning_time_s=float(report["planning_time_s"]),
            stats=report["stats"],
            report=report,
            request=req,
        )

    def verify(self, result: PlanResult) -> None:
        """Replays ``result``'s plan through its request's domain (its first state is the
        request's start, every edge reproduces the reported state and cost, the last state is
        a goal); raises :class:`BadRequestError` saying where it fails."""
        report = dict(result.report)
        report["plan"] = {
            "states": np.asarray(result.states, dtype=np.float64).tolist(),
            "actions": np.asarray(result.actions, dtype=np.float64).tolist(),
            "costs": np.asarray(result.costs, dtype=np.float64).tolist(),
        }
        self._inner.verify(_dumps(result.request), _dumps(report))

    def simulate(
        self, problem: Mapping[str, Any], actions: Any, *, start: Any = None
    ) -> Simulation:
        """Replays ``actions`` (m, action_dim) from the problem's start (or ``start``) up to the
        first edge the domain refuses; no search."""
        req = _request(problem, "pachs", None, None, start, "auto")
        action_dim, _ = _native.dims(str(problem["domain"]))
        a = np.asarray(actions, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != action_dim:
            raise BadRequestError(
                f"actions must be (m, {action_dim}) for {problem.get('domain')}, got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise BadRequestError("actions must be finite")
        sim = json.loads(self._inner.simulate(_dumps(req), np.ascontiguousarray(a)))
        return Simulation(
            states=np.asarray(sim["states"], dtype=np.float64),
            costs=np.asarray(sim["costs"], dtype=np.float64),
            refused_at=sim["refused_at"],
            goal_at=sim["goal_at"],
            distance_to_goal=np.asarray(sim["distance_to_goal"], dtype=np.float64),
        )

    def q_values(self, domain: str, observations: Any, actions: Any) -> np.ndarray:
        """The cost-to-go ``domain``'s model gives each of ``actions`` (batch, n, action_dim)
        from ``observations`` (batch, obs_dim): its critic (``-min(Q1, Q2)`` scaled as its
        model card says), through the shared dispatcher; (batch, n) float32."""
        o = np.ascontiguousarray(observations, dtype=np.float32)
        a = np.ascontiguousarray(actions, dtype=np.float32)
        if o.ndim != 2:
            raise BadRequestError(f"observations must be (batch, obs_dim), got shape {o.shape}")
        if a.ndim != 3:
            raise BadRequestError(f"actions must be (batch, n, action_dim), got shape {a.shape}")
        return self._inner.q_values(domain, o, a)

    def dispatcher_stats(self, domain: str) -> Optional[dict[str, Any]]:
        """What ``domain``'s shared dispatcher did so far (batches, mean batch, queue
        latency), or ``None`` without a model."""
        s = self._inner.dispatcher_stats(domain)
        return None if s is None else json.loads(s)
