"""Actor and critic networks (flax linen) over a window ``(..., k, obs)`` of observations, oldest first;
the target's displacement is divided by the network's ``dt``, so inputs keep their meaning at any ``dt``.
"""
from __future__ import annotations

import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from uavjax.envs.dynamics import ACTION_BOUND, ACTION_SIZE
from uavjax.envs.uav_env import OBSERVATION_LAYOUT

FRAME_FEATURES = 18
FRAME_FEATURE_LAYOUT: dict[str, slice] = {
    "position_error": slice(0, 3),
    "velocity": slice(3, 6),
    "attitude": slice(6, 9),
    "angular_velocity": slice(9, 12),
    "target_position": slice(12, 15),
    "target_velocity": slice(15, 18),
}
"""Where each part of :func:`frame_features`' 18 numbers lies (3 each, in this order)."""
_OBS = OBSERVATION_LAYOUT
_VEHICLE = slice(_OBS["velocity"].start, _OBS["angular_velocity"].stop)
_TARGET_PART = slice(FRAME_FEATURE_LAYOUT["target_position"].start, FRAME_FEATURE_LAYOUT["target_velocity"].stop)

# Typical magnitudes (m, m/s, rad, rad/s, m, m/s): unit-scale inputs for a tanh actor started near
# zero. NumPy, so that importing the module does not start jax's backends (processes.join_cluster).
FRAME_FEATURE_SCALE = np.array([1.0] * 3 + [1.0] * 3 + [1.0] * 3 + [5.0] * 3 + [3.0] * 3 + [1.0] * 3, np.float32)


def input_features(window: jax.Array, dt: float, input_scale: tuple[float, ...] | None) -> jax.Array:
    """Per-frame actor features: :func:`frame_features`, or the frame divided by ``input_scale``."""
    if input_scale is None:
        return frame_features(window, dt)
    n = len(input_scale)
    if window.ndim < 2 or window.shape[-1] < n:
        raise ValueError(f"window must have shape (..., k, >= {n}), got {window.shape}")
    return window[..., :n] / jnp.asarray(input_scale, jnp.float32)


def frame_features(window: jax.Array, dt: float) -> jax.Array:
    """``(..., k, 15) -> (..., k, 18)``: per frame ``[p - p_ref, v, Θ, ω, p_ref, Δp_ref/dt]`` scaled;
    ``Δp_ref`` is the displacement since the window's previous frame (0 for the first)."""
    if window.ndim < 2 or window.shape[-1] != 15:
        raise ValueError(f"window must have shape (..., k, 15), got {window.shape}")
    p, rest, target = window[..., _OBS["position"]], window[..., _VEHICLE], window[..., _OBS["target_position"]]
    previous = jnp.concatenate([target[..., :1, :], target[..., :-1, :]], axis=-2)
    features = jnp.concatenate([p - target, rest, target, (target - previous) / dt], axis=-1)
    return features / FRAME_FEATURE_SCALE


class MLP(nn.Module):
    """Dense layers with ReLU between them; the last layer's weights start ``last_layer_scale`` small."""

    hidden: Sequence[int]
    out: int
    last_layer_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = nn.initializers.variance_scaling(self.last_layer_scale**2, "fan_in", "uniform")
        return nn.Dense(self.out, kernel_init=init)(x)


class VelocityFeedback(nn.Module):
    """Learnable velocity feedback into the linear pre-activations, started as the damper ``-(damping /
    bound)·I`` (``a_lin ≈ -damping·v``): a zero-initialised actor would learn the position gain first
    and swing out past the spiral."""

    damping: float
    action_size: int
    action_bound: float

    @nn.compact
    def __call__(self, velocity: jax.Array) -> jax.Array:
        def init(key, shape, dtype=jnp.float32):
            return -(self.damping / self.action_bound) * jnp.eye(shape[0], dtype=dtype)

        kernel = self.param("kernel", init, (3, 3))
        out = velocity @ kernel
        return jnp.concatenate([out, jnp.zeros(out.shape[:-1] + (self.action_size - 3,), out.dtype)], -1)


def _velocity(features: jax.Array) -> jax.Array:
    """The velocity in :func:`frame_features` (unit scale, so the damper's gain is in 1/s)."""
    return features[..., 3:6] * FRAME_FEATURE_SCALE[3:6]


