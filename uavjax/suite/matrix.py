"""The evaluation matrix: policies × references × disturbances (:data:`DISTURBANCES`).

Rows: every saved policy of a run, the two PD controllers and the noise-free limit; references: every
mixture family at its ``default``, ``validation`` and ``test`` parameters; episodes from rest, one
compiled program per (network, disturbance).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from uavjax.envs.disturbances import state_noise_std
from uavjax.envs.uav_env import EnvConfig
from uavjax.suite.rows import label, solve_limit
from uavjax.suite.runs import seed_number


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """One column: EnvConfig ``overrides`` and optionally ``wrap(env)`` (``randomised``: keyed draws)."""

    name: str
    label: str
    overrides: dict
    wrap: Callable | None = None
    randomised: bool = False

    @property
    def random(self) -> bool:
        """Whether episodes differ by their key (then several noise episodes are averaged)."""
        o = self.overrides
        return bool(self.randomised or o.get("action_noise_std") or o.get("observation_noise_std")
                    or o.get("wind_gust_amplitude") or o.get("action_gain_range"))


DISTURBANCES: dict[str, Disturbance] = {d.name: d for d in (
    Disturbance("none", "none", {}),
    Disturbance("action_noise", "action noise σ 0.5", {"action_noise_std": 0.5}),
    Disturbance("observation_noise", "obs. noise (p, v 0.02; Θ, ω 0.005)",
                {"observation_noise_std": state_noise_std(0.02, 0.02, 0.005, 0.005)}),
    Disturbance("wind", "wind (0.5, -0.5, 0) + gust 0.5 @ 0.2 Hz",
                {"wind_acceleration": (0.5, -0.5, 0.0), "wind_gust_amplitude": (0.5,),
                 "wind_gust_frequency": (0.2,)}),
    Disturbance("delay_1", "delay 1 step", {"action_delay_steps": 1}),
    Disturbance("gain_error", "gain 1 ± 0.2", {"action_gain": 1.0, "action_gain_range": 0.2}),
)}
"""The matrix's disturbances (:mod:`uavjax.envs.disturbances`); observation noise is on the vehicle's
state only, the target (a known plan) is seen exactly."""

FIGURES: tuple[str, ...] = ("position_mae", "position_rmse", "velocity_mae", "velocity_rmse")


def register_disturbance(disturbance: Disturbance) -> Disturbance:
    """Add a column to :data:`DISTURBANCES` (docs/extending.md); a taken name is an error."""
    if disturbance.name in DISTURBANCES:
        raise ValueError(f"a disturbance named {disturbance.name!r} is already registered")
    EnvConfig().replace(**disturbance.overrides)  # an unknown or bad field fails now, naming it
    DISTURBANCES[disturbance.name] = disturbance
    return disturbance


def base_env(train_env: EnvConfig) -> EnvConfig:
    """The matrix's task: the training task from rest, undisturbed, the reference given per episode."""
    return train_env.evaluation_config().replace(trajectory="mixture", trajectory_params=())


def references(selection: Sequence[str] | None = None) -> list[tuple[str, str, dict]]:
    """``[(name, family, params)]``: ``family/default``, ``/validation`` and ``/test`` of every family."""
    from uavjax.envs.reference_distribution import evaluation_references

    refs = evaluation_references()
    if selection is None:
        return refs
    known = {r[0]: r for r in refs}
    unknown = [s for s in selection if s not in known]
    if unknown:
        raise ValueError(f"unknown reference(s) {unknown}; known: {list(known)}")
    return [known[s] for s in selection]


class _FixedReference:
    """``env`` whose ``reset(key)`` starts the reference ``params`` (keys split as ``env.reset``)."""

    def __init__(self, env, params):
        self.env, self.params, self.config = env, params, env.config

    def reset(self, key):
        import jax

        init_key, noise_key = jax.random.split(key)
        return self.env.reset_to(self.env.initial_state(init_key), self.params, noise_key)

    def step(self, state, action):
        return self.env.step(state, action)


def _episode_program(env_config: EnvConfig, make_policy: Callable, batched_params: bool,
                     wrap: Callable | None = None):
    """Jitted ``run(policy_params [S, ...] or None, ref_params [R], keys [E]) -> metrics [S?, R]``."""
    import jax
    import jax.numpy as jnp

    from uavjax import evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv

    env = UAVTrackingEnv(env_config)
    if wrap is not None:
        env = wrap(env)

    def per_reference(policy_params, ref_params, keys):
        _, m = evaluation.evaluate_episodes(_FixedReference(env, ref_params),
                                            lambda p: make_policy(p, ref_params), policy_params, keys)
        return jax.tree.map(lambda x: jnp.mean(x, axis=0), m)

    over_refs = jax.vmap(per_reference, (None, 0, None))
    return jax.jit(jax.vmap(over_refs, (0, None, None)) if batched_params else over_refs)


def _stack(trees):
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]), *trees)


def _summary(m) -> dict[str, np.ndarray]:
    """The figures kept per cell from a batched metrics tree."""
    return {f"{q}_{s}": np.asarray(m[q][s]["overall"], np.float64)
            for q in ("position", "velocity") for s in ("mae", "rmse")}


