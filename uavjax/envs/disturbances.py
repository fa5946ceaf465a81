"""Disturbances of the tracking task, composable in :class:`~uavjax.envs.uav_env.EnvConfig`.

Each is off by default and then costs nothing in the compiled step (Python ``if``s on the static
config). One step ``t → t+1`` with everything on, in order (m, s, m/s², rad/s², Hz)::

    a_t     = sanitised command (NaN/inf → 0)
    d_t     = a_{t-n}  (0 for t < n)                 actuator delay, n = action_delay_steps
    g_t     = g ⊙ d_t,  g_i = g₀_i + U[-r, r]         actuator gain, drawn per episode
    e_t     = clip(g_t + ε_t, ±5),  ε_t ~ N(0, σ² I)  the paper's action noise (docs/task.md §5)
    v'      = v + (e_t,lin + w(t·dt))·dt,  w_i(t) = W_i + Σ_k A_k sin(2π f_k t + φ_ik)
    obs_t+1 = [p', v', Θ', ω', p_ref] + η_{t+1}       η ~ N(0, diag(s²)); state and reward exact

Wind acts after the ±5 clip (the air pushes regardless of the motors). Per-episode draws use a key
split off only when needed, so the undisturbed task's keys are unchanged.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from uavjax.envs.dynamics import ACTION_SIZE
from uavjax.envs.references import sincos
from uavjax.validation import is_finite_number, is_integer, is_number

OBSERVATION_NOISE_SIZE = 15


def _floats(value: Any) -> tuple[float, ...] | None:
    """A scalar or a sequence of numbers as a tuple of floats; ``None`` if it is neither."""
    if is_number(value, numpy=True):
        return (float(value),)
    if isinstance(value, (tuple, list, np.ndarray)):
        try:
            out = tuple(float(v) for v in np.asarray(value, np.float64).ravel())
        except (TypeError, ValueError):
            return None
        return out
    return None


def normalise_vector(value: Any, size: int, *, scalar_ok: bool) -> float | tuple[float, ...] | None:
    """A config value as a float (if ``scalar_ok`` and scalar) or a ``size``-tuple of floats, else ``None``."""
    if is_number(value, numpy=True):
        return float(value) if scalar_ok else None
    values = _floats(value)
    if values is None or len(values) != size:
        return None
    return values


def state_noise_std(position: float = 0.0, velocity: float = 0.0, attitude: float = 0.0,
                    angular_velocity: float = 0.0, target: float = 0.0) -> tuple[float, ...]:
    """A 15-element ``observation_noise_std`` from one std per observation group (target exact: 0)."""
    return tuple(float(v) for v in np.repeat([position, velocity, attitude, angular_velocity, target], 3))


def observation_noise_on(config) -> bool:
    std = config.observation_noise_std
    return any(s > 0 for s in ((std,) if isinstance(std, float) else std))


def wind_on(config) -> bool:
    return any(w != 0 for w in config.wind_acceleration) or gusts_on(config)


def gusts_on(config) -> bool:
    return any(a != 0 for a in config.wind_gust_amplitude)


def gain_on(config) -> bool:
    g = config.action_gain
    return config.action_gain_range > 0 or any(v != 1.0 for v in ((g,) if isinstance(g, float) else g))


def delay_on(config) -> bool:
    return config.action_delay_steps > 0


def any_on(config) -> bool:
    """Whether any disturbance besides the paper's action noise is on."""
    return observation_noise_on(config) or wind_on(config) or gain_on(config) or delay_on(config)


def needs_episode_state(config) -> bool:
    """Whether ``info["disturbance"]`` exists (delay ring, drawn gain, gust phases)."""
    return delay_on(config) or gain_on(config) or gusts_on(config)


def validate(config, check) -> None:
    """Check and normalise the disturbance fields of an ``EnvConfig`` (``check`` raises its error)."""
    set_ = lambda name, value: object.__setattr__(config, name, value)  # noqa: E731

    std = normalise_vector(config.observation_noise_std, OBSERVATION_NOISE_SIZE, scalar_ok=True)
    check(std is not None and all(math.isfinite(s) and s >= 0 for s in np.atleast_1d(std)),
          "observation_noise_std", config.observation_noise_std,
          f"a finite number >= 0 or {OBSERVATION_NOISE_SIZE} of them (observation units)")
    set_("observation_noise_std", std)

    wind = normalise_vector(config.wind_acceleration, 3, scalar_ok=False)
    check(wind is not None and all(math.isfinite(w) for w in wind), "wind_acceleration",
          config.wind_acceleration, "3 finite numbers (m/s², x y z)")
    set_("wind_acceleration", wind)

    amp, freq = _floats(config.wind_gust_amplitude), _floats(config.wind_gust_frequency)
    check(amp is not None and all(math.isfinite(a) and a >= 0 for a in amp), "wind_gust_amplitude",
          config.wind_gust_amplitude, "finite numbers >= 0 (m/s², one per gust component)")
    check(freq is not None and all(math.isfinite(f) and f >= 0 for f in freq), "wind_gust_frequency",
          config.wind_gust_frequency, "finite numbers >= 0 (Hz, one per gust component)")
    check(len(amp) == len(freq), "wind_gust_frequency", config.wind_gust_frequency,
          f"as many frequencies as wind_gust_amplitude has components ({len(amp)})")
    set_("wind_gust_amplitude", amp)
    set_("wind_gust_frequency", freq)

    n = config.action_delay_steps
    check(is_integer(n, 0, numpy=True),
          "action_delay_steps", n, "an integer >= 0 (steps)")
    set_("action_delay_steps", int(n))

    gain = normalise_vector(config.action_gain, ACTION_SIZE, scalar_ok=True)
    check(gain is not None and all(math.isfinite(g) for g in np.atleast_1d(gain)), "action_gain",
          config.action_gain, f"a finite number or {ACTION_SIZE} of them")
    set_("action_gain", gain)
    r = config.action_gain_range
    check(is_finite_number(r) and r >= 0,
          "action_gain_range", r, "a finite number >= 0")
    set_("action_gain_range", float(r))