class MLPActor(nn.Module):
    """``π(window) = bound·tanh(MLP(features of the newest frame))``."""

    hidden: Sequence[int] = (64, 64)
    last_layer_scale: float = 0.01
    dt: float = 0.1
    action_size: int = ACTION_SIZE
    action_bound: float = ACTION_BOUND
    input_scale: tuple[float, ...] | None = None
    init_damping: float = 0.0
    """> 0: a :class:`VelocityFeedback` (paper task only) with this starting damping, 1/s."""

    def features(self, window: jax.Array) -> jax.Array:
        return input_features(window, self.dt, self.input_scale)[..., -1, :]

    @nn.compact
    def __call__(self, window: jax.Array) -> jax.Array:
        x = self.features(window)
        pre = MLP(self.hidden, self.action_size, self.last_layer_scale)(x)
        if self.init_damping:
            pre = pre + VelocityFeedback(self.init_damping, self.action_size, self.action_bound,
                                         name="velocity_feedback")(_velocity(x))
        return self.action_bound * jnp.tanh(pre)


# -- the LSTM: flax's ``nn.OptimizedLSTMCell`` (gate order i, f, g, o; zero initial state) --------
#     i = σ(W_ii x + W_hi h + b_hi)    f = σ(W_if x + W_hf h + b_hf)
#     g = tanh(W_ig x + W_hg h + b_hg) o = σ(W_io x + W_ho h + b_ho)
#     c' = f ⊙ c + i ⊙ g               h' = o ⊙ tanh(c')
# Parameters are stored as ``nn.RNN(nn.OptimizedLSTMCell(H))`` stores them (saved policies load); the
# small static k is unrolled with one fused 4-gate matmul per frame, faster on CPU than lax.scan.


class _GateKernel(nn.Module):
    """The parameters of one ``nn.Dense`` (``kernel``, optional ``bias``), without its computation."""

    features: int
    use_bias: bool
    kernel_init: nn.initializers.Initializer

    @nn.compact
    def __call__(self, fan_in: int) -> tuple[jax.Array, jax.Array | None]:
        kernel = self.param("kernel", self.kernel_init, (fan_in, self.features), jnp.float32)
        if not self.use_bias:
            return kernel, None
        return kernel, self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)


class _LSTMCellParams(nn.Module):
    """``OptimizedLSTMCell``'s parameters, fused: ``W_x [d, 4H]``, ``W_h [H, 4H]``, ``b [4H]`` (i, f, g, o)."""

    features: int

    @nn.compact
    def __call__(self, fan_in: int) -> tuple[jax.Array, jax.Array, jax.Array]:
        w_x, w_h, b = [], [], []
        for gate in "ifgo":  # the order OptimizedLSTMCell creates them in
            w_x.append(_GateKernel(self.features, False, nn.initializers.lecun_normal(),
                                   name=f"i{gate}")(fan_in)[0])
            kernel, bias = _GateKernel(self.features, True, nn.initializers.orthogonal(),
                                       name=f"h{gate}")(self.features)
            w_h.append(kernel)
            b.append(bias)
        return jnp.concatenate(w_x, -1), jnp.concatenate(w_h, -1), jnp.concatenate(b, -1)


def lstm_last_hidden(w_x: jax.Array, w_h: jax.Array, b: jax.Array, x: jax.Array) -> jax.Array:
    """``h_k`` ``[N, H]`` of the LSTM above over ``x [N, k, d]`` from ``h = c = 0`` (fused parameters)."""
    hidden = w_h.shape[0]
    if (x.ndim != 3 or w_x.shape != (x.shape[-1], 4 * hidden) or w_h.shape != (hidden, 4 * hidden)
            or b.shape != (4 * hidden,)):
        raise ValueError(f"lstm_last_hidden: x {x.shape}, w_x {w_x.shape}, w_h {w_h.shape}, b {b.shape}"
                         f" (expected x [N, k, d], w_x [d, 4H], w_h [H, 4H], b [4H])")
    h = c = None
    for t in range(x.shape[1]):
        z = x[:, t] @ w_x + b
        if h is not None:
            z = z + h @ w_h
        i, f, g, o = jnp.split(z, 4, axis=-1)
        i, f, g, o = jax.nn.sigmoid(i), jax.nn.sigmoid(f), jnp.tanh(g), jax.nn.sigmoid(o)
        c = i * g if c is None else f * c + i * g
        h = o * jnp.tanh(c)
    return h


