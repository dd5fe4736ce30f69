"""A model from Python training: a CleanRL-layout SAC checkpoint written here with NumPy alone
(safetensors is a JSON header and raw little-endian tensors), loaded by the planner, its
critic's answers equal to a NumPy forward pass, and planned with."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

import pachs

OBS, ACT, HIDDEN = 6, 2, 32  # the toy domain: 6 observation values, 2 action values


def write_safetensors(path: Path, tensors: dict[str, np.ndarray]) -> None:
    header, blobs, offset = {}, [], 0
    for name, t in tensors.items():
        b = np.ascontiguousarray(t, dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    path.write_bytes(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def cleanrl_checkpoint(seed: int) -> dict[str, np.ndarray]:
    """CleanRL `sac_continuous_action.py`'s names: the actor's fc1, fc2, fc_mean, fc_logstd and
    its action_scale / action_bias buffers; each Q net fc1, fc2, fc3 on cat(obs, act)."""
    rng = np.random.default_rng(seed)
    t: dict[str, np.ndarray] = {}

    def linear(name: str, out: int, inp: int) -> None:
        bound = 1 / np.sqrt(inp)
        t[f"{name}.weight"] = rng.uniform(-bound, bound, (out, inp)).astype(np.float32)
        t[f"{name}.bias"] = rng.uniform(-bound, bound, (out,)).astype(np.float32)

    linear("actor.fc1", HIDDEN, OBS)
    linear("actor.fc2", HIDDEN, HIDDEN)
    linear("actor.fc_mean", ACT, HIDDEN)
    linear("actor.fc_logstd", ACT, HIDDEN)
    t["actor.action_scale"] = np.ones(ACT, dtype=np.float32)
    t["actor.action_bias"] = np.zeros(ACT, dtype=np.float32)
    for q in ("qf1", "qf2"):
        linear(f"{q}.fc1", HIDDEN, OBS + ACT)
        linear(f"{q}.fc2", HIDDEN, HIDDEN)
        linear(f"{q}.fc3", 1, HIDDEN)
    return t


def q_numpy(t: dict[str, np.ndarray], q: str, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    relu = lambda x: np.maximum(x, 0.0)  # noqa: E731
    lin = lambda x, n: x @ t[f"{q}.{n}.weight"].T.astype(np.float64) + t[f"{q}.{n}.bias"]  # noqa: E731
    x = np.concatenate([obs, act], axis=-1).astype(np.float64)
    return lin(relu(lin(relu(lin(x, "fc1")), "fc2")), "fc3")[..., 0]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    t = cleanrl_checkpoint(seed=11)
    path = tmp_path_factory.mktemp("ckpt") / "toy_sac.safetensors"
    write_safetensors(path, t)
    return path, t


def test_a_numpy_written_cleanrl_checkpoint_answers_as_numpy_does(checkpoint):
    path, t = checkpoint
    p = pachs.Planner({"toy": path}, layouts={"toy": "cleanrl"})
    assert p.model_domains == ["toy"]
    rng = np.random.default_rng(3)
    obs = rng.uniform(-1, 1, (5, OBS)).astype(np.float32)
    act = rng.uniform(-1, 1, (5, 4, ACT)).astype(np.float32)
    got = p.q_values("toy", obs, act)
    assert got.shape == (5, 4) and got.dtype == np.float32
    o = np.repeat(obs[:, None, :], 4, axis=1)
    # Without a model card, Q is a negated cost: the cost-to-go is -min(Q1, Q2).
    want = -np.minimum(q_numpy(t, "qf1", o, act), q_numpy(t, "qf2", o, act))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_a_numpy_written_checkpoint_plans(checkpoint):
    path, _ = checkpoint
    p = pachs.Planner({"toy": path}, layouts={"toy": "cleanrl"})
    r = p.plan({"domain": "toy", "toy": {}}, proposer="model", params={"threads": 1, "seed": 1},
               budget={"max_edges": 5000})
    assert r.report["proposer"] != "toy-hand", r.report["proposer"]
    assert r.stats["proposer_calls"] > 0
    if r.solved:
        p.verify(r)


def test_q_values_refuses_wrong_shapes_and_nan(checkpoint):
    path, _ = checkpoint
    p = pachs.Planner({"toy": path}, layouts={"toy": "cleanrl"})
    obs = np.zeros((2, OBS), dtype=np.float32)
    with pytest.raises(pachs.BadRequestError, match="observations"):
        p.q_values("toy", np.zeros((2, OBS + 1), dtype=np.float32), np.zeros((2, 1, ACT), dtype=np.float32))
    with pytest.raises(pachs.BadRequestError, match="actions"):
        p.q_values("toy", obs, np.zeros((2, 1, ACT + 1), dtype=np.float32))
    with pytest.raises(pachs.BadRequestError, match="finite"):
        p.q_values("toy", obs * np.nan, np.zeros((2, 1, ACT), dtype=np.float32))
    with pytest.raises(pachs.BadRequestError, match="no model"):
        p.q_values("pusht", obs, np.zeros((2, 1, ACT), dtype=np.float32))
    # Still usable.
    assert p.q_values("toy", obs, np.zeros((2, 1, ACT), dtype=np.float32)).shape == (2, 1)
