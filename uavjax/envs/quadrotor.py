"""The quadrotor tracking task as a brax ``Env``: ``make_env("quadrotor")`` (docs/quadrotor.md).

Action (4,): motor commands ``u ∈ [-1, 1]``, ``f_cmd,i = (u_i + 1)/2 · f_max,i`` (not thrust and body
rates: the motor lag and saturation they act on are where a controller can beat Lee's). Observation
(:func:`observation_layout`):

====================  ====  =================================================================
position_error        3     ``p_t - p_ref(t·dt)``, world frame, m
velocity_error        3     ``v_t - v_ref(t·dt)``, m/s
rotation              9     ``R(q_t)`` row-major (body → world)
body_rate             3     ``ω_t``, rad/s
last_action           4     ``u_{t-1}`` as applied; at reset the nominal hover command
preview               3K    ``p_ref((t + n_k)·dt) - p_ref(t·dt)`` for ``n_k`` in preview_steps, m
====================  ====  =================================================================

``privileged_observation=True`` appends the critic's 16 extras (``PRIVILEGED_LAYOUT``). The reward
is minus the :class:`QuadrotorConfig` cost after the step, minus ``termination_penalty`` on a crash
(``done``; ``info["truncation"]`` marks the time limit only).
"""
from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from uavjax.envs import quadrotor_dynamics as qd
from uavjax.envs import quadrotor_references as qref
from uavjax.envs.references import sincos
from uavjax.envs.quadrotor_config import RANDOMIZED_OVERRIDES, RECOVERY_OVERRIDES, QuadrotorConfig
from uavjax.envs.uav_env import compute_once

ACTION_SIZE = 4
BASE_OBSERVATION_LAYOUT: dict[str, slice] = {
    "position_error": slice(0, 3),
    "velocity_error": slice(3, 6),
    "rotation": slice(6, 15),
    "body_rate": slice(15, 18),
    "last_action": slice(18, 22),
}
"""The observation's fixed part; the preview (3 per look-ahead time) follows at index 22."""
PREVIEW_START = 22

PRIVILEGED_SIZE = 16
PRIVILEGED_LAYOUT: dict[str, slice] = {
    "thrust": slice(0, 4),
    "mass": slice(4, 5),
    "inertia": slice(5, 8),
    "max_thrust": slice(8, 12),
    "motor_time_constant": slice(12, 13),
    "force": slice(13, 16),
}
"""The privileged extras, offsets relative to ``actor_observation_size``."""


def actor_observation_size(config: QuadrotorConfig) -> int:
    return PREVIEW_START + 3 * len(config.preview_steps) + (3 if config.integral_observation else 0)


def observation_layout(config: QuadrotorConfig) -> dict[str, slice]:
    """Name → slice of every group of the observation of ``config`` (see the module docstring)."""
    n = actor_observation_size(config)
    end = PREVIEW_START + 3 * len(config.preview_steps)
    out = {**BASE_OBSERVATION_LAYOUT, "preview": slice(PREVIEW_START, end)}
    if config.integral_observation:
        out["position_error_integral"] = slice(end, n)
    if config.privileged_observation:
        out.update({f"privileged_{k}": slice(n + s.start, n + s.stop)
                    for k, s in PRIVILEGED_LAYOUT.items()})
    return out


def observation_scale(config: QuadrotorConfig) -> tuple[float, ...]:
    """A typical magnitude of each actor observation element (a preview: 2 m/s × its look-ahead time)."""
    scale = [0.1] * 3 + [0.5] * 3 + [1.0] * 9 + [2.0] * 3 + [1.0] * 4
    for t in config.preview_times:
        scale += [2.0 * t] * 3
    if config.integral_observation:  # 1 cm held for 1 s
        scale += [0.01] * 3
    assert len(scale) == actor_observation_size(config)
    return tuple(scale)


def hover_command(config: QuadrotorConfig) -> float:
    """The normalised command that holds the nominal vehicle still: ``2 (m g / 4) / f_max - 1``."""
    return 2.0 * (config.mass * config.gravity / qd.NUM_MOTORS) / config.max_thrust - 1.0


