"""The actor's weights as plain arrays, and what the C step computes with them (:mod:`uavjax.export.c`)."""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Dense:
    """One ``nn.Dense``: ``y = x @ kernel + bias``, ``kernel [in, out]`` as flax stores it."""

    kernel: np.ndarray
    bias: np.ndarray


@dataclasses.dataclass(frozen=True)
class LSTMCell:
    """The fused LSTM parameters of :class:`uavjax.networks._LSTMCellParams` (gates i, f, g, o)."""

    w_x: np.ndarray  # [d, 4H]
    w_h: np.ndarray  # [H, 4H]
    b: np.ndarray  # [4H]

    @property
    def size(self) -> int:
        return self.w_h.shape[0]


@dataclasses.dataclass(frozen=True)
class ActorWeights:
    """Everything of the actor the C code needs, as float32 numpy arrays and plain numbers."""

    window: int
    observation_size: int
    action_size: int
    action_bound: float
    dt: float
    input_scale: tuple[float, ...] | None  # None: the paper's frame features
    feature_scale: np.ndarray  # what each input feature is divided by
    head: tuple[Dense, ...]  # ReLU between layers, none after the last
    lstm: LSTMCell | None
    velocity_feedback: np.ndarray | None  # [3, 3]

    @property
    def feature_size(self) -> int:
        return len(self.feature_scale)


def as_f32(x) -> np.ndarray:
    return np.asarray(x, np.float32)


def dense_layers(tree: dict) -> tuple[Dense, ...]:
    """The ``Dense_0``, ``Dense_1``, … of an :class:`uavjax.networks.MLP`, in order."""
    names = sorted((k for k in tree if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    return tuple(Dense(as_f32(tree[k]["kernel"]), as_f32(tree[k]["bias"])) for k in names)


def lstm_cell(cell: dict) -> LSTMCell:
    """Fuse the cell's per-gate kernels as :class:`uavjax.networks._LSTMCellParams` does."""
    gates = "ifgo"
    return LSTMCell(w_x=np.concatenate([as_f32(cell[f"i{g}"]["kernel"]) for g in gates], -1),
                 w_h=np.concatenate([as_f32(cell[f"h{g}"]["kernel"]) for g in gates], -1),
                 b=np.concatenate([as_f32(cell[f"h{g}"]["bias"]) for g in gates], -1))


def actor_weights(policy) -> ActorWeights:
    """Read the actor's structure from ``policy.agent.actor`` and its numbers from ``policy.params``."""
    from uavjax.networks import FRAME_FEATURE_SCALE, LSTMActor, MLPActor

    module = policy.agent.actor
    params = policy.params["params"]
    if isinstance(module, LSTMActor):
        lstm, head = lstm_cell(params["rnn"]["cell"]), dense_layers(params["head"])
    elif isinstance(module, MLPActor):
        lstm, head = None, dense_layers(params["MLP_0"])
    else:
        raise TypeError(f"export_c: no C export for the actor {type(module).__name__}")
    feedback = params.get("velocity_feedback")
    scale = FRAME_FEATURE_SCALE if module.input_scale is None else module.input_scale
    return ActorWeights(window=policy.window, observation_size=policy.actor_observation_size,
                  action_size=module.action_size, action_bound=float(module.action_bound),
                  dt=float(module.dt), input_scale=module.input_scale, feature_scale=as_f32(scale),
                  head=head, lstm=lstm,
                  velocity_feedback=None if feedback is None else as_f32(feedback["kernel"]))


# -- what the header records ------------------------------------------------------------------------


def params_sha256(policy) -> str:
    """The ``params_sha256`` of the policy's ``policy.json``; for a policy not loaded from disk, the
    digest :func:`uavjax.policy.save_policy` would store."""
    if policy.params_sha256 is not None:
        return policy.params_sha256
    import jax
    from flax import serialization

    from uavjax.io import bytes_digest

    return bytes_digest(serialization.to_bytes(jax.tree.map(np.asarray, policy.params)))


def operation_counts(policy) -> dict[str, int]:
    """What one ``uavjax_policy_act`` computes: multiply-accumulates (dense, LSTM input and recurrent
    terms; the recurrent one is skipped at the window's first frame, where ``h = 0``), ``expf`` calls
    (the LSTM's three sigmoid gates), ``tanhf`` calls (the LSTM's cell gate and output, the squashing)
    and ``flops`` (2 per multiply-accumulate; the element-wise work is left out)."""
    actor = actor_weights(policy)
    macs = sum(layer.kernel.size for layer in actor.head)
    expf = tanhf = 0
    if actor.lstm is not None:
        k, h = actor.window, actor.lstm.size
        macs += k * actor.lstm.w_x.size + (k - 1) * actor.lstm.w_h.size
        expf, tanhf = 3 * h * k, 2 * h * k
    if actor.velocity_feedback is not None:
        macs += actor.velocity_feedback.size
    tanhf += actor.action_size
    return {"macs": macs, "flops": 2 * macs, "expf": expf, "tanhf": tanhf}


def observation_names(policy) -> list[str]:
    """One name per actor observation element, ``group[i]``; a preview as ``preview_<steps>[i]``."""
    from uavjax.export.common import observation_layout

    names: list[str] = []
    steps = getattr(policy.env_config, "preview_steps", ())
    for group, (start, stop) in observation_layout(policy).items():
        if group == "preview":  # 3 per look-ahead: name each by its look-ahead in steps
            names += [f"preview_{n}[{i}]" for n in steps for i in range(3)]
        else:
            names += [f"{group}[{i}]" for i in range(stop - start)]
    assert len(names) == policy.actor_observation_size, names
    return names