def reset(config, key: jax.Array) -> dict[str, jax.Array]:
    """The per-episode disturbance state ``info["disturbance"]`` (keys only for what is on)."""
    gain_key, phase_key = jax.random.split(key)
    out: dict[str, jax.Array] = {}
    if delay_on(config):
        out["past_actions"] = jnp.zeros((config.action_delay_steps, ACTION_SIZE), jnp.float32)
    if gain_on(config):
        nominal = jnp.broadcast_to(jnp.asarray(config.action_gain, jnp.float32), (ACTION_SIZE,))
        if config.action_gain_range > 0:
            u = jax.random.uniform(gain_key, (ACTION_SIZE,), minval=-1.0, maxval=1.0)
            nominal = nominal + config.action_gain_range * u
        out["action_gain"] = nominal
    if gusts_on(config):
        k = len(config.wind_gust_amplitude)
        out["gust_phase"] = jax.random.uniform(phase_key, (3, k), maxval=2.0 * math.pi)
    return out


def actuate(config, episode: dict, command: jax.Array) -> tuple[jax.Array, dict]:
    """Delay then gain: ``g ⊙ a_{t-n}`` (before the action noise and the clip), and the new state."""
    action = command
    if delay_on(config):
        past = episode["past_actions"]
        action = past[0]
        episode = {**episode, "past_actions": jnp.concatenate([past[1:], command[None]], axis=0)}
    if gain_on(config):
        action = episode["action_gain"] * action
    return action, episode


def wind(config, episode: dict, step: jax.Array) -> jax.Array:
    """``w(t·dt)`` (3,), m/s², for the pre-step index ``step``."""
    w = jnp.asarray(config.wind_acceleration, jnp.float32)
    if gusts_on(config):
        t = step.astype(jnp.float32) * config.dt
        amp = jnp.asarray(config.wind_gust_amplitude, jnp.float32)
        omega = jnp.asarray(config.wind_gust_frequency, jnp.float32) * np.float32(2.0 * math.pi)
        s, _ = sincos(omega * t + episode["gust_phase"])
        w = w + jnp.sum(amp * s, axis=-1)
    return w


def gust_closed_form(t: np.ndarray, amplitude: Sequence[float], frequency: Sequence[float],
                     phase: np.ndarray, constant: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """float64 numpy ``w(t)`` ``(len(t), 3)``: ``W_i + Σ_k A_k sin(2π f_k t + φ_ik)`` (for tests/plots)."""
    t = np.asarray(t, np.float64)[:, None, None]
    a, f = np.asarray(amplitude, np.float64), np.asarray(frequency, np.float64)
    return np.asarray(constant, np.float64) + np.sum(a * np.sin(2 * np.pi * f * t + phase), -1)


def observe(config, obs: jax.Array, key: jax.Array) -> jax.Array:
    """The observation the agent sees: ``obs + η``, ``η ~ N(0, diag(s²))`` per element."""
    std = jnp.asarray(config.observation_noise_std, jnp.float32)
    return obs + std * jax.random.normal(key, obs.shape, jnp.float32)


def describe(config) -> str:
    """A short human-readable list of the disturbances that are on (``"none"`` if none)."""
    parts = []
    if config.action_noise_std > 0:
        parts.append(f"action noise σ {config.action_noise_std:g}")
    if observation_noise_on(config):
        std = config.observation_noise_std
        parts.append("observation noise σ " + (f"{std:g}" if isinstance(std, float)
                                               else "(" + " ".join(f"{s:g}" for s in std) + ")"))
    if any(w != 0 for w in config.wind_acceleration):
        parts.append("wind (" + " ".join(f"{w:g}" for w in config.wind_acceleration) + ") m/s²")
    if gusts_on(config):
        parts.append("gusts " + ", ".join(f"{a:g} m/s² at {f:g} Hz" for a, f in
                                          zip(config.wind_gust_amplitude, config.wind_gust_frequency)))
    if delay_on(config):
        parts.append(f"actuator delay {config.action_delay_steps} step(s)")
    if gain_on(config):
        g = config.action_gain
        parts.append("actuator gain " + (f"{g:g}" if isinstance(g, float) else
                                         "(" + " ".join(f"{v:g}" for v in g) + ")")
                     + (f" ± {config.action_gain_range:g}" if config.action_gain_range else ""))
    return ", ".join(parts) if parts else "none"


__all__ = ["actuate", "any_on", "describe", "gust_closed_form", "needs_episode_state", "observe",
           "reset", "state_noise_std", "validate", "wind"]