def flat_attitude(acceleration: jax.Array, jerk: jax.Array, gravity: float | jax.Array
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The attitude and body rates that an acceleration and jerk need at yaw 0 (Lee's construction):
    ``b₃ = (a + g e₃)/|a + g e₃|``, ``b₂ = b₃ × e₁ / |·|``, ``b₁ = b₂ × b₃``, ``ω = (-h·b₂, h·b₁, 0)`` with
    ``h = (j - (b₃·j) b₃)/|a + g e₃|``. Returns ``(R (3, 3), ω (3,), |a + g e₃|)``."""
    f = acceleration + jnp.asarray([0.0, 0.0, 1.0], jnp.float32) * gravity
    norm = jnp.linalg.norm(f)
    b3 = f / norm
    b2 = jnp.cross(b3, jnp.asarray([1.0, 0.0, 0.0], jnp.float32))
    b2 = b2 / jnp.linalg.norm(b2)
    b1 = jnp.cross(b2, b3)
    h = (jerk - jnp.dot(b3, jerk) * b3) / norm
    omega = jnp.stack([-jnp.dot(h, b2), jnp.dot(h, b1), jnp.float32(0.0)])
    return jnp.stack([b1, b2, b3], axis=-1), omega, norm


class QuadrotorEnv(Env):
    """Rigid-body quadrotor trajectory tracking in brax's ``Env`` API (see the module docstring)."""

    def __init__(self, config: QuadrotorConfig | None = None, **overrides: Any):
        config = QuadrotorConfig() if config is None else config
        self.config = config.replace(**overrides) if overrides else config
        self._hover_command = hover_command(self.config)
        self._nominal = self.config.nominal_params()
        self._reference = self.config.reference_coefficients()
        self._preview_basis = qref.preview_basis(self._reference, self.config.preview_times)

    @property
    def observation_size(self) -> int:
        extra = PRIVILEGED_SIZE if self.config.privileged_observation else 0
        return actor_observation_size(self.config) + extra

    @property
    def actor_observation_size(self) -> int:
        """The leading part of the observation an actor (and a deployed policy) may read."""
        return actor_observation_size(self.config)

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "uavjax"

    def reset(self, rng: jax.Array) -> State:
        """Start an episode: draw the reference, the vehicle's parameters, the start and the noise force."""
        ref_key, param_key, init_key, noise_key = jax.random.split(rng, 4)
        reference = (qref.sample_training(ref_key, self.config.training_families)
                     if self.config.reference_distribution == "train"
                     else self._reference)
        params = self.sample_params(param_key)
        physical = self.initial_state(init_key, reference, params)
        return self.reset_to(physical, reference, params, noise_key)

    def reset_to(self, physical: qd.QuadState, reference: qref.Harmonic, params: qd.QuadParams,
                 rng: jax.Array) -> State:
        """Start an episode at step 0 from a given state, reference and vehicle."""
        cfg = self.config
        force = jnp.zeros(3, jnp.float32)
        if cfg.force_noise_on:
            rng, force_key = jax.random.split(rng)
            force = cfg.force_noise_std * jax.random.normal(force_key, (3,), jnp.float32)
        basis = qref.preview_basis(reference, cfg.preview_times)
        target = qref.evaluate(reference, jnp.float32(0.0))
        last_action = jnp.full((ACTION_SIZE,), self._hover_command, jnp.float32)
        zero = jnp.float32(0.0)
        info = {
            "target_position": target.position,
            "target_velocity": target.velocity,
            "step": jnp.int32(0),
            "rng": rng,
            "truncation": zero,
            "nonfinite_action": zero,
            "last_action": last_action,
            "reference": reference,
            "preview_basis": basis,
            "params": params,
            "force": force,
        }
        if cfg.integral_observation:
            info["position_integral"] = jnp.zeros(3, jnp.float32)
        # Vector operations here, not the step's per-component form: a reset runs once per episode.
        parts = [physical.position - target.position, physical.velocity - target.velocity,
                 qd.rotation_matrix(physical.quaternion).reshape(-1), physical.body_rate, last_action]
        if cfg.preview_steps:
            parts.append(qref.preview_offsets(reference, jnp.float32(0.0), cfg.preview_times,
                                              basis).reshape(-1))
        if cfg.integral_observation:
            parts.append(info["position_integral"])
        obs = jnp.concatenate(parts + self._privileged(physical.thrust, params, force))
        return State(pipeline_state=physical, obs=obs, reward=zero, done=zero,
                     metrics={"position_error": jnp.linalg.norm(physical.position - target.position),
                              "crashed": zero},
                     info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """Apply the normalised motor commands ``action`` (shape (4,), float) for ``dt``."""
        cfg = self.config
        action = jnp.asarray(action)
        if action.shape != (ACTION_SIZE,):
            raise ValueError(f"action must have shape ({ACTION_SIZE},) for one environment "
                             f"(vmap over a batch), got shape {action.shape}")
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise TypeError(f"action must be a floating-point array of shape ({ACTION_SIZE},), "
                            f"got dtype {action.dtype}")
        # The action into one buffer: otherwise each consumer re-evaluates the policy fused into it.
        action = compute_once(action.astype(jnp.float32))
        finite = jnp.isfinite(action)
        # Each motor's command in its own contiguous buffer: strided columns slow every RK4 kernel.
        u_parts = tuple(compute_once(jnp.clip(jnp.where(finite[i], action[i], 0.0), -1.0, 1.0))
                        for i in range(ACTION_SIZE))
        u = qd.assemble(*u_parts)
        info = state.info
        # Nominal parameters as compile-time constants: XLA would re-derive 1/m, 1/J, 1/τ per kernel.
        params: qd.QuadParams = info["params"] if cfg.randomized else self._nominal
        command = tuple((u_parts[i] + 1.0) * 0.5 * params.max_thrust[i] for i in range(ACTION_SIZE))
        # No force at all: the zeros stay compile-time constants rather than an input array.
        force = info["force"] if cfg.force_noise_on else None
        if any(f != 0 for f in cfg.external_force):
            force = (0.0 if force is None else force) + jnp.asarray(cfg.external_force, jnp.float32)
        rng = info["rng"]
        next_force = info["force"]
        if cfg.force_noise_on:
            rng, key = jax.random.split(rng)
            rho = (math.exp(-cfg.dt / cfg.force_noise_correlation_time)
                   if cfg.force_noise_correlation_time > 0 else 0.0)
            next_force = (rho * next_force + cfg.force_noise_std * math.sqrt(1.0 - rho * rho)
                          * jax.random.normal(key, (3,), jnp.float32))
        y0 = state.pipeline_state.components()
        force_parts = (0.0, 0.0, 0.0) if force is None else tuple(compute_once(force[i])
                                                                   for i in range(3))
        y = qd.step_components(y0, command, params, cfg.dt, cfg.substeps, force_parts,
                               materialize=compute_once if cfg.randomized else None)
        # One buffer per component (compute_once): otherwise each reader re-derives it through RK4.
        y = tuple(compute_once(x) for x in y)
        next_step = info["step"] + 1
        t = next_step.astype(jnp.float32) * cfg.dt
        reference, basis = self._reference_of(info)
        target, preview = _target_components(reference, basis, t, cfg.preview_times)
        e_p = [y[i] - target[0][i] for i in range(3)]
        e_v = [y[3 + i] - target[1][i] for i in range(3)]
        dist2 = e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2]
        # "distance": the 1e-8 keeps the gradient of √ finite exactly on the target
        position_term = dist2 if cfg.position_cost == "squared" else jnp.sqrt(dist2 + 1e-8)
        cost = cfg.position_weight * position_term + cfg.velocity_weight * (
            e_v[0] * e_v[0] + e_v[1] * e_v[1] + e_v[2] * e_v[2])
        r = qd.rotation_components(*y[6:10])
        if cfg.attitude_weight > 0:
            fx, fy, fz = target[2][0], target[2][1], target[2][2] + cfg.gravity
            alignment = (r[2] * fx + r[5] * fy + r[8] * fz) * jax.lax.rsqrt(fx * fx + fy * fy + fz * fz)
            cost = cost + cfg.attitude_weight * jnp.maximum(1.0 - alignment, 0.0)
        if cfg.yaw_weight > 0:
            cos_yaw = r[0] * jax.lax.rsqrt(r[0] * r[0] + r[3] * r[3] + 1e-12)
            cost = cost + cfg.yaw_weight * jnp.maximum(1.0 - cos_yaw, 0.0)
        if cfg.action_rate_weight > 0:
            du = [u_parts[i] - info["last_action"][i] for i in range(ACTION_SIZE)]
            cost = cost + cfg.action_rate_weight * (du[0] ** 2 + du[1] ** 2 + du[2] ** 2 + du[3] ** 2)
        crashed = jnp.logical_or(dist2 > cfg.max_position_error ** 2, y[2] < cfg.ground_height)
        crashed = crashed.astype(jnp.float32)
        time_up = (next_step >= cfg.episode_steps).astype(jnp.float32)
        scalars = (e_p + e_v + list(r) + list(y[10:13]) + list(u_parts)
                   + [x for offset in preview for x in offset])
        integral = None
        if cfg.integral_observation:  # Lee's own integrator: Σ dt·e_p of the observations so far
            integral = info["position_integral"] + cfg.dt * state.obs[0:3]
            scalars += [integral[0], integral[1], integral[2]]
        obs = self._observation(scalars, y, params,
                                jnp.zeros(3, jnp.float32) if force is None else force)
        new_info = {
            **info,
            "target_position": qd.assemble(*target[0]),
            "target_velocity": qd.assemble(*target[1]),
            "step": next_step,
            "rng": rng,
            "truncation": time_up * (1.0 - crashed),
            "nonfinite_action": 1.0 - jnp.all(finite).astype(jnp.float32),
            "last_action": u,
            "force": next_force,
        }
        if integral is not None:
            new_info["position_integral"] = integral
        return state.replace(
            pipeline_state=qd.QuadState.from_components(y),
            obs=obs,
            reward=-cost - cfg.termination_penalty * crashed,
            done=jnp.maximum(crashed, time_up),
            metrics={"position_error": jnp.sqrt(dist2), "crashed": crashed},
            info=new_info,
        )

    def _reference_of(self, info) -> tuple[qref.Harmonic, tuple[jax.Array, jax.Array]]:
        """The reference coefficients and preview basis: constants for a fixed reference (XLA folds them)."""
        if self.config.reference_distribution == "none":
            return self._reference, self._preview_basis
        return info["reference"], info["preview_basis"]

    def sample_params(self, rng: jax.Array) -> qd.QuadParams:
        """The vehicle of one episode: nominal values times ``1 + U[-s, s]`` (per axis / motor)."""
        cfg = self.config
        nominal = cfg.nominal_params()
        if not cfg.randomized:
            return nominal
        u = jax.random.uniform(rng, (9,), minval=-1.0, maxval=1.0)   # one random-bits kernel
        return nominal.replace(
            mass=nominal.mass * (1.0 + cfg.mass_spread * u[0]),
            inertia=nominal.inertia * (1.0 + cfg.inertia_spread * u[1:4]),
            max_thrust=nominal.max_thrust * (1.0 + cfg.max_thrust_spread * u[4:8]),
            motor_time_constant=nominal.motor_time_constant * (
                1.0 + cfg.motor_time_constant_spread * u[8]))

    def initial_state(self, rng: jax.Array, reference: qref.Harmonic, params: qd.QuadParams
                      ) -> qd.QuadState:
        """The start of ``initial_state`` (see :class:`QuadrotorConfig`)."""
        cfg = self.config
        target = qref.evaluate(reference, jnp.float32(0.0))
        if cfg.initial_state == "rest":
            return qd.QuadState.hover(target.position, jnp.minimum(params.hover_thrust(),
                                                                   params.max_thrust))
        rot, omega, accel = flat_attitude(target.acceleration, target.jerk, cfg.gravity)
        q = qd.quaternion_from_rotation(rot)
        p, v = target.position, target.velocity
        if cfg.initial_state == "random":
            u = jax.random.uniform(rng, (4, 3), minval=-1.0, maxval=1.0)
            p = p + cfg.initial_position_range * u[0]
            v = v + cfg.initial_velocity_range * u[1]
            q = qd.quaternion_product(q, qd.rotation_vector_quaternion(cfg.initial_tilt_range * u[2]))
            omega = omega + cfg.initial_rate_range * u[3]
        elif cfg.initial_state == "recovery":
            box_key, ball_key = jax.random.split(rng)
            u = jax.random.uniform(box_key, (3, 3), minval=-1.0, maxval=1.0)
            p = p + cfg.initial_position_range * u[0]
            v = v + cfg.initial_velocity_range * u[1]
            omega = omega + cfg.initial_rate_range * u[2]
            q = qd.quaternion_product(q, qd.rotation_vector_quaternion(
                cfg.initial_tilt_range * uniform_ball(ball_key)))
        thrust = jnp.minimum(params.mass * accel / qd.NUM_MOTORS, params.max_thrust)
        return qd.QuadState.create(position=p, velocity=v, quaternion=q, body_rate=omega, thrust=thrust)

    def _privileged(self, thrust: jax.Array, params: qd.QuadParams, force: jax.Array) -> list:
        """The critic's extras (``PRIVILEGED_LAYOUT``) as a list of vectors; empty when off."""
        cfg = self.config
        if not cfg.privileged_observation:
            return []
        return [2.0 * thrust / cfg.max_thrust - 1.0,
                (params.mass / cfg.mass - 1.0)[None],
                params.inertia / jnp.asarray(cfg.inertia, jnp.float32) - 1.0,
                params.max_thrust / cfg.max_thrust - 1.0,
                (params.motor_time_constant / cfg.motor_time_constant - 1.0)[None],
                force / (cfg.mass * cfg.gravity)]

    def _observation(self, scalars: list, y, params: qd.QuadParams, force: jax.Array) -> jax.Array:
        """The observation from its actor scalars (one concatenation: assembled vectors cost selects)."""
        parts = [jnp.asarray(x, jnp.float32)[None] for x in scalars]
        thrust = jnp.concatenate([x[None] for x in y[13:17]]) if self.config.privileged_observation \
            else None
        return jnp.concatenate(parts + self._privileged(thrust, params, force), axis=-1)


def uniform_ball(rng: jax.Array) -> jax.Array:
    """A point drawn uniformly in the unit ball of R³: a Gaussian's direction times ``U^(1/3)``."""
    direction_key, radius_key = jax.random.split(rng)
    n = jax.random.normal(direction_key, (3,), jnp.float32)
    radius = jax.random.uniform(radius_key, (), jnp.float32) ** (1.0 / 3.0)
    return radius * n / jnp.maximum(jnp.linalg.norm(n), 1e-12)


def _target_components(reference: qref.Harmonic, basis, t, preview_times):
    """Per-axis target scalars ``((p, v, a), previews)`` at ``t``, sharing one sin/cos per axis."""
    s, c = sincos(reference.rate * t + reference.phase)
    s, c = compute_once(s), compute_once(c)
    r, r1, r2, _, rho = qref.ramp_terms(reference.ramp, t)
    ahead = [qref.ramp_terms(reference.ramp, t + tau) for tau in preview_times]
    cos_wt, sin_wt = basis
    pos, vel, acc = [], [], []
    previews = [[] for _ in preview_times]
    for i in range(3):
        a, w, d = reference.amplitude[i], reference.rate[i], reference.drift[i]
        pos.append(reference.center[i] + a * r * s[i] + d * rho)
        vel.append(a * (r1 * s[i] + r * w * c[i]) + d * r)
        acc.append(a * (r2 * s[i] + 2.0 * r1 * w * c[i] - r * w * w * s[i]) + d * r1)
        for k, (rk, _, _, _, rhok) in enumerate(ahead):
            moved = rk * (s[i] * cos_wt[k, i] + c[i] * sin_wt[k, i])
            previews[k].append(a * (moved - r * s[i]) + d * (rhok - rho))
    return (tuple(pos), tuple(vel), tuple(acc)), [tuple(p) for p in previews]


QUADROTOR_PRESETS: dict[str, QuadrotorConfig] = {
    "quadrotor": QuadrotorConfig(),
    "quadrotor_randomized": QuadrotorConfig(**RANDOMIZED_OVERRIDES),
    "quadrotor_recovery": QuadrotorConfig(**RECOVERY_OVERRIDES),
}
"""``quadrotor``: nominal Crazyflie, figure-8 of period 4 s, 10 s episodes. ``quadrotor_randomized``:
the same with the parameter spreads and the noise force of ``RANDOMIZED_OVERRIDES``.
``quadrotor_recovery``: recovery to hover from ``RECOVERY_OVERRIDES``' starts, 5 s episodes."""


def make_quadrotor_env(name: str = "quadrotor", **overrides: Any) -> QuadrotorEnv:
    """The quadrotor preset ``name`` with config fields overridden."""
    if name not in QUADROTOR_PRESETS:
        raise ValueError(f"unknown quadrotor environment {name!r}; known: {sorted(QUADROTOR_PRESETS)}")
    return QuadrotorEnv(QUADROTOR_PRESETS[name].replace(**overrides))


__all__ = ["ACTION_SIZE", "BASE_OBSERVATION_LAYOUT", "PREVIEW_START", "PRIVILEGED_LAYOUT",
           "PRIVILEGED_SIZE", "QUADROTOR_PRESETS", "QuadrotorEnv", "actor_observation_size",
           "flat_attitude", "hover_command", "make_quadrotor_env", "observation_layout",
           "observation_scale", "uniform_ball"]
