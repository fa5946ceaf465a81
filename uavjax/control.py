"""Classical tracking controllers as jittable ``(init, apply)`` policies on one observation (15,).

Per axis the model is a double integrator under explicit (σ = 1) or semi-implicit (σ = 0) Euler; it
follows a discrete reference ``r_t`` exactly with velocity ``w_t`` and acceleration ``f_t`` (explicit
``w_t = (r_{t+1} - r_t)/dt``, semi-implicit ``w_t = (r_t - r_{t-1})/dt``). :func:`pd_controller` is
PD + feedforward on that trajectory, one step ahead (the action at t can no longer move ``p_t + dt·v_t``)::

    x = r_{t+σ} - (p_t + σ·dt·v_t)
    s = sign(x) · min(kp/kd · |x|, G(|x|)),   G(d) = -λ·A·dt + sqrt((λ·A·dt)² + 2·A·d)
    a = clip(f_t + kd · (s - (v_t - w_t)), ±5)

Linear-regime poles: roots of ``z² - (2 - kp·dt² - kd·dt)·z + (1 - kd·dt)``; ``G`` (the speed from which
braking at ``A`` stops within ``d``) keeps deadbeat gains from overshooting at the clip. ``"observation"``
mode extrapolates the seen target, ``r̂_{t+k} = r_t + k·∇ + k(k+1)/2·∇²``; attitude: the same law to 0.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from uavjax import evaluation
from uavjax import metrics as metrics_lib
from uavjax.envs.dynamics import ACTION_BOUND, wrap_angle
from uavjax.envs.references import get_reference
from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv

MODES = ("observation", "oracle")

LINEAR_POLE_RATE = 4.8
"""1/s: the rate ``-ln(ρ)/dt`` of the best *linear* PD on the spiral from rest (ρ = 0.62 at dt 0.1)."""


@dataclasses.dataclass(frozen=True)
class PDGains:
    """Gains of :func:`pd_controller`: ``kp`` 1/s², ``kd`` 1/s (> 0), ``brake`` A in m/s² (``None``:
    linear PD), ``brake_lead`` λ in steps; ``kp_att``, ``kd_att``, ``brake_att`` the same for attitude."""

    kp: float
    kd: float
    brake: float | None = ACTION_BOUND
    brake_lead: float = 0.5
    kp_att: float | None = None
    kd_att: float | None = None
    brake_att: float | None = ACTION_BOUND

    def __post_init__(self):
        if self.kp_att is None:
            object.__setattr__(self, "kp_att", self.kp)
        if self.kd_att is None:
            object.__setattr__(self, "kd_att", self.kd)
        for name in ("kp", "kd", "kp_att", "kd_att"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"PDGains.{name} = {value!r} must be a finite number >= 0")
        if not (self.kd > 0 and self.kd_att > 0):
            raise ValueError("PDGains.kd and kd_att must be > 0")
        for name in ("brake", "brake_att"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"PDGains.{name} = {value!r} must be > 0 or None")


def pd_gains(dt: float, pole: float = 0.0, brake: float | None = ACTION_BOUND,
             brake_lead: float = 0.5) -> PDGains:
    """Gains with the closed-loop double pole ``pole`` (per step, in [0, 1); 0 = deadbeat) at ``dt``:
    ``kd = (1 - ρ²)/dt``, ``kp = (1 - ρ)²/dt²``; the default is deadbeat with the braking limiter."""
    if not 0.0 <= pole < 1.0:
        raise ValueError(f"pole = {pole!r} must be in [0, 1)")
    kd = (1.0 - pole**2) / dt
    kp = (1.0 - pole) ** 2 / dt**2
    return PDGains(kp=kp, kd=kd, brake=brake, brake_lead=brake_lead, brake_att=brake)


def linear_pd_gains(dt: float, pole_rate: float = LINEAR_POLE_RATE) -> PDGains:
    """The best plain linear PD (no limiter) found on the spiral: double pole ``ρ = exp(-rate·dt)``."""
    return pd_gains(dt, pole=math.exp(-pole_rate * dt), brake=None)


class PDCarry(NamedTuple):
    """Controller memory: ``step`` (int32) and the observed targets of the previous two steps (m)."""

    step: jax.Array
    prev_target: jax.Array
    prev_prev_target: jax.Array


def _shaped_command(x, velocity_error, feedforward, kp, kd, brake, lead, dt):
    """``f + kd·(sign(x)·min(kp/kd·|x|, G(|x|)) - velocity_error)``, unclipped."""
    closing = (kp / kd) * x
    if brake is not None:  # written with `where` so that autodiff sees the linear law at x = 0
        b = lead * brake * dt
        limit = -b + jnp.sqrt(b * b + 2.0 * brake * jnp.abs(x) + 1e-12)  # finite grad at 0
        closing = jnp.where(jnp.abs(closing) <= limit, closing, jnp.sign(x) * limit)
    return feedforward + kd * (closing - velocity_error)


def _config_of(env_or_config: EnvConfig | UAVTrackingEnv) -> EnvConfig:
    if isinstance(env_or_config, EnvConfig):
        return env_or_config
    config = getattr(env_or_config, "config", None)
    if isinstance(config, EnvConfig):
        return config
    raise TypeError(f"expected an EnvConfig or a uavjax env, got {type(env_or_config).__name__}")


def pd_controller(
    env_config: EnvConfig | UAVTrackingEnv,
    mode: str = "observation",
    gains: PDGains | None = None,
    *,
    reference_params: Mapping[str, Any] | None = None,
    order: int = 2,
) -> tuple[Callable[[jax.Array], PDCarry], Callable[[PDCarry, jax.Array], tuple[jax.Array, PDCarry]]]:
    """PD + feedforward tracker for ``env_config``'s task as ``(init, apply)`` (action (6,)); ``gains``
    default to :func:`pd_gains` ``(dt)``, ``reference_params`` (oracle, may be traced) override the
    config's, ``order`` (observation) is the target extrapolation order (0, 1, 2)."""
    config = _config_of(env_config)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
    if reference_params is not None and mode != "oracle":
        raise ValueError("reference_params is only used by mode='oracle'")
    dt = config.dt
    gains = pd_gains(dt) if gains is None else gains
    sigma = 1.0 if config.integrator == "explicit" else 0.0
    family = get_reference(config.trajectory)
    params = family.params({**dict(config.trajectory_params), **dict(reference_params or {})})
    params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}

    def init(first_obs: jax.Array) -> PDCarry:
        target = jnp.asarray(first_obs, jnp.float32)[12:15]
        return PDCarry(step=jnp.int32(0), prev_target=target, prev_prev_target=target)

    def targets(carry: PDCarry, target: jax.Array):
        """(r_{t+σ}, w_t, f_t) of the discrete reference."""
        if mode == "oracle":
            t = carry.step.astype(jnp.float32)
            ahead = family.fn((t + sigma) * dt, **params)
            mid = family.fn((t + sigma - 0.5) * dt, **params)
            return ahead.position, mid.velocity, ahead.acceleration
        n = carry.step
        d1 = jnp.where(n >= 1, target - carry.prev_target, 0.0) if order >= 1 else 0.0 * target
        d2 = (jnp.where(n >= 2, target - 2.0 * carry.prev_target + carry.prev_prev_target, 0.0)
              if order >= 2 else 0.0 * target)

        def extrapolate(k: float) -> jax.Array:
            return target + k * d1 + 0.5 * k * (k + 1.0) * d2

        r_ahead = extrapolate(sigma)
        return r_ahead, (r_ahead - extrapolate(sigma - 1.0)) / dt, d2 / (dt * dt)

    def apply(carry: PDCarry, obs: jax.Array) -> tuple[jax.Array, PDCarry]:
        obs = jnp.asarray(obs, jnp.float32)
        p, v, att, omega, target = obs[0:3], obs[3:6], obs[6:9], obs[9:12], obs[12:15]
        r_ahead, w, f = targets(carry, target)
        x = r_ahead - (p + sigma * dt * v)
        a_lin = _shaped_command(x, v - w, f, gains.kp, gains.kd, gains.brake, gains.brake_lead, dt)
        x_att = -wrap_angle(att + sigma * dt * omega)
        a_ang = _shaped_command(x_att, omega, 0.0, gains.kp_att, gains.kd_att, gains.brake_att,
                                gains.brake_lead, dt)
        action = jnp.clip(jnp.concatenate([a_lin, a_ang]), -ACTION_BOUND, ACTION_BOUND)
        new_carry = PDCarry(step=carry.step + 1, prev_target=target, prev_prev_target=carry.prev_target)
        return action.astype(jnp.float32), new_carry

    return init, apply