def cell(values) -> dict:
    """mean, sample std (0 for one seed) and the per-seed values of one figure."""
    values = np.atleast_1d(np.asarray(values, np.float64))
    return {"mean": float(np.mean(values)),
            "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0,
            "per_seed": [float(v) for v in values]}


def limit_figures(env: EnvConfig, family: str, params: dict) -> dict:
    """The noise-free optimal-control limit of one reference from rest (MAE: L1, RMSE: L2)."""
    metrics, _ = solve_limit(env.replace(trajectory=family, trajectory_params=tuple(params.items())))
    return {f"{q}_{s}": metrics[q][s]["overall"] for q in ("position", "velocity") for s in ("mae", "rmse")}


def evaluate_matrix(policies: dict[str, list[Path]], train_env: EnvConfig, *,
                    reference_names: Sequence[str] | None = None,
                    disturbance_names: Sequence[str] | None = None, noise_seeds: int = 5,
                    pd_modes: Sequence[str] = ("observation", "oracle"), limit: bool = True,
                    log: Callable[[str], None] = print) -> dict:
    """Every row × reference × disturbance: the ``matrix.json`` dict, ``cells[row][ref][dist][figure]``."""
    import jax

    from uavjax import control, evaluation
    from uavjax.envs.reference_distribution import mixture_params
    from uavjax.policy import load_policy

    refs = references(reference_names)
    dists = [DISTURBANCES[d] for d in (disturbance_names or list(DISTURBANCES))]
    env0 = base_env(train_env)
    ref_params = _stack([mixture_params(fam, p) for _, fam, p in refs])
    cells: dict[str, dict] = {}
    rows: dict[str, dict] = {}
    t_start = time.perf_counter()

    def put(row, dist, figs, index):
        for j, (name, _, _) in enumerate(refs):
            cells.setdefault(row, {}).setdefault(name, {})[dist.name] = {
                f: cell(figs[f][index(j)]) for f in FIGURES}

    loaded = {}
    for alg, dirs in policies.items():
        ps = [load_policy(d) for d in dirs]
        ps = [p if p.dt == env0.dt else p.at_dt(env0.dt) for p in ps]
        loaded[alg] = (ps, _stack([p.params for p in ps]))
        rows[alg] = {"kind": "algorithm", "label": label(alg), "seeds": [seed_number(d.parent) for d in dirs]}
    for mode in pd_modes:
        rows[f"pd_{mode}"] = {"kind": "reference", "label": label(f"pd_{mode}"),
                              "note": f"uavjax.control.pd_controller(mode='{mode}'), dt {env0.dt:g}"}

    for dist in dists:
        env = env0.replace(**dist.overrides)
        keys = evaluation.episode_keys(range(noise_seeds if dist.random else 1))
        for alg, (ps, params) in loaded.items():
            t = time.perf_counter()
            run = _episode_program(env, lambda p, r, tp=ps[0]: tp.functional(p), True, dist.wrap)
            put(alg, dist, _summary(jax.device_get(run(params, ref_params, keys))), lambda j: (slice(None), j))
            log(f"  {dist.name:<18} {label(alg):<12} {len(ps)} seed(s) × {len(refs)} reference(s) × "
                f"{len(keys)} episode(s): {time.perf_counter() - t:.1f} s")
        for mode in pd_modes:
            t = time.perf_counter()

            def make(_, r, mode=mode, env=env):
                return control.pd_controller(env, mode, reference_params=r if mode == "oracle" else None)
            program = _episode_program(env, make, False, dist.wrap)
            put(f"pd_{mode}", dist, _summary(jax.device_get(program(None, ref_params, keys))), lambda j: j)
            log(f"  {dist.name:<18} {label('pd_' + mode):<12} {len(refs)} reference(s): "
                f"{time.perf_counter() - t:.1f} s")
    if limit:
        t = time.perf_counter()
        rows["limit"] = {"kind": "limit", "label": label("limit"),
                         "note": "noise-free optimal-control limit for the reference (uavjax.limit; "
                                 "MAE: L1 optimum, RMSE: L2 optimum), from rest, without any "
                                 "disturbance: the same figure in every disturbance column"}
        for name, fam, p in refs:
            figs = limit_figures(env0, fam, p)
            cells.setdefault("limit", {})[name] = {d.name: {f: cell([figs[f]]) for f in FIGURES} for d in dists}
        log(f"  limit: {len(refs)} reference(s): {time.perf_counter() - t:.1f} s")
    return {"format_version": 1,
            "task": {"dt": env0.dt, "episode_steps": env0.episode_steps, "integrator": env0.integrator,
                     "initial_state": "rest", "noise_seeds": noise_seeds},
            "references": [{"name": n, "family": f, "params": p} for n, f, p in refs],
            "disturbances": [{"name": d.name, "label": d.label, "overrides": d.overrides,
                              "random": d.random, **({"wrapper": getattr(d.wrap, "__name__", str(d.wrap))}
                                                     if d.wrap else {})} for d in dists],
            "rows": rows, "cells": cells, "seconds": time.perf_counter() - t_start}


__all__ = ["DISTURBANCES", "Disturbance", "FIGURES", "base_env", "cell", "evaluate_matrix",
           "limit_figures", "references", "register_disturbance"]
