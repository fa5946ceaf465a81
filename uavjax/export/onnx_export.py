"""The policy's step as an ONNX graph built from its weights with ``onnx.helper`` (no converter)::

    import onnxruntime as ort
    session = ort.InferenceSession("policy.onnx")
    action, carry = session.run(None, {"observation": obs, "carry_in": carry})

Inputs ``observation [batch, n]`` and, for a window ``k > 1``, ``carry_in [batch, k, n]``; outputs
``action [batch, A]`` and ``carry_out [batch, k, n]`` (:mod:`uavjax.export.common`). The graph is the
transcription of :mod:`uavjax.networks` op by op, in the same order of float32 operations: the window
shift, the observation transform (:func:`~uavjax.networks.frame_features` or the division by
``input_scale``), the LSTM unrolled over the ``k`` frames (:func:`~uavjax.networks.lstm_last_hidden`),
the MLP as ``Gemm``/``Relu``, the velocity feedback, ``bound · tanh``. Only standard operators of
opset :data:`OPSET`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from uavjax.export import common

OPSET = 17
IR_VERSION = 8
"""The IR version of opset 17: runtimes from onnxruntime 1.13 on read it."""


class _Graph:
    """Nodes and constants being collected, each output named ``<prefix><n>`` once."""

    def __init__(self):
        self.nodes, self.initializers, self._count = [], [], 0

    def _name(self, prefix: str) -> str:
        self._count += 1
        return f"{prefix}{self._count}"

    def const(self, value, name: str = "c") -> str:
        from onnx import numpy_helper

        array = np.asarray(value)
        array = array.astype(np.int64 if array.dtype.kind in "iu" else np.float32)
        name = self._name(f"{name}_")
        self.initializers.append(numpy_helper.from_array(array, name))
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs) -> str:
        from onnx import helper

        out = out or self._name(f"{op_type.lower()}_")
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], name=f"{op_type}_{out}", **attrs))
        return out

    def slice(self, x: str, start: int, stop: int, axis: int) -> str:
        return self.op("Slice", x, self.const([start]), self.const([stop]), self.const([axis]))

    def split(self, x: str, parts: int, size: int) -> list[str]:
        """``parts`` pieces of ``size`` along axis 1."""
        from onnx import helper

        outs = [self._name("split_") for _ in range(parts)]
        self.nodes.append(helper.make_node("Split", [x, self.const([size] * parts, "split")], outs,
                                           name=f"Split_{outs[0]}", axis=1))
        return outs

    def frame(self, x: str, t: int) -> str:
        """``x[:, t]`` of a ``[batch, k, d]`` tensor."""
        return self.op("Gather", x, self.const(np.int64(t), "t"), axis=1)


def _frame_features(g: _Graph, window: str, k: int, dt: float) -> str:
    """:func:`uavjax.networks.frame_features` of ``window [batch, k, 15]``."""
    from uavjax.envs.uav_env import OBSERVATION_LAYOUT as L
    from uavjax.networks import FRAME_FEATURE_SCALE

    def part(name):
        return g.slice(window, L[name].start, L[name].stop, 2)

    p, target = part("position"), part("target_position")
    rest = g.slice(window, L["velocity"].start, L["angular_velocity"].stop, 2)
    previous = target if k == 1 else g.op("Concat", g.slice(target, 0, 1, 1), g.slice(target, 0, k - 1, 1),
                                          axis=1)
    velocity = g.op("Div", g.op("Sub", target, previous), g.const(np.float32(dt), "dt"))
    features = g.op("Concat", g.op("Sub", p, target), rest, target, velocity, axis=2)
    return g.op("Div", features, g.const(FRAME_FEATURE_SCALE, "frame_scale"))


def _input_features(g: _Graph, window: str, policy) -> str:
    """:func:`uavjax.networks.input_features` of the window, ``[batch, k, d]``."""
    actor = policy.agent.actor
    if actor.input_scale is None:
        return _frame_features(g, window, policy.window, actor.dt)
    scale = np.asarray(actor.input_scale, np.float32)
    return g.op("Div", g.slice(window, 0, len(scale), 2), g.const(scale, "input_scale"))


def _dense_layers(params: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(kernel, bias)`` of an :class:`uavjax.networks.MLP`'s ``Dense_0 … Dense_L`` in order."""
    names = sorted(params, key=lambda s: int(s.split("_")[1]))
    return [(np.asarray(params[n]["kernel"]), np.asarray(params[n]["bias"])) for n in names]


def _mlp(g: _Graph, x: str, layers: list[tuple[np.ndarray, np.ndarray]]) -> str:
    for i, (kernel, bias) in enumerate(layers):
        x = g.op("Gemm", x, g.const(kernel, f"dense{i}_kernel"), g.const(bias, f"dense{i}_bias"))
        if i < len(layers) - 1:
            x = g.op("Relu", x)
    return x


