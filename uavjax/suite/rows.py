"""The rows of an evaluation on one :class:`~uavjax.suite.conditions.Condition`: every saved policy,
one program per algorithm (compiled unoptimised: it runs for milliseconds), the PDs and the limit.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from uavjax import algorithms
from uavjax.envs.uav_env import EnvConfig
from uavjax.io import atomic_write, json_digest, read_json, write_json
from uavjax.suite.conditions import Condition, limit_note
from uavjax.suite.runs import discover_policies, evaluation_inputs, same_inputs, seed_number

FORMAT_VERSION = 1
REFERENCE_ROWS: tuple[str, ...] = ("pd_observation", "pd_oracle", "limit")
REFERENCE_LABELS: dict[str, str] = {"pd_observation": "PD (obs.)", "pd_oracle": "PD (oracle)",
                                    "limit": "Limit (noise-free)"}
QUANTITIES: tuple[str, ...] = ("position", "velocity", "speed_relative_to_stationary_target")
STATS: tuple[str, ...] = ("mae", "rmse")
AXES: tuple[str, ...] = ("x", "y", "z", "overall")
EVAL_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}


def label(row: str) -> str:
    """The column heading of a row: a registered algorithm's label or a reference row's."""
    return REFERENCE_LABELS[row] if row in REFERENCE_LABELS else algorithms.label(row)


def _compiled(fn, *args):
    import jax

    return jax.jit(fn).lower(*args).compile(EVAL_COMPILER_OPTIONS)


def leaves_mean(trees: list[dict]) -> dict:
    return _combine(trees, lambda v: float(np.mean(v)))


def leaves_std(trees: list[dict]) -> dict:
    """Sample standard deviation (ddof 1; 0 for one tree) of every leaf."""
    return _combine(trees, lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)


def _combine(trees: list[dict], fn: Callable) -> dict:
    first = trees[0]
    if isinstance(first, dict):
        return {k: _combine([t[k] for t in trees], fn) for k in first}
    return fn(np.asarray(trees, np.float64))


def metrics_tree(m: dict, index) -> dict:
    """Python floats of one entry of a batched metrics tree (``index`` into every leaf)."""
    return {k: metrics_tree(v, index) if isinstance(v, dict) else float(np.asarray(v)[index])
            for k, v in m.items()}


def median_seed_index(per_seed: list[dict]) -> int:
    """The seed plotted in the figures: the (lower) median of the overall position MAE."""
    values = [m["position"]["mae"]["overall"] for m in per_seed]
    order = np.argsort(values, kind="stable")
    return int(order[(len(values) - 1) // 2])


def _episode_arrays(ep) -> dict[str, np.ndarray]:
    return {"position": np.asarray(ep.position), "velocity": np.asarray(ep.velocity),
            "target_position": np.asarray(ep.target_position),
            "target_velocity": np.asarray(ep.target_velocity)}


def evaluate_policies(policies: Sequence, condition: Condition):
    """Policies of one network on ``condition`` in one program: per-seed metrics, first episodes' arrays."""
    import jax
    import jax.numpy as jnp

    from uavjax import evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv

    params = jax.tree.map(lambda *xs: jnp.stack(xs), *[p.params for p in policies])
    env = UAVTrackingEnv(condition.env)
    keys = evaluation.episode_keys(condition.noise_seeds)
    template = policies[0]
    if condition.tell_policy_dt and condition.env.dt != template.dt:
        template = template.at_dt(condition.env.dt)  # the policy is told its new sample time

    def run(params, keys):
        return jax.vmap(lambda p: evaluation.evaluate_episodes(env, template.functional, p, keys))(params)

    episodes, metrics = _compiled(run, params, keys)(params, keys)
    metrics = jax.device_get(metrics)
    per_seed = [leaves_mean([metrics_tree(metrics, (i, j)) for j in range(len(condition.noise_seeds))])
                for i in range(len(policies))]
    arrays = {k: v[:, 0] for k, v in _episode_arrays(jax.device_get(episodes)).items()}
    return per_seed, arrays


def evaluate_algorithm(policy_dirs: Sequence[Path], condition: Condition):
    """:func:`evaluate_policies` of the saved policies ``policy_dirs``."""
    from uavjax.policy import load_policy

    return evaluate_policies([load_policy(p) for p in policy_dirs], condition)


def evaluate_controller(condition: Condition, init, apply):
    """``(init, apply)`` on ``condition``: metrics averaged over noise episodes, first episode's arrays."""
    import jax

    from uavjax import evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv

    env = UAVTrackingEnv(condition.env)
    keys = evaluation.episode_keys(condition.noise_seeds)

    def run(keys):
        return evaluation.evaluate_episodes(env, lambda _: (init, apply), None, keys)

    episodes, metrics = jax.device_get(_compiled(run, keys)(keys))
    per_noise = [metrics_tree(metrics, j) for j in range(len(condition.noise_seeds))]
    return leaves_mean(per_noise), {k: v[0] for k, v in _episode_arrays(episodes).items()}