WEAK_PD_GAINS = dict(kp=6.0, kd=4.0, kp_att=4.0, kd_att=4.0)
"""Gains of :func:`weak_pd_controller` (1/s², 1/s): deliberately soft, so that a cloned copy of it
leaves room above it for the online phase."""


def weak_pd_controller(
    env_config: EnvConfig | UAVTrackingEnv,
) -> tuple[Callable[[jax.Array], jax.Array], Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]]:
    """A plain, lagging PD with velocity feedforward only, as ``(init, apply)`` (``pd_weak``)::

        a_lin = clip(6 (r_t - p) + 4 (ŵ_t - v), ±5),   ŵ_t = (r_t - r_{t-1}) / dt  (ŵ_0 = 0)
        a_ang = clip(-4 Θ - 4 ω, ±5)
    """
    dt = jnp.float32(_config_of(env_config).dt)
    g = WEAK_PD_GAINS

    def init(first_obs: jax.Array) -> jax.Array:
        return jnp.asarray(first_obs, jnp.float32)[12:15]

    def apply(prev_target: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        obs = jnp.asarray(obs, jnp.float32)
        p, v, att, omega, target = obs[0:3], obs[3:6], obs[6:9], obs[9:12], obs[12:15]
        w = (target - prev_target) / dt
        a_lin = g["kp"] * (target - p) + g["kd"] * (w - v)
        a_ang = -g["kp_att"] * att - g["kd_att"] * omega
        action = jnp.clip(jnp.concatenate([a_lin, a_ang]), -ACTION_BOUND, ACTION_BOUND)
        return action.astype(jnp.float32), target

    return init, apply


def evaluate_policy(
    env_config: EnvConfig | UAVTrackingEnv,
    init: evaluation.PolicyInit,
    apply: evaluation.PolicyApply,
    *,
    seed: int = 0,
    num_episodes: int = 1,
    **overrides: Any,
) -> dict:
    """docs/task.md §4 metrics and ``"return"`` of ``(init, apply)``, mean over episodes from ``seed``."""
    config = _config_of(env_config)
    if overrides:
        config = config.replace(**overrides)
    env = UAVTrackingEnv(config)
    keys = evaluation.episode_keys(range(seed, seed + num_episodes))

    @jax.jit
    def run(keys):
        _, metrics = evaluation.evaluate_episodes(env, lambda _: (init, apply), None, keys)
        return jax.tree.map(lambda m: jnp.mean(m, axis=0), metrics)

    return metrics_lib.to_floats(run(keys))