def _lstm_last_hidden(g: _Graph, x: str, k: int, cell: dict) -> str:
    """:func:`uavjax.networks.lstm_last_hidden` of ``x [batch, k, d]`` unrolled, gates i, f, g, o."""
    w_x = np.concatenate([np.asarray(cell[f"i{q}"]["kernel"]) for q in "ifgo"], -1)
    w_h = np.concatenate([np.asarray(cell[f"h{q}"]["kernel"]) for q in "ifgo"], -1)
    b = np.concatenate([np.asarray(cell[f"h{q}"]["bias"]) for q in "ifgo"], -1)
    hidden = w_h.shape[0]
    w_x, b = g.const(w_x, "w_x"), g.const(b, "b")
    w_h = g.const(w_h, "w_h") if k > 1 else None  # the first step starts from h = 0
    h = c = None
    for t in range(k):
        z = g.op("Gemm", g.frame(x, t), w_x, b)
        if h is not None:
            z = g.op("Add", z, g.op("MatMul", h, w_h))
        i, f, cand, o = g.split(z, 4, hidden)
        i, f, cand, o = g.op("Sigmoid", i), g.op("Sigmoid", f), g.op("Tanh", cand), g.op("Sigmoid", o)
        ig = g.op("Mul", i, cand)
        c = ig if c is None else g.op("Add", g.op("Mul", f, c), ig)
        h = g.op("Mul", o, g.op("Tanh", c))
    return h


def _velocity_feedback(g: _Graph, pre: str, newest: str, kernel: np.ndarray, action_size: int) -> str:
    """``pre + [v @ K, 0]`` (:class:`uavjax.networks.VelocityFeedback`), ``v`` the unscaled velocity."""
    from uavjax.networks import FRAME_FEATURE_SCALE

    velocity = g.op("Mul", g.slice(newest, 3, 6, 1), g.const(FRAME_FEATURE_SCALE[3:6], "velocity_scale"))
    padded = np.concatenate([np.asarray(kernel), np.zeros((3, action_size - 3), np.float32)], -1)
    return g.op("Add", pre, g.op("MatMul", velocity, g.const(padded, "velocity_feedback")))


def _actor(g: _Graph, window: str, policy) -> str:
    """The actor's pre-activation → ``action``: ``bound · tanh(pre)``."""
    params = policy.params["params"]
    k, a = policy.window, policy.agent.action_size
    features = _input_features(g, window, policy)
    newest = g.frame(features, k - 1)
    if policy.config.uses_lstm:
        h = _lstm_last_hidden(g, features, k, params["rnn"]["cell"])
        pre = _mlp(g, g.op("Concat", h, newest, axis=1), _dense_layers(params["head"]))
    else:
        pre = _mlp(g, newest, _dense_layers(params["MLP_0"]))
    if "velocity_feedback" in params:
        pre = _velocity_feedback(g, pre, newest, params["velocity_feedback"]["kernel"], a)
    bound = g.const(np.float32(policy.agent.action_bound), "action_bound")
    return g.op("Mul", g.op("Tanh", pre), bound, out=common.ACTION)


def _value_info(name: str, shape: list, doc: str):
    from onnx import TensorProto, helper

    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape, doc_string=doc)


def build_model(policy):
    """The ONNX ``ModelProto`` of ``policy``'s step, its sidecar as ``metadata_props``."""
    from onnx import helper

    n, k, a = common.actor_observation_size(policy), policy.window, policy.agent.action_size
    g = _Graph()
    obs = common.OBSERVATION
    newest = g.op("Unsqueeze", obs, g.const([1], "axis"))
    inputs = [_value_info(obs, [common.BATCH, n], "the observation's actor part, float32")]
    outputs = [_value_info(common.ACTION, [common.BATCH, a], f"the action, in [-{policy.agent.action_bound}, "
                                                              f"{policy.agent.action_bound}]")]
    if common.has_carry(policy):
        window = g.op("Concat", g.slice(common.CARRY_IN, 1, k, 1), newest, axis=1, out=common.CARRY_OUT)
        carry_doc = f"the last {k} observations, oldest first (k copies of the first at an episode's start)"
        inputs.append(_value_info(common.CARRY_IN, [common.BATCH, k, n], carry_doc + ", before this step"))
        outputs.append(_value_info(common.CARRY_OUT, [common.BATCH, k, n], carry_doc + ", with this one"))
    else:
        window = newest
    _actor(g, window, policy)
    graph = helper.make_graph(g.nodes, f"uavjax_{policy.config.algorithm}", inputs, outputs, g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                              producer_name="uavjax", doc_string=f"{policy!r} step")
    meta = common.metadata(policy, "onnx") | {"opset": OPSET}
    helper.set_model_props(model, {key: value if isinstance(value, str) else json.dumps(value)
                                   for key, value in meta.items()})
    return model


def export_onnx(policy, out: Path) -> list[Path]:
    """Write the checked ONNX model to ``out`` and its sidecar to ``<out>.json``; the paths written."""
    import onnx

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = build_model(policy)
    onnx.checker.check_model(model, full_check=True)
    common.write_file(out, model.SerializeToString())
    meta = common.metadata(policy, "onnx", [out.name]) | {"opset": OPSET}
    return [out, common.write_sidecar(out, meta)]
