"""Writes the small PyTorch checkpoints under tests/fixtures/pt/ and their reference outputs.

How the committed fixtures were made (PyTorch 2.16.0 CPU, numpy 2.4, safetensors 0.x):

    python3 -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch numpy safetensors
    /tmp/torchenv/bin/python scripts/make_pt_fixtures.py tests/fixtures/pt

PyTorch is not a dependency of pachs; this script only makes test data. The networks are our
own small modules whose state-dict keys follow the trainers' checkpoint layouts (the layouts
are facts about those files, nothing of the trainers' code is used):

* CleanRL `sac_continuous_action.py`: actor `fc1, fc2, fc_mean, fc_logstd` + buffers
  `action_scale`, `action_bias`; Q nets `fc1, fc2, fc3` on cat(obs, action). Its
  `.cleanrl_model` is `torch.save((actor, qf1, qf2))` of state dicts (a tuple root).
* ManiSkill `examples/baselines/sac/sac.py`, newer layout: actor `backbone` (Sequential of
  Linear, ReLU), `fc_mean`, `fc_logstd`, buffers; Q nets `net` (Sequential of Linear,
  LayerNorm, ReLU per hidden layer, then Linear); saved as
  `{"actor", "qfs": [q0, q1], "log_alpha", "obs_rms": {"mean", "var", "epsilon"}}`, the actor
  reading `(obs - mean) / sqrt(var + epsilon)`.
* ManiSkill, older layout: the same without LayerNorm, saved as
  `{"actor", "qf1", "qf2", "log_alpha"}`.

The log-std head is squashed as both trainers do: -5 + 0.5 * (2 - -5) * (tanh(x) + 1).
reference.json holds, per file, observations, actions and the outputs computed here by PyTorch:
mean action tanh(fc_mean(h)) * scale + bias, log-std, Q1 and Q2 (of the raw observation; the
file's obs_rms, if any, applied first).
"""

import json
import os
import sys

import torch
import torch.nn as nn

OBS, ACT, HIDDEN = 5, 3, [8, 8]
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class Buffers(nn.Module):
    def __init__(self, scale, bias):
        super().__init__()
        self.register_buffer("action_scale", torch.tensor(scale, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor(bias, dtype=torch.float32))


class CleanrlActor(Buffers):
    def __init__(self):
        super().__init__([1.5, 0.5, 2.0], [0.25, -0.1, 0.0])
        self.fc1 = nn.Linear(OBS, HIDDEN[0])
        self.fc2 = nn.Linear(HIDDEN[0], HIDDEN[1])
        self.fc_mean = nn.Linear(HIDDEN[1], ACT)
        self.fc_logstd = nn.Linear(HIDDEN[1], ACT)

    def trunk(self, x):
        return torch.relu(self.fc2(torch.relu(self.fc1(x))))


class CleanrlQ(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS + ACT, HIDDEN[0])
        self.fc2 = nn.Linear(HIDDEN[0], HIDDEN[1])
        self.fc3 = nn.Linear(HIDDEN[1], 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        return self.fc3(torch.relu(self.fc2(torch.relu(self.fc1(x)))))


class ManiskillActor(Buffers):
    def __init__(self):
        super().__init__([1.0, 1.0, 0.5], [0.0, 0.0, 0.1])
        layers, d = [], OBS
        for h in HIDDEN:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.backbone = nn.Sequential(*layers)
        self.fc_mean = nn.Linear(d, ACT)
        self.fc_logstd = nn.Linear(d, ACT)

    def trunk(self, x):
        return self.backbone(x)


class ManiskillQ(nn.Module):
    def __init__(self, layer_norm):
        super().__init__()
        layers, d = [], OBS + ACT
        for h in HIDDEN:
            layers.append(nn.Linear(d, h))
            if layer_norm:
                layers.append(nn.LayerNorm(h))
            layers.append(nn.ReLU())
            d = h
        layers.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x, a):
        return self.net(torch.cat([x, a], 1))


def randomise(module, gen):
    # Non-trivial values everywhere (LayerNorm weights away from 1, biases away from 0).
    with torch.no_grad():
        for name, p in module.named_parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.6)
    return module


def outputs(actor, q1, q2, obs, act, norm=None):
    x = obs if norm is None else (obs - norm[0]) / torch.sqrt(norm[1] + norm[2])
    with torch.no_grad():
        h = actor.trunk(x)
        mean = torch.tanh(actor.fc_mean(h)) * actor.action_scale + actor.action_bias
        ls = torch.tanh(actor.fc_logstd(h))
        ls = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (ls + 1)
        return {
            "obs": obs.tolist(),
            "action": act.tolist(),
            "mean_action": mean.tolist(),
            "log_std": ls.tolist(),
            "q1": q1(x, act)[:, 0].tolist(),
            "q2": q2(x, act)[:, 0].tolist(),
        }


