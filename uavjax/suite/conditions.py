"""Evaluation conditions: a task (always from rest), its noise seeds and what the paper calls it.

Episode ``j`` of a condition runs from ``PRNGKey(noise_seeds[j])`` (:func:`uavjax.evaluation.episode_keys`).
"""
from __future__ import annotations

import dataclasses
import re
from typing import Any, Mapping

from uavjax.envs.uav_env import EnvConfig
from uavjax.validation import is_integer, is_number

DEFAULT_NOISE_SEEDS = 5
"""Noise episodes averaged per policy under a random disturbance, unless told otherwise."""


@dataclasses.dataclass(frozen=True)
class Condition:
    """One evaluation task: env (from rest) and noise keys; ``tell_policy_dt``: policies run ``at_dt``."""

    name: str
    label: str
    env: EnvConfig
    noise_seeds: tuple[int, ...] = (0,)
    tell_policy_dt: bool = True

    @property
    def paper_key(self) -> str | None:
        return paper_key(self.env)

    def to_dict(self) -> dict:
        return {"name": self.name, "label": self.label, "env": self.env.to_dict(),
                "noise_seeds": list(self.noise_seeds), "paper_key": self.paper_key,
                "tell_policy_dt": self.tell_policy_dt,
                "limit_note": limit_note(self.env)}


def normal_condition(d: dict) -> dict:
    """A stored condition dict as the current code writes it (``ValueError``/``TypeError`` if stale)."""
    return {**d, "env": EnvConfig.from_dict(d["env"]).to_dict()}


def paper_key(env: EnvConfig) -> str | None:
    """``"no_disturbance"``/``"disturbance"`` if ``env`` is one of the paper's tables, else ``None``."""
    default = EnvConfig()
    normal = env.replace(action_noise_std=0.0, reward_scale=default.reward_scale,
                         integrator=default.integrator,
                         initial_position_range=default.initial_position_range,
                         initial_velocity_range=default.initial_velocity_range)
    if normal != default:
        return None
    return {0.0: "no_disturbance", 0.5: "disturbance"}.get(env.action_noise_std)


def limit_note(env: EnvConfig) -> str:
    note = ("optimal-control limit over all action sequences within ±5 (uavjax.limit): MAE figures of "
            "the L1 optimum, RMSE figures of the L2 optimum; velocity figures are those of the "
            "position-optimal trajectories (not a bound)")
    if env != env.without_disturbances():
        note += "; the disturbance-free limit (no controller can undo a disturbance it has not seen yet)"
    return note


_SHORT_NAMES = {"action_noise_std": "noise", "reward_scale": "lambda", "episode_steps": "N"}


def condition_name(env: EnvConfig, base: EnvConfig) -> str:
    """A directory name for ``env``: trajectory, dt and every other field that differs from ``base``."""
    parts = [env.trajectory, f"dt{env.dt:g}"]
    if env.trajectory_params:
        parts.append("-".join(f"{k}{v:g}" for k, v in env.trajectory_params))
    for f in dataclasses.fields(EnvConfig):
        name, value = f.name, getattr(env, f.name)
        if name in ("trajectory", "dt", "trajectory_params"):
            continue
        if name == "episode_steps":
            if value != steps_for_duration(base, env.dt):
                parts.append(f"N{value}")
            continue
        if value == getattr(base, name):
            continue
        if isinstance(value, str):
            parts.append(value)
        elif is_number(value):
            parts.append(f"{_SHORT_NAMES.get(name, name)}{value:g}")
        else:
            parts.append(f"{name}{value}")
    return "_".join(parts)


def steps_for_duration(base: EnvConfig, dt: float) -> int:
    """Steps that keep ``base``'s episode duration at step length ``dt``."""
    return max(1, int(round(base.episode_steps * base.dt / dt)))


def paper_conditions(train_env: EnvConfig, noise_std: float = 0.5, noise_seeds: int = DEFAULT_NOISE_SEEDS,
                     generalisation_dt: float = 0.05) -> list[Condition]:
    """docs/task.md §5 Experiments 2–4 on the training task ``train_env`` (from rest)."""
    base = train_env.evaluation_config()
    dt_env = base.replace(dt=generalisation_dt, episode_steps=steps_for_duration(base, generalisation_dt))
    return [
        Condition("exp2_clean", f"Experiment 2: {base.trajectory}, dt {base.dt:g}, {base.episode_steps} "
                  "steps, deterministic policy from rest, no disturbance", base, (0,)),
        Condition("exp3_disturbed", f"Experiment 3: as Experiment 2 with action noise σ = {noise_std:g} "
                  f"(mean over noise seeds 0–{noise_seeds - 1})",
                  base.replace(action_noise_std=noise_std), tuple(range(noise_seeds))),
        Condition(f"exp4_dt{generalisation_dt:g}",
                  f"Experiment 4: the dt {base.dt:g} policies at dt {generalisation_dt:g} for "
                  f"{dt_env.episode_steps} steps (same {base.duration:g} s; the policies are told the new "
                  "sample time, Policy.at_dt)", dt_env, (0,)),
    ]


def condition(base: EnvConfig, overrides: Mapping[str, Any] | None = None, *, noise_seeds: int | None = None,
              tell_policy_dt: bool = True, name: str | None = None) -> Condition:
    """Training task ``base`` with ``overrides``, from rest (another ``dt`` keeps the duration)."""
    base = base.evaluation_config()
    given = dict(overrides or {})
    if "trajectory" in given and given["trajectory"] != base.trajectory and "trajectory_params" not in given:
        given["trajectory_params"] = ()  # the training family's parameters do not fit another family
    if "episode_steps" not in given and "dt" in given:
        given["episode_steps"] = steps_for_duration(base, given["dt"])
    env = base.replace(**given)
    if noise_seeds is not None and not is_integer(noise_seeds, 1):
        raise ValueError(f"--noise-seeds = {noise_seeds} is invalid: allowed an integer >= 1")
    n = (noise_seeds or DEFAULT_NOISE_SEEDS) if env.action_noise_std > 0 else 1
    name = name or condition_name(env, base)
    if not re.fullmatch(r"[\w.\-=]+", name):
        raise ValueError(f"--name {name!r} is invalid: allowed letters, digits and . _ - =")
    label = (f"{env.trajectory}, dt {env.dt:g}, {env.episode_steps} steps ({env.duration:g} s), from "
             f"{env.initial_state}, action noise σ = {env.action_noise_std:g}"
             + (f" (mean over noise seeds 0–{n - 1})" if env.action_noise_std > 0 else ""))
    if not tell_policy_dt and env.dt != base.dt:
        label += "; policies not told the new dt"
    return Condition(name, label, env, tuple(range(n)), tell_policy_dt)


__all__ = ["Condition", "DEFAULT_NOISE_SEEDS", "condition", "condition_name", "limit_note",
           "normal_condition", "paper_conditions", "paper_key", "steps_for_duration"]
