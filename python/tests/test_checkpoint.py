"""A model from Python training: a CleanRL-layout SAC checkpoint written here with NumPy alone
(safetensors is a JSON header and raw little-endian tensors), loaded by the planner, its
critic's answers equal to a NumPy forward pass, and planned with; and a CleanRL `.cleanrl_model`
(the tuple `torch.save` writes) made by PyTorch itself, loaded as it is."""

from __future__ import annotations

import json
import os
import struct
import subprocess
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


# A real `torch.save` of CleanRL's tuple, in an interpreter that has PyTorch (the ManiSkill
# bridge's environment, which CI installs before these tests: PACHS_TORCH_PYTHON names it).
# PyTorch is not a dependency of pachs; this script writes the checkpoint and PyTorch's own Q
# values for it, and the planner loads the `.cleanrl_model` as it is, tuple and all.
TORCH_SCRIPT = r"""
import json, sys, torch, torch.nn as nn
OBS, ACT, H = 6, 2, 32
torch.manual_seed(5)
class Actor(nn.Module):  # CleanRL sac_continuous_action.py's names and buffers
    def __init__(self):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(OBS, H), nn.Linear(H, H)
        self.fc_mean, self.fc_logstd = nn.Linear(H, ACT), nn.Linear(H, ACT)
        self.register_buffer("action_scale", torch.ones(ACT))
        self.register_buffer("action_bias", torch.zeros(ACT))
class SoftQNetwork(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(OBS + ACT, H), nn.Linear(H, H), nn.Linear(H, 1)
    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        return self.fc3(torch.relu(self.fc2(torch.relu(self.fc1(x)))))
actor, qf1, qf2 = Actor(), SoftQNetwork(), SoftQNetwork()
torch.save((actor.state_dict(), qf1.state_dict(), qf2.state_dict()), sys.argv[1])
obs, act = torch.rand(5, OBS) * 2 - 1, torch.rand(5, ACT) * 2 - 1
with torch.no_grad():
    q = torch.minimum(qf1(obs, act), qf2(obs, act))[:, 0]
json.dump({"obs": obs.tolist(), "act": act.tolist(), "min_q": q.tolist()}, open(sys.argv[2], "w"))
"""


def torch_python() -> str:
    exe = os.environ.get("PACHS_TORCH_PYTHON")
    if exe and subprocess.run([exe, "-c", "import torch"], capture_output=True).returncode == 0:
        return exe
    why = f"no interpreter with PyTorch (PACHS_TORCH_PYTHON={exe!r})"
    if os.environ.get("PACHS_REQUIRE_TORCH") == "1":
        pytest.fail(why)
    pytest.skip(why)


def test_a_cleanrl_model_written_by_torch_loads_as_it_is_and_plans(tmp_path):
    exe = torch_python()
    ckpt, ref = tmp_path / "run.cleanrl_model", tmp_path / "reference.json"
    subprocess.run([exe, "-c", TORCH_SCRIPT, str(ckpt), str(ref)], check=True)
    r = json.loads(ref.read_text())
    p = pachs.Planner({"toy": ckpt}, layouts={"toy": "cleanrl"})
    obs = np.asarray(r["obs"], dtype=np.float32)
    act = np.asarray(r["act"], dtype=np.float32)[:, None, :]
    got = p.q_values("toy", obs, act)[:, 0]
    # No model card: Q is a negated cost, so the cost-to-go is -min(Q1, Q2).
    np.testing.assert_allclose(got, -np.asarray(r["min_q"]), rtol=1e-5, atol=1e-5)
    res = p.plan({"domain": "toy", "toy": {}}, proposer="model", params={"threads": 1, "seed": 1},
                 budget={"max_edges": 2000})
    assert res.stats["proposer_calls"] > 0
    if res.solved:
        p.verify(res)