def main(out):
    os.makedirs(out, exist_ok=True)
    gen = torch.Generator().manual_seed(7)
    obs = torch.randn(4, OBS, generator=gen) * 2.0
    act = torch.rand(4, ACT, generator=gen) * 2.0 - 1.0
    ref = {}

    # CleanRL: the tuple file, and the dict the documented one-liner makes of it.
    a, q1, q2 = (randomise(m, gen) for m in (CleanrlActor(), CleanrlQ(), CleanrlQ()))
    tup = os.path.join(out, "cleanrl_tuple.cleanrl_model")
    torch.save((a.state_dict(), q1.state_dict(), q2.state_dict()), tup)
    # The conversion documented in src/policy/weights/torch.rs (CLEANRL_TUPLE_CONVERSION).
    torch.save(
        dict(zip(["actor", "qf1", "qf2"], torch.load(tup))),
        os.path.join(out, "cleanrl_dict.pt"),
    )
    ref["cleanrl_dict.pt"] = outputs(a, q1, q2, obs, act)
    # The loader reads the tuple itself (ZIP files): the same outputs.
    ref["cleanrl_tuple.cleanrl_model"] = ref["cleanrl_dict.pt"]
    # The safetensors conversion documented in src/policy/weights/mod.rs, verbatim.
    import safetensors.torch as st

    a_, q1_, q2_ = torch.load(tup)
    st.save_file({**{"actor."+k: v for k, v in a_.items()}, **{"qf1."+k: v for k, v in q1_.items()}, **{"qf2."+k: v for k, v in q2_.items()}}, os.path.join(out, "cleanrl_converted.safetensors"))
    ref["cleanrl_converted.safetensors"] = ref["cleanrl_dict.pt"]

    # ManiSkill, newer layout, with obs_rms.
    a = randomise(ManiskillActor(), gen)
    qs = [randomise(ManiskillQ(True), gen) for _ in range(2)]
    mean = torch.randn(OBS, generator=gen)
    var = torch.rand(OBS, generator=gen) * 3.0 + 0.2
    eps = 1e-4
    torch.save(
        {
            "actor": a.state_dict(),
            "qfs": [q.state_dict() for q in qs],
            "log_alpha": torch.zeros(1, requires_grad=True),
            "obs_rms": dict(mean=mean, var=var, epsilon=eps),
        },
        os.path.join(out, "maniskill_new.pt"),
    )
    ref["maniskill_new.pt"] = outputs(a, qs[0], qs[1], obs, act, (mean, var, eps))
    # The same with three Q networks (num_q = 3): refused.
    torch.save(
        {"actor": a.state_dict(), "qfs": [q.state_dict() for q in qs + qs[:1]]},
        os.path.join(out, "maniskill_num_q3.pt"),
    )

    # ManiSkill, older layout.
    a = randomise(ManiskillActor(), gen)
    q1, q2 = randomise(ManiskillQ(False), gen), randomise(ManiskillQ(False), gen)
    torch.save(
        {
            "actor": a.state_dict(),
            "qf1": q1.state_dict(),
            "qf2": q2.state_dict(),
            "log_alpha": torch.zeros(1),
        },
        os.path.join(out, "maniskill_old.pt"),
    )
    ref["maniskill_old.pt"] = outputs(a, q1, q2, obs, act)
    # Half precision: refused with a dtype error.
    torch.save(
        {
            "actor": {k: v.half() for k, v in a.state_dict().items()},
            "qf1": q1.state_dict(),
            "qf2": q2.state_dict(),
        },
        os.path.join(out, "maniskill_old_f16.pt"),
    )
    # A NaN in one weight: refused naming the tensor.
    bad = {k: v.clone() for k, v in q2.state_dict().items()}
    bad["net.2.weight"][0, 0] = float("nan")
    torch.save(
        {"actor": a.state_dict(), "qf1": q1.state_dict(), "qf2": bad},
        os.path.join(out, "maniskill_old_nan.pt"),
    )

    # Tuples the loader refuses, each with the conversion to run: a pre-1.6 (non-ZIP) file,
    # and a tuple that is not CleanRL's three state dicts. (Written last: they draw nothing
    # from `gen`, so the files above stay as they were.)
    a, q1, q2 = torch.load(tup)
    torch.save((a, q1, q2), os.path.join(out, "cleanrl_tuple_legacy.cleanrl_model"),
               _use_new_zipfile_serialization=False)
    torch.save((a, q1), os.path.join(out, "cleanrl_pair.pt"))

    with open(os.path.join(out, "reference.json"), "w") as f:
        json.dump({"torch": torch.__version__, "files": ref}, f, indent=1)
    print("wrote", sorted(os.listdir(out)))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/pt")