def evaluate_pd(condition: Condition, mode: str):
    """The PD controller (``mode``, built for the condition's ``dt``) on ``condition``."""
    from uavjax import control

    return evaluate_controller(condition, *control.pd_controller(condition.env, mode=mode))


_LIMITS: dict[EnvConfig, tuple] = {}


def evaluate_limit(condition: Condition):
    """The limit of the condition's disturbance-free task (MAE: L1 optimum, RMSE: L2; L1 arrays)."""
    return solve_limit(condition.env.without_disturbances())


def solve_limit(env: EnvConfig):
    """``(metrics, arrays)`` of the optimal-control limit of ``env`` (memoised per task)."""
    if env not in _LIMITS:
        from uavjax.limit import optimal_control_limit

        l1 = optimal_control_limit(env, objective="l1")
        l2 = optimal_control_limit(env, objective="l2")
        metrics = {q: {"mae": l1.metrics[q]["mae"], "rmse": l2.metrics[q]["rmse"]} for q in QUANTITIES}
        arrays = {"position": l1.position, "velocity": l1.velocity,
                  "target_position": l1.target_position, "target_velocity": l1.target_velocity}
        _LIMITS[env] = metrics, {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    return _LIMITS[env]


def evaluate_condition(run_dir: str | Path, condition: Condition, selection: Sequence[str] | None = None,
                       *, force: bool = False, log: Callable[[str], None] = print) -> tuple[dict, Path]:
    """Evaluate ``run_dir``'s policies and the reference rows on ``condition`` (reused unless changed)."""
    run_dir = Path(run_dir)
    policies = discover_policies(run_dir, selection)
    out = run_dir / "eval" / condition.name
    inputs = evaluation_inputs(condition, policies)
    metrics_path, episodes_path = out / "metrics.json", out / "episodes.npz"
    old = None if force or not episodes_path.exists() else read_json(metrics_path)
    if isinstance(old, dict) and same_inputs(old.get("inputs"), inputs):
        log(f"  {condition.name}: evaluated already (same policies and condition), reusing {metrics_path}")
        return old, out
    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    episodes: dict[str, np.ndarray] = {}
    for alg, dirs in policies.items():
        t = time.perf_counter()
        per_seed, arrays = evaluate_algorithm(dirs, condition)
        plotted = median_seed_index(per_seed)
        rows[alg] = {"kind": "algorithm", "label": label(alg),
                     "seeds": [seed_number(p.parent) for p in dirs], "per_seed": per_seed,
                     "mean": leaves_mean(per_seed), "std": leaves_std(per_seed),
                     "plotted_seed": seed_number(dirs[plotted].parent)}
        for k, v in arrays.items():
            episodes[f"{alg}__{k}"] = v[plotted]
        mae = rows[alg]["mean"]["position"]["mae"]["overall"], rows[alg]["std"]["position"]["mae"]["overall"]
        log(f"  {condition.name}: {label(alg):<12} {len(dirs)} seed(s), position MAE {mae[0]:.4f} ± "
            f"{mae[1]:.4f}  ({time.perf_counter() - t:.1f} s)")
    for mode, row in (("observation", "pd_observation"), ("oracle", "pd_oracle")):
        m, arrays = evaluate_pd(condition, mode)
        rows[row] = {"kind": "reference", "label": label(row), "mean": m,
                     "note": f"uavjax.control.pd_controller(mode='{mode}') built for dt {condition.env.dt:g}"}
        for k, v in arrays.items():
            episodes[f"{row}__{k}"] = v
    m, arrays = evaluate_limit(condition)
    rows["limit"] = {"kind": "limit", "label": label("limit"), "mean": m, "note": limit_note(condition.env)}
    for k, v in arrays.items():
        episodes[f"limit__{k}"] = v
    result = {"format_version": FORMAT_VERSION, "inputs_digest": json_digest(inputs), "inputs": inputs,
              "condition": condition.to_dict(), "rows": rows, "seconds": time.perf_counter() - t0}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(episodes_path, lambda f: np.savez(f, **episodes))
    write_json(metrics_path, result)
    return result, out


def load_episodes(out: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """``{row: {"position"|"velocity"|"target_position"|"target_velocity": [N, 3]}}`` of ``out``."""
    with np.load(Path(out) / "episodes.npz") as f:
        flat = {k: f[k] for k in f.files}
    rows: dict[str, dict[str, np.ndarray]] = {}
    for k, v in flat.items():
        row, _, field = k.partition("__")
        rows.setdefault(row, {})[field] = v
    return rows


__all__ = ["AXES", "QUANTITIES", "REFERENCE_LABELS", "REFERENCE_ROWS", "STATS", "evaluate_algorithm",
           "evaluate_condition", "evaluate_controller", "evaluate_limit", "evaluate_pd", "evaluate_policies", "label",
           "leaves_mean", "leaves_std", "load_episodes", "median_seed_index", "metrics_tree",
           "solve_limit"]