class LSTMEncoder(nn.Module):
    """``[N, k, d] -> [N, H]``: the last hidden state of an LSTM over the k frames (see above)."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        w_x, w_h, b = _LSTMCellParams(self.features, name="cell")(x.shape[-1])
        return lstm_last_hidden(w_x, w_h, b, x)


class LSTMActor(nn.Module):
    """The paper's LSTM actor: last hidden state ``h_t`` (:meth:`encode`) and newest frame into an MLP."""

    lstm_size: int = 32
    hidden: Sequence[int] = (64,)
    last_layer_scale: float = 0.01
    dt: float = 0.1
    action_size: int = ACTION_SIZE
    action_bound: float = ACTION_BOUND
    input_scale: tuple[float, ...] | None = None
    init_damping: float = 0.0
    """> 0: a :class:`VelocityFeedback` (paper task only) with this starting damping, 1/s."""

    def setup(self):
        self.rnn = LSTMEncoder(self.lstm_size)
        self.head = MLP(self.hidden, self.action_size, self.last_layer_scale)
        if self.init_damping:
            self.velocity_feedback = VelocityFeedback(self.init_damping, self.action_size, self.action_bound)

    def encode(self, window: jax.Array) -> jax.Array:
        x = input_features(window, self.dt, self.input_scale)
        lead = x.shape[:-2]
        x = x.reshape((-1,) + x.shape[-2:])
        h = self.rnn(x)
        return h.reshape(lead + (self.lstm_size,))

    def __call__(self, window: jax.Array) -> jax.Array:
        h = self.encode(window)
        # The newest frame also goes to the head: the LSTM then only has to carry the target's motion.
        newest = input_features(window, self.dt, self.input_scale)[..., -1, :]
        pre = self.head(jnp.concatenate([h, newest], axis=-1))
        if self.init_damping:
            pre = pre + self.velocity_feedback(_velocity(newest))
        return self.action_bound * jnp.tanh(pre)


class Critic(nn.Module):
    """``Q(input, a)``: an MLP over the concatenated input features and action (action scaled to ±1)."""

    hidden: Sequence[int] = (64, 64)
    action_bound: float = ACTION_BOUND

    @nn.compact
    def __call__(self, inputs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([inputs, action / self.action_bound], axis=-1)
        return MLP(self.hidden, 1)(x)[..., 0]


def window_inputs(window: jax.Array, dt: float, input_scale: tuple[float, ...] | None = None,
                  history: str = "full") -> jax.Array:
    """The critic's flattened encoding of a window: ``"full"`` every frame's features (and any privileged
    extras); ``"target"`` the newest frame's, then only the target part ``[p_t - p_ref,τ, p_ref,τ,
    Δp_ref,τ/dt]`` of older frames, whose vehicle states would reveal the behaviour's previous action."""
    if history == "target":
        if input_scale is not None:
            raise ValueError("window_inputs: history 'target' needs the paper's frames (input_scale None)")
        x = frame_features(window, dt)
        older = x[..., :-1, _TARGET_PART]
        relative = (window[..., -1:, _OBS["position"]] - window[..., :-1, _OBS["target_position"]])
        relative = relative / FRAME_FEATURE_SCALE[FRAME_FEATURE_LAYOUT["position_error"]]
        older = jnp.concatenate([relative, older], axis=-1)
        older = older.reshape(older.shape[:-2] + (math.prod(older.shape[-2:]),))
        return jnp.concatenate([x[..., -1, :], older], axis=-1)
    if history != "full":
        raise ValueError(f"window_inputs: history must be 'full' or 'target', got {history!r}")
    x = input_features(window, dt, input_scale)
    if input_scale is not None and window.shape[-1] > len(input_scale):
        x = jnp.concatenate([x, window[..., len(input_scale):]], axis=-1)
    return x.reshape(x.shape[:-2] + (math.prod(x.shape[-2:]),))
