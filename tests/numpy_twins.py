"""Plain-numpy twins of the networks and the environment step, for tests that compare with them.

Written from the documented equations (uavjax.networks, flax's OptimizedLSTMCell, docs/task.md §1-2), in
float64, sharing no code with the library.
"""
from __future__ import annotations

import jax
import numpy as np

SCALE = np.array([1.0] * 9 + [5.0] * 3 + [3.0] * 3 + [1.0] * 3)


def np_features(window, dt=0.1):
    """Plain-numpy twin of uavjax.networks.frame_features: (..., k, 15) -> (..., k, 18)."""
    p, rest, target = window[..., 0:3], window[..., 3:12], window[..., 12:15]
    prev = np.concatenate([target[..., :1, :], target[..., :-1, :]], axis=-2)
    return np.concatenate([p - target, rest, target, (target - prev) / dt], -1) / SCALE


def np_mlp(params, x):
    names = sorted((k for k in params if k.startswith("Dense_")), key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(params[name]["kernel"], np.float64) + np.asarray(params[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x


def np_velocity_feedback(actor_params, window):
    """The actor's velocity feedback (zero when the actor has none): ``v @ K`` on the three linear
    accelerations' pre-activations, nothing on the angular ones; ``v`` the newest frame's velocity."""
    params = actor_params["params"]
    if "velocity_feedback" not in params:
        return 0.0
    lin = window[..., -1, 3:6] @ np.asarray(params["velocity_feedback"]["kernel"], np.float64)
    return np.concatenate([lin, np.zeros(lin.shape[:-1] + (3,))], -1)


def np_actor(actor_params, window):
    x = np_features(window)[..., -1, :]
    return 5.0 * np.tanh(np_mlp(actor_params["params"]["MLP_0"], x) + np_velocity_feedback(actor_params, window))


def np_critic(critic_params, i, window, action):
    one = jax.tree.map(lambda a: np.asarray(a)[i], critic_params)
    x = np_features(window)
    x = np.concatenate([x.reshape(x.shape[:-2] + (-1,)), action / 5.0], -1)
    return np_mlp(one["params"]["MLP_0"], x)[..., 0]


def np_sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def np_encode(actor_params, window, dt=0.1):
    """Plain-numpy LSTM over the window's frames (flax OptimizedLSTMCell: gates i, f, g, o, each
    ``x @ W_i· + h @ W_h· + b_h·``; c' = f c + i g, h' = o tanh c'; zero initial carry); the last h."""
    cell = jax.tree.map(lambda a: np.asarray(a, np.float64), actor_params["params"]["rnn"]["cell"])
    x = np_features(window, dt)
    h = np.zeros(x.shape[:-2] + (cell["hi"]["kernel"].shape[0],))
    c = np.zeros_like(h)
    for t in range(x.shape[-2]):
        z = {g: x[..., t, :] @ cell["i" + g]["kernel"] + h @ cell["h" + g]["kernel"] + cell["h" + g]["bias"]
             for g in "ifgo"}
        c = np_sigmoid(z["f"]) * c + np_sigmoid(z["i"]) * np.tanh(z["g"])
        h = np_sigmoid(z["o"]) * np.tanh(c)
    return h


def np_lstm_actor(actor_params, window):
    x = np.concatenate([np_encode(actor_params, window), np_features(window)[..., -1, :]], -1)
    return 5.0 * np.tanh(np_mlp(actor_params["params"]["head"], x) + np_velocity_feedback(actor_params, window))


def np_policy(actor_params, window):
    """The MLP or the LSTM actor, whichever the parameters are of."""
    return (np_lstm_actor if "rnn" in actor_params["params"] else np_actor)(actor_params, window)


def np_critic_on(critic_params, i, inputs, action):
    """Critic ``i`` on given (already encoded) inputs."""
    one = jax.tree.map(lambda a: np.asarray(a, np.float64)[i], critic_params)
    return np_mlp(one["params"]["MLP_0"], np.concatenate([inputs, action / 5.0], -1))[..., 0]


def np_target_history(window, dt=0.1):
    """Twin of ``window_inputs(..., history="target")``, one frame at a time: the newest frame's
    features, then per older frame ``[p_now - p_ref, p_ref / 3, (p_ref - p_ref_before) / dt]``."""
    window = np.asarray(window, np.float64)
    k = window.shape[-2]
    parts = [np_features(window, dt)[..., -1, :]]
    p_now = window[..., -1, 0:3]
    for tau in range(k - 1):
        target = window[..., tau, 12:15]
        before = window[..., tau - 1, 12:15] if tau > 0 else target
        parts += [p_now - target, target / 3.0, (target - before) / dt]
    return np.concatenate(parts, -1)


def np_critic_inputs(agent, actor_params, window):
    """The critic's input: the actor's LSTM state (``actor_features``), all frames' features
    (history ``full``) or the newest frame's and the older frames' target (history ``target``)."""
    if agent.critic_input == "actor_features":
        return np_encode(actor_params, window)
    if agent.critic_history == "target":
        return np_target_history(window)
    x = np_features(window)
    return x.reshape(x.shape[:-2] + (-1,))


def as_np(tree):
    return jax.tree.map(lambda a: np.asarray(a, np.float64), tree)


# -- the environment (docs/task.md §1-2) ------------------------------------------------------------------
DT = 0.1


def np_spiral(t):
    """The paper's spiral ``(3 cos 0.3t, 3 sin 0.3t, 0.3t)`` at times ``t``."""
    t = np.asarray(t, np.float64)
    return np.stack([3.0 * np.cos(0.3 * t), 3.0 * np.sin(0.3 * t), 0.3 * t], -1)


def np_env_step(obs, action, step, dt=DT, reward_scale=0.1, reference=np_spiral):
    """``(next_obs, reward)`` of explicit Euler from observation ``obs`` (which holds the whole
    state) at episode step ``step`` under ``action``: clip to ±5; ``p' = p + v dt``, ``v' = v + a dt``,
    ``Θ' = Θ + ω dt`` (roll, pitch clipped to ±π/2, yaw wrapped to [-π, π)), ``ω' = ω + α dt``; the
    next target is ``p_ref((step+1) dt)``; ``r = -λ mean|p' - p_ref((step+1) dt)|``."""
    obs, a = np.asarray(obs, np.float64), np.clip(np.asarray(action, np.float64), -5.0, 5.0)
    p, v, th, om = obs[..., 0:3], obs[..., 3:6], obs[..., 6:9], obs[..., 9:12]
    p2, v2 = p + v * dt, v + a[..., :3] * dt
    th2, om2 = th + om * dt, om + a[..., 3:] * dt
    th2 = np.concatenate([np.clip(th2[..., :2], -np.pi / 2, np.pi / 2),
                          (th2[..., 2:] + np.pi) % (2 * np.pi) - np.pi], -1)
    target = np.broadcast_to(reference((np.asarray(step) + 1) * dt), p2.shape)
    reward = -reward_scale * np.mean(np.abs(p2 - target), -1)
    return np.concatenate([p2, v2, th2, om2, target], -1), reward
