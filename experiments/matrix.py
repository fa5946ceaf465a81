"""The evaluation matrix: policies × references × disturbances, as Markdown and CSV.

``python -m experiments.matrix --run DIR`` (also ``python -m experiments.evaluate --matrix --run DIR``)

* **Policies**: every saved policy of the run directory, ``DIR/<algorithm>/seed_<i>/policy`` (figures are
  the mean ± sample standard deviation over an algorithm's seeds), beside the observation-only PD
  controller and the oracle PD (:func:`uavjax.control.pd_controller`) and the optimal-control limit
  (:func:`uavjax.limit.optimal_control_limit`: L1 optimum for MAE, L2 optimum for RMSE). The limit is
  the **noise-free limit for the reference**, from rest, without any disturbance: the same figure in
  every disturbance column.
* **References**: every family of :data:`uavjax.envs.reference_distribution.MIXTURE_MEMBERS` with its
  default parameters and with the held-out ``validation`` and ``test`` parameters of
  :data:`~uavjax.envs.reference_distribution.EVALUATION_REFERENCES` (``--references`` picks some, e.g.
  ``spiral/default helix/test``).
* **Disturbances** (:data:`DISTURBANCES`; ``--disturbances`` picks some): none, the paper's action
  noise σ 0.5, observation noise, wind (constant + a gust), a one-step actuator delay, an actuator gain
  error drawn per episode. Random ones are averaged over ``--noise-seeds`` episodes (keys
  ``PRNGKey(0) … PRNGKey(n-1)``, as ``experiments.evaluate``); deterministic ones run one episode.

Every episode starts at rest, at the run's training ``dt``, episode length and integrator. The
references run through the ``mixture`` family, so one compiled program per (policy network,
disturbance) evaluates every reference, seed and noise episode at once.

Outputs (``--out``, default ``DIR/eval/matrix/``): ``matrix.md`` (position MAE and RMSE tables),
``matrix.csv`` (one line per row × reference × disturbance: mean, std and seed count of the overall
position MAE/RMSE and velocity-error MAE/RMSE, and the per-seed position MAEs), ``matrix.json``.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from experiments.evaluate import (ALGORITHM_ORDER, LABELS, _seed_number,  # noqa: F401
                                  _solve_limit, discover_policies, training_env)
from uavjax.envs.disturbances import state_noise_std
from uavjax.envs.uav_env import EnvConfig
from uavjax.io import atomic_write, write_json



@dataclasses.dataclass(frozen=True)
class Disturbance:
    name: str
    label: str
    overrides: dict

    @property
    def random(self) -> bool:
        """Whether episodes differ by their key (then several noise episodes are averaged)."""
        o = self.overrides
        return bool(o.get("action_noise_std") or o.get("observation_noise_std")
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
"""The matrix's disturbances (units: m/s², m, m/s, rad, rad/s, Hz; see :mod:`uavjax.envs.disturbances`).
Observation noise is sensor noise on the vehicle's state (position and velocity std 0.02, attitude
and angular velocity 0.005); the target, a known plan, is seen exactly."""


def base_env(train_env: EnvConfig) -> EnvConfig:
    """The matrix's task: the training task's ``dt``, length and integrator, from rest, no
    disturbance, the reference given per episode through the ``mixture`` family."""
    return train_env.evaluation_config().replace(trajectory="mixture", trajectory_params=())


def references(selection: Sequence[str] | None = None) -> list[tuple[str, str, dict]]:
    """``[(name, family, params)]``: ``family/default``, ``family/validation`` and ``family/test`` for
    every family (:func:`~uavjax.envs.reference_distribution.evaluation_references`)."""
    from uavjax.envs.reference_distribution import evaluation_references

    refs = evaluation_references()
    if selection is None:
        return refs
    known = {r[0]: r for r in refs}
    unknown = [s for s in selection if s not in known]
    if unknown:
        raise ValueError(f"unknown reference(s) {unknown}; known: {list(known)}")
    return [known[s] for s in selection]


# -- evaluation -----------------------------------------------------------------------------------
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


def _episode_program(env_config: EnvConfig, make_policy: Callable, batched_params: bool):
    """``run(policy_params [S, ...] or None, ref_params [R], keys [E]) -> metrics [S?, R]`` (mean over
    the noise episodes), jitted; ``make_policy(policy_params, ref_params) -> (init, apply)``."""
    import jax
    import jax.numpy as jnp

    from uavjax import evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv

    env = UAVTrackingEnv(env_config)

    def one(policy_params, ref_params, key):
        init, apply = make_policy(policy_params, ref_params)
        episode = evaluation.rollout(_FixedReference(env, ref_params), init, apply, key)
        return evaluation.episode_metrics(episode)

    def per_reference(policy_params, ref_params, keys):
        m = jax.vmap(one, (None, None, 0))(policy_params, ref_params, keys)
        return jax.tree.map(lambda x: jnp.mean(x, axis=0), m)

    over_refs = jax.vmap(per_reference, (None, 0, None))
    return jax.jit(jax.vmap(over_refs, (0, None, None)) if batched_params else over_refs)


def _stack(trees):
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]), *trees)


def _summary(m) -> dict[str, np.ndarray]:
    """The figures kept per cell from a batched metrics tree."""
    return {"position_mae": np.asarray(m["position"]["mae"]["overall"], np.float64),
            "position_rmse": np.asarray(m["position"]["rmse"]["overall"], np.float64),
            "velocity_mae": np.asarray(m["velocity"]["mae"]["overall"], np.float64),
            "velocity_rmse": np.asarray(m["velocity"]["rmse"]["overall"], np.float64)}


FIGURES: tuple[str, ...] = ("position_mae", "position_rmse", "velocity_mae", "velocity_rmse")


def _cell(values: np.ndarray) -> dict:
    """mean, sample std (0 for one seed) and the per-seed values of one figure."""
    values = np.atleast_1d(values)
    return {"mean": float(np.mean(values)),
            "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0,
            "per_seed": [float(v) for v in values]}


def limit_figures(env: EnvConfig, family: str, params: dict) -> dict:
    """The noise-free optimal-control limit of one reference from rest (MAE: L1, RMSE: L2)."""
    metrics, _ = _solve_limit(env.replace(trajectory=family, trajectory_params=tuple(params.items())))
    return {f"{q}_{s}": metrics[q][s]["overall"] for q in ("position", "velocity") for s in ("mae", "rmse")}


def evaluate_matrix(policies: dict[str, list[Path]], train_env: EnvConfig, *,
                    reference_names: Sequence[str] | None = None,
                    disturbance_names: Sequence[str] | None = None, noise_seeds: int = 5,
                    pd_modes: Sequence[str] = ("observation", "oracle"), limit: bool = True,
                    log: Callable[[str], None] = print) -> dict:
    """Every row × reference × disturbance (see the module docstring). Returns the ``matrix.json``
    dict: ``cells[row][reference][disturbance][figure] = {"mean", "std", "per_seed"}``."""
    import jax

    from uavjax import control
    from uavjax.envs.reference_distribution import mixture_params
    from uavjax.policy import load_policy

    refs = references(reference_names)
    dists = [DISTURBANCES[d] for d in (disturbance_names or list(DISTURBANCES))]
    env0 = base_env(train_env)
    ref_params = _stack([mixture_params(fam, p) for _, fam, p in refs])
    cells: dict[str, dict] = {}
    rows: dict[str, dict] = {}
    t_start = time.perf_counter()

    loaded = {}
    for alg, dirs in policies.items():
        ps = [load_policy(d) for d in dirs]
        ps = [p if p.dt == env0.dt else p.at_dt(env0.dt) for p in ps]
        loaded[alg] = (ps, _stack([p.params for p in ps]) if len(ps) else None)
        rows[alg] = {"kind": "algorithm", "label": LABELS[alg],
                     "seeds": [_seed_number(d.parent) for d in dirs]}
    for mode in pd_modes:
        rows[f"pd_{mode}"] = {"kind": "reference", "label": LABELS[f"pd_{mode}"],
                              "note": f"uavjax.control.pd_controller(mode='{mode}'), dt {env0.dt:g}"}

    for dist in dists:
        env = env0.replace(**dist.overrides)
        keys = jax.vmap(jax.random.PRNGKey)(np.arange(noise_seeds if dist.random else 1))
        for alg, (ps, params) in loaded.items():
            t = time.perf_counter()
            template = ps[0]
            run = _episode_program(env, lambda p, r, tp=template: tp.functional(p), True)
            figs = _summary(jax.device_get(run(params, ref_params, keys)))      # [S, R]
            for j, (name, _, _) in enumerate(refs):
                cells.setdefault(alg, {}).setdefault(name, {})[dist.name] = {
                    f: _cell(figs[f][:, j]) for f in FIGURES}
            log(f"  {dist.name:<18} {LABELS[alg]:<12} {len(ps)} seed(s) × {len(refs)} reference(s) × "
                f"{len(keys)} episode(s): {time.perf_counter() - t:.1f} s")
        for mode in pd_modes:
            t = time.perf_counter()

            def make(_, r, mode=mode, env=env):
                return control.pd_controller(env, mode, reference_params=r if mode == "oracle" else None)
            figs = _summary(jax.device_get(_episode_program(env, make, False)(None, ref_params, keys)))
            for j, (name, _, _) in enumerate(refs):
                cells.setdefault(f"pd_{mode}", {}).setdefault(name, {})[dist.name] = {
                    f: _cell(figs[f][j]) for f in FIGURES}
            log(f"  {dist.name:<18} {LABELS['pd_' + mode]:<12} {len(refs)} reference(s): "
                f"{time.perf_counter() - t:.1f} s")
    if limit:
        t = time.perf_counter()
        rows["limit"] = {"kind": "limit", "label": LABELS["limit"],
                         "note": "noise-free optimal-control limit for the reference (uavjax.limit; "
                                 "MAE: L1 optimum, RMSE: L2 optimum), from rest, without any "
                                 "disturbance: the same figure in every disturbance column"}
        for name, fam, p in refs:
            figs = limit_figures(env0, fam, p)
            cells.setdefault("limit", {})[name] = {
                d.name: {f: _cell(np.array([figs[f]])) for f in FIGURES} for d in dists}
        log(f"  limit: {len(refs)} reference(s): {time.perf_counter() - t:.1f} s")
    return {"format_version": 1,
            "task": {"dt": env0.dt, "episode_steps": env0.episode_steps, "integrator": env0.integrator,
                     "initial_state": "rest", "noise_seeds": noise_seeds},
            "references": [{"name": n, "family": f, "params": p} for n, f, p in refs],
            "disturbances": [{"name": d.name, "label": d.label, "overrides": d.overrides,
                              "random": d.random} for d in dists],
            "rows": rows, "cells": cells, "seconds": time.perf_counter() - t_start}


# -- tables ---------------------------------------------------------------------------------------
def _fmt(cell: dict, n: int) -> str:
    if cell is None or not math.isfinite(cell["mean"]):
        return "—"
    return f"{cell['mean']:.4f} ± {cell['std']:.4f}" if n > 1 else f"{cell['mean']:.4f}"


def markdown(result: dict, figures: Sequence[str] = ("position_mae", "position_rmse")) -> str:
    """One table per figure: rows (reference, controller), columns the disturbances."""
    titles = {"position_mae": "Position MAE (overall, m)", "position_rmse": "Position RMSE (overall, m)",
              "velocity_mae": "Velocity-error MAE (overall, m/s)",
              "velocity_rmse": "Velocity-error RMSE (overall, m/s)"}
    dists = result["disturbances"]
    task = result["task"]
    parts = [f"Evaluation matrix: dt {task['dt']:g}, {task['episode_steps']} steps, {task['integrator']} "
             f"Euler, from rest; mean ± sample std over seeds (random disturbances: each seed "
             f"averaged over {task['noise_seeds']} noise episodes). Limit: the noise-free "
             "optimal-control limit for the reference (no disturbance), repeated in every column."]
    for fig in figures:
        parts += ["", f"### {titles[fig]}", "",
                  "| reference | controller | " + " | ".join(d["label"] for d in dists) + " |",
                  "|---|---|" + "---:|" * len(dists)]
        for ref in result["references"]:
            for row, info in result["rows"].items():
                n = len(info.get("seeds", [0]))
                cells = result["cells"][row][ref["name"]]
                parts.append(f"| {ref['name']} | {info['label']} | "
                             + " | ".join(_fmt(cells[d["name"]][fig], n) for d in dists) + " |")
    return "\n".join(parts) + "\n"


def csv_text(result: dict) -> str:
    out = io.StringIO()
    w = csv.writer(out)
    header = ["row", "label", "reference", "family", "disturbance", "n_seeds"]
    for f in FIGURES:
        header += [f"{f}_mean", f"{f}_std"]
    w.writerow(header + ["position_mae_per_seed"])
    families = {r["name"]: r["family"] for r in result["references"]}
    for row, info in result["rows"].items():
        for ref in result["references"]:
            for d in result["disturbances"]:
                cell = result["cells"][row][ref["name"]][d["name"]]
                line = [row, info["label"], ref["name"], families[ref["name"]], d["name"],
                        len(cell["position_mae"]["per_seed"])]
                for f in FIGURES:
                    line += [repr(cell[f]["mean"]), repr(cell[f]["std"])]
                w.writerow(line + [" ".join(repr(v) for v in cell["position_mae"]["per_seed"])])
    return out.getvalue()




def write_outputs(result: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "matrix.md", markdown(result))
    atomic_write(out / "matrix.csv", csv_text(result))
    write_json(out / "matrix.json", result)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.matrix",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True,
                        help="run directory with <algorithm>/seed_<i>/policy/ (a sweep or a training)")
    parser.add_argument("--references", nargs="+", default=None,
                        help="e.g. spiral/default helix/test (default: every family, default, "
                             "validation and test)")
    parser.add_argument("--disturbances", nargs="+", default=None, choices=list(DISTURBANCES),
                        help="default: all")
    parser.add_argument("--algorithms", nargs="+", default=None, choices=list(ALGORITHM_ORDER))
    parser.add_argument("--noise-seeds", type=int, default=5,
                        help="noise episodes per seed for the random disturbances")
    parser.add_argument("--out", type=Path, default=None, help="default DIR/eval/matrix")
    parser.add_argument("--pd-modes", nargs="*", default=["observation", "oracle"],
                        choices=["observation", "oracle"], help="PD rows (default both)")
    parser.add_argument("--no-limit", action="store_true", help="leave out the limit row")
    args = parser.parse_args(argv)
    if not args.run.is_dir():
        print(f"error: --run {args.run}: no such directory", file=sys.stderr)
        return 2
    if args.noise_seeds < 1:
        print("error: --noise-seeds must be >= 1", file=sys.stderr)
        return 2
    policies = discover_policies(args.run, args.algorithms)
    if not policies:
        print(f"error: no trained policies under {args.run} (expected <algorithm>/seed_<i>/policy/)",
              file=sys.stderr)
        return 2
    try:
        references(args.references)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    log(f"[matrix] {sum(len(v) for v in policies.values())} policies under {args.run}")
    result = evaluate_matrix(policies, training_env(args.run, policies), reference_names=args.references,
                             disturbance_names=args.disturbances, noise_seeds=args.noise_seeds,
                             pd_modes=args.pd_modes, limit=not args.no_limit, log=log)
    out = args.out or args.run / "eval" / "matrix"
    write_outputs(result, out)
    print(markdown(result))
    log(f"[matrix] {result['seconds']:.1f} s; written to {out}/matrix.md, matrix.csv, matrix.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
