"""Evaluate every policy of a run directory on any condition and print the paper-style tables.

``python -m experiments.evaluate --run DIR --trajectory spiral --dt 0.05 --action-noise-std 0.5``

Every :class:`~uavjax.envs.uav_env.EnvConfig` field is a flag; a field that is not given keeps the
value of the task the policies were trained on (the run's ``config.json``, or the first policy's
stored training config), except that the start is always at rest (the paper's protocol) and
``--episode-steps`` defaults to the number of steps that keeps the training episode's duration (20 s
at dt 0.1: 400 steps at dt 0.05). With action noise the figures are averaged over ``--noise-seeds``
episodes (noise keys ``PRNGKey(0) … PRNGKey(n-1)``); without noise one deterministic episode is run.

Rows (SPEC §4–5): every trained algorithm found under ``DIR/<algorithm>/seed_<i>/policy`` (mean ± sample
standard deviation over its seeds), the observation-only PD controller and the oracle PD
(:func:`uavjax.control.pd_controller`, built for the condition's ``dt``), and the optimal-control limit
(:func:`uavjax.limit.optimal_control_limit`: L1 for MAE figures, L2 for RMSE figures; it is the
noise-free limit under action noise: no controller can undo noise it has not seen yet).

Outputs go to ``DIR/eval/<condition-name>/``: ``metrics.json`` (every figure), ``episodes.npz``
(the trajectories plotted), ``tables.md`` and four PNG figures (3-D track, per-axis tracks, position
errors, velocity errors). An evaluation whose inputs (condition, policies) have not changed is not
recomputed (``--force`` recomputes it).
"""
from __future__ import annotations

import os

if __name__ == "__main__" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    # Before jax starts its backend. Level 1 compiles 2-3x faster than XLA's default on this CPU and
    # gave bit-identical results at the same speed (README "Reproducing the paper").
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=1").strip()

import dataclasses
import json
import math
import re
import sys
import time
import typing
from pathlib import Path
from typing import Annotated, Any, Callable, Optional, Sequence

import numpy as np
import tyro

from uavjax.envs.uav_env import INITIAL_STATES, EnvConfig
from uavjax.io import atomic_write, file_digest, json_digest, write_json
from uavjax.validation import is_number
from experiments.cli import one_line, parse_trajectory_params

ALGORITHM_ORDER: tuple[str, ...] = ("td3_lstm_bc", "td3_bc", "td3_lstm", "td3", "ddpg")
"""The paper's column order (Tables 2–7)."""
LABELS: dict[str, str] = {"td3_lstm_bc": "TD3-LSTM-BC", "td3_bc": "TD3-BC", "td3_lstm": "TD3-LSTM",
                          "td3": "TD3", "ddpg": "DDPG", "pd_observation": "PD (obs.)",
                          "pd_oracle": "PD (oracle)", "limit": "Limit (noise-free)"}
REFERENCE_ROWS: tuple[str, ...] = ("pd_observation", "pd_oracle", "limit")
QUANTITIES: tuple[str, ...] = ("position", "velocity", "speed_relative_to_stationary_target")
STATS: tuple[str, ...] = ("mae", "rmse")
AXES: tuple[str, ...] = ("x", "y", "z", "overall")
FORMAT_VERSION = 1
EVAL_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
"""The evaluation programs run for milliseconds: compile them without XLA's optimisation passes
(measured: half the compile time; figures equal to ~1e-8)."""


def _compiled(fn, *args):
    import jax

    return jax.jit(fn).lower(*args).compile(EVAL_COMPILER_OPTIONS)


def fmt(value: float | None) -> str:
    """The one rounding rule of every table: 4 decimals (the paper's), Python's ``format``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.4f}"


# -- conditions -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Condition:
    """One evaluation task: the env (always from rest), the noise keys and what the paper calls it.

    ``paper_key`` is ``"no_disturbance"``/``"disturbance"`` when the condition is one of the paper's
    tables (spiral with its parameters, dt 0.1, 200 steps, σ 0 or 0.5), else ``None``.
    """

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
    """A stored condition dict as the current code writes it (``ValueError``/``TypeError`` if it no
    longer fits EnvConfig)."""
    return {**d, "env": EnvConfig.from_dict(d["env"]).to_dict()}


def paper_key(env: EnvConfig) -> str | None:
    """The paper's name of ``env``'s condition, if its tables have one (fields that do not change the
    tracking task from rest — the reward scale, the integrator, the random-start ranges — aside)."""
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
    """A directory name for ``env``: trajectory and dt always, then every other field that differs
    from ``base`` (the training task at rest without noise), except a duration-keeping step count."""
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


def paper_conditions(train_env: EnvConfig, noise_std: float = 0.5, noise_seeds: int = 5,
                     generalisation_dt: float = 0.05) -> list[Condition]:
    """SPEC §5 Experiments 2–4 on the training task ``train_env`` (from rest)."""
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


# -- the run directory ----------------------------------------------------------------------------
def _seed_number(path: Path) -> int:
    m = re.fullmatch(r"seed_(\d+)", path.name)
    return int(m.group(1)) if m else -1


def discover_policies(run_dir: Path, algorithms: Sequence[str] | None = None) -> dict[str, list[Path]]:
    """``{algorithm: [policy dir of each seed, by seed]}`` for the algorithms with saved policies,
    in the paper's order."""
    out = {}
    for alg in ALGORITHM_ORDER:
        if algorithms is not None and alg not in algorithms:
            continue
        dirs = sorted((p.parent for p in (Path(run_dir) / alg).glob("seed_*/policy/policy.json")),
                      key=lambda p: _seed_number(p.parent))
        if dirs:
            out[alg] = dirs
    return out


def training_env(run_dir: Path, policies: dict[str, list[Path]]) -> EnvConfig:
    """The task the run trained on: ``config.json`` of a sweep, else the first policy's config."""
    cfg = Path(run_dir) / "config.json"
    if cfg.exists():
        d = json.loads(cfg.read_text())
        if "train_env" in d:
            return EnvConfig.from_dict(d["train_env"])
    for dirs in policies.values():
        meta = json.loads((dirs[0] / "policy.json").read_text())
        return EnvConfig.from_dict(meta["train_config"]["env"])
    return EnvConfig()


def evaluation_inputs(condition: Condition, policies: dict[str, list[Path]]) -> dict:
    """What an evaluation depends on: the condition and the exact policy files."""
    return {"format": FORMAT_VERSION, "condition": condition.to_dict(),
            "policies": {alg: [[str(p.parent.name), file_digest(p / "policy.json")] for p in dirs]
                         for alg, dirs in policies.items()}}


def same_inputs(old: dict | None, current: dict) -> bool:
    """``old`` (read back from a file) describes the same evaluation as ``current``."""
    if not isinstance(old, dict):
        return False
    try:
        old = {**old, "condition": normal_condition(old["condition"])}
    except (KeyError, TypeError, ValueError):
        return False
    return json.loads(json.dumps(old)) == json.loads(json.dumps(current))


# -- statistics -----------------------------------------------------------------------------------
def _leaves_mean(trees: list[dict]) -> dict:
    return _combine(trees, lambda v: float(np.mean(v)))


def _leaves_std(trees: list[dict]) -> dict:
    return _combine(trees, lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)


def _combine(trees: list[dict], fn: Callable) -> dict:
    first = trees[0]
    if isinstance(first, dict):
        return {k: _combine([t[k] for t in trees], fn) for k in first}
    return fn(np.asarray(trees, np.float64))


def _metrics_tree(m: dict, index) -> dict:
    """Python floats of one entry of a batched metrics tree (``index`` into every leaf)."""
    out = {}
    for k, v in m.items():
        out[k] = _metrics_tree(v, index) if isinstance(v, dict) else float(np.asarray(v)[index])
    return out


# -- evaluation -----------------------------------------------------------------------------------
def _episode_arrays(ep) -> dict[str, np.ndarray]:
    return {"position": np.asarray(ep.position), "velocity": np.asarray(ep.velocity),
            "target_position": np.asarray(ep.target_position),
            "target_velocity": np.asarray(ep.target_velocity)}


def evaluate_algorithm(policy_dirs: Sequence[Path], condition: Condition):
    """All seeds of one algorithm on ``condition`` in one compiled program.

    Returns ``(per_seed, episodes)``: per seed the metrics averaged over the noise episodes, and the
    arrays of the first noise episode of every seed ``[S, N, 3]``.
    """
    import jax
    import jax.numpy as jnp

    from uavjax import evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv
    from uavjax.policy import load_policy

    policies = [load_policy(p) for p in policy_dirs]
    params = jax.tree.map(lambda *xs: jnp.stack(xs), *[p.params for p in policies])
    env = UAVTrackingEnv(condition.env)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in condition.noise_seeds])
    template = policies[0]
    if condition.tell_policy_dt and condition.env.dt != template.dt:
        template = template.at_dt(condition.env.dt)  # the policy is told its new sample time

    def one(p, key):
        init, apply = template.functional(p)
        episode = evaluation.rollout(env, init, apply, key)
        return episode, evaluation.episode_metrics(episode)

    episodes, metrics = _compiled(jax.vmap(jax.vmap(one, (None, 0)), (0, None)), params, keys)(params, keys)
    metrics = jax.device_get(metrics)
    per_seed = []
    for i in range(len(policies)):
        per_noise = [_metrics_tree(metrics, (i, j)) for j in range(len(condition.noise_seeds))]
        per_seed.append(_leaves_mean(per_noise))
    arrays = {k: v[:, 0] for k, v in _episode_arrays(jax.device_get(episodes)).items()}
    return per_seed, arrays


def evaluate_pd(condition: Condition, mode: str):
    """The PD controller (``mode``) on ``condition``: metrics averaged over the noise episodes and the
    arrays of the first episode ``[N, 3]``."""
    import jax
    import jax.numpy as jnp

    from uavjax import control, evaluation
    from uavjax.envs.uav_env import UAVTrackingEnv

    env = UAVTrackingEnv(condition.env)
    init, apply = control.pd_controller(condition.env, mode=mode)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in condition.noise_seeds])

    def one(key):
        episode = evaluation.rollout(env, init, apply, key)
        return episode, evaluation.episode_metrics(episode)

    episodes, metrics = jax.device_get(_compiled(jax.vmap(one), keys)(keys))
    per_noise = [_metrics_tree(metrics, j) for j in range(len(condition.noise_seeds))]
    return _leaves_mean(per_noise), {k: v[0] for k, v in _episode_arrays(episodes).items()}


_LIMITS: dict[EnvConfig, tuple] = {}


def evaluate_limit(condition: Condition):
    """The optimal-control limit of the condition's disturbance-free task: the position MAE of the L1
    optimum and the RMSE of the L2 optimum; arrays of the L1 optimum (memoised per task)."""
    env = condition.env.without_disturbances()
    if env not in _LIMITS:
        _LIMITS[env] = _solve_limit(env)
    return _LIMITS[env]


def _solve_limit(env: EnvConfig):
    from uavjax.limit import optimal_control_limit

    l1 = optimal_control_limit(env, objective="l1")
    l2 = optimal_control_limit(env, objective="l2")
    metrics = {q: {"mae": l1.metrics[q]["mae"], "rmse": l2.metrics[q]["rmse"]} for q in QUANTITIES}
    arrays = {"position": l1.position, "velocity": l1.velocity,
              "target_position": l1.target_position, "target_velocity": l1.target_velocity}
    return metrics, {k: np.asarray(v, np.float32) for k, v in arrays.items()}


def median_seed_index(per_seed: list[dict]) -> int:
    """The seed plotted in the figures: the (lower) median of the overall position MAE."""
    values = [m["position"]["mae"]["overall"] for m in per_seed]
    order = np.argsort(values, kind="stable")
    return int(order[(len(values) - 1) // 2])


def evaluate_condition(run_dir: Path, condition: Condition, algorithms: Sequence[str] | None = None,
                       *, force: bool = False, log: Callable[[str], None] = print) -> tuple[dict, Path]:
    """Evaluate every policy of ``run_dir`` and the reference rows on ``condition``; write (or reuse)
    ``run_dir/eval/<condition.name>/metrics.json`` and ``episodes.npz``. Returns the metrics dict and
    that directory."""
    policies = discover_policies(run_dir, algorithms)
    out = run_dir / "eval" / condition.name
    inputs = evaluation_inputs(condition, policies)
    digest = json_digest(inputs)
    metrics_path, episodes_path = out / "metrics.json", out / "episodes.npz"
    if not force and metrics_path.exists() and episodes_path.exists():
        try:
            old = json.loads(metrics_path.read_text())
            if same_inputs(old.get("inputs"), inputs):
                log(f"  {condition.name}: evaluated already (same policies and condition), reusing "
                    f"{metrics_path}")
                return old, out
        except (OSError, json.JSONDecodeError):
            pass
    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    episodes: dict[str, np.ndarray] = {}
    for alg, dirs in policies.items():
        t = time.perf_counter()
        per_seed, arrays = evaluate_algorithm(dirs, condition)
        plotted = median_seed_index(per_seed)
        rows[alg] = {"kind": "algorithm", "label": LABELS[alg],
                     "seeds": [_seed_number(p.parent) for p in dirs], "per_seed": per_seed,
                     "mean": _leaves_mean(per_seed), "std": _leaves_std(per_seed),
                     "plotted_seed": _seed_number(dirs[plotted].parent)}
        for k, v in arrays.items():
            episodes[f"{alg}__{k}"] = v[plotted]
        log(f"  {condition.name}: {LABELS[alg]:<12} {len(dirs)} seed(s), position MAE "
            f"{fmt(rows[alg]['mean']['position']['mae']['overall'])} ± "
            f"{fmt(rows[alg]['std']['position']['mae']['overall'])}  ({time.perf_counter() - t:.1f} s)")
    for mode, row in (("observation", "pd_observation"), ("oracle", "pd_oracle")):
        m, arrays = evaluate_pd(condition, mode)
        rows[row] = {"kind": "reference", "label": LABELS[row], "mean": m,
                     "note": f"uavjax.control.pd_controller(mode='{mode}') built for dt {condition.env.dt:g}"}
        for k, v in arrays.items():
            episodes[f"{row}__{k}"] = v
    m, arrays = evaluate_limit(condition)
    rows["limit"] = {"kind": "limit", "label": LABELS["limit"], "mean": m, "note": limit_note(condition.env)}
    for k, v in arrays.items():
        episodes[f"limit__{k}"] = v
    result = {"format_version": FORMAT_VERSION, "inputs_digest": digest, "inputs": inputs,
              "condition": condition.to_dict(), "rows": rows,
              "seconds": time.perf_counter() - t0}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(episodes_path, lambda f: np.savez(f, **episodes))
    write_json(metrics_path, result)
    return result, out


def load_episodes(out: Path) -> dict[str, dict[str, np.ndarray]]:
    """``{row: {"position"|"velocity"|"target_position"|"target_velocity": [N, 3]}}``."""
    with np.load(out / "episodes.npz") as f:
        flat = {k: f[k] for k in f.files}
    rows: dict[str, dict[str, np.ndarray]] = {}
    for k, v in flat.items():
        row, _, field = k.partition("__")
        rows.setdefault(row, {})[field] = v
    return rows


# -- CLI ------------------------------------------------------------------------------------------
def _optional_mirror(cls, name: str, docs: dict[str, str]):
    """A dataclass with ``cls``'s fields, each optional (``None``: keep the run's value)."""
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        typ = tuple[str, ...] if f.name == "trajectory_params" else hints[f.name]
        help_text = docs.get(f.name, f"EnvConfig.{f.name}") + " (default: the run's training value)"
        fields.append((f.name, Annotated[Optional[typ], tyro.conf.arg(help=help_text)],
                       dataclasses.field(default=None)))
    return dataclasses.make_dataclass(name, fields, kw_only=True)


_ENV_DOCS = {
    "dt": "step length, s",
    "episode_steps": "steps per episode (default: the training duration / dt)",
    "trajectory": "reference family (circle, helix, figure8, spiral, waypoints, random_smooth, …)",
    "trajectory_params": "reference parameters as NAME=VALUE pairs (e.g. radius=3 speed=0.3)",
    "reward_scale": "λ of the reward",
    "action_noise_std": "σ of the Gaussian action disturbance (Experiment 3: 0.5)",
    "integrator": "explicit or semi_implicit",
    "initial_state": f"one of {INITIAL_STATES} (the paper's protocol: rest)",
    "initial_position_range": "random_offset start box half-width, m",
    "initial_velocity_range": "random_offset start velocity half-width, m/s",
}
EnvOverrides = _optional_mirror(EnvConfig, "EnvOverrides", _ENV_DOCS)


@dataclasses.dataclass(kw_only=True)
class Options:
    """Evaluate the policies of a run directory on one condition (any EnvConfig field)."""

    run: Annotated[Path, tyro.conf.arg(help="run directory (a sweep's runs/<name> or an experiments.train --out)")]
    name: Annotated[Optional[str], tyro.conf.arg(
        help="condition name (directory under DIR/eval/); default derived from the fields")] = None
    noise_seeds: Annotated[Optional[int], tyro.conf.arg(
        help="noise episodes averaged when action_noise_std > 0 (keys PRNGKey(0..n-1); default 5)")] = None
    algorithms: Annotated[Optional[tuple[str, ...]], tyro.conf.arg(
        help=f"only these algorithms (default: every one found; {', '.join(ALGORITHM_ORDER)})")] = None
    tell_policy_dt: Annotated[bool, tyro.conf.arg(
        help="at another dt, run the policies with Policy.at_dt (their target-velocity feature "
             "divides by the dt they run at, as a controller knows its sample time); "
             "--no-tell-policy-dt keeps the training dt in the features")] = True
    figures: Annotated[bool, tyro.conf.arg(help="write the PNG figures")] = True
    force: Annotated[bool, tyro.conf.arg(help="recompute even if the same evaluation exists")] = False
    env: Annotated[EnvOverrides, tyro.conf.arg(name="")] = dataclasses.field(default_factory=EnvOverrides)


def condition_from_options(options: Options, base: EnvConfig) -> Condition:
    base = base.evaluation_config()
    given = {k: v for k, v in dataclasses.asdict(options.env).items() if v is not None}
    if "trajectory_params" in given:
        given["trajectory_params"] = parse_trajectory_params(given["trajectory_params"],
                                                              "--trajectory-params")
    if "trajectory" in given and given["trajectory"] != base.trajectory and "trajectory_params" not in given:
        given["trajectory_params"] = ()  # the training family's parameters do not fit another family
    if "episode_steps" not in given and "dt" in given:
        given["episode_steps"] = steps_for_duration(base, given["dt"])
    env = base.replace(**given)
    if options.noise_seeds is not None and options.noise_seeds < 1:
        raise ValueError(f"--noise-seeds = {options.noise_seeds} is invalid: allowed an integer >= 1")
    n = (options.noise_seeds or 5) if env.action_noise_std > 0 else 1
    name = options.name or condition_name(env, base)
    if not re.fullmatch(r"[\w.\-=]+", name):
        raise ValueError(f"--name {name!r} is invalid: allowed letters, digits and . _ - =")
    label = (f"{env.trajectory}, dt {env.dt:g}, {env.episode_steps} steps ({env.duration:g} s), from "
             f"{env.initial_state}, action noise σ = {env.action_noise_std:g}"
             + (f" (mean over noise seeds 0–{n - 1})" if env.action_noise_std > 0 else ""))
    if not options.tell_policy_dt and env.dt != base.dt:
        label += "; policies not told the new dt"
    return Condition(name, label, env, tuple(range(n)), options.tell_policy_dt)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--matrix" in argv:  # policies x references x disturbances: experiments/matrix.py
        from experiments.matrix import main as matrix_main
        return matrix_main([a for a in argv if a != "--matrix"])
    from experiments.cli import parse

    options = parse(Options, argv, prog="python -m experiments.evaluate",
                    description=__doc__.split("\n\n")[0])
    from experiments import report

    run_dir = options.run
    if not run_dir.is_dir():
        print(f"error: --run {run_dir}: no such directory", file=sys.stderr)
        return 2
    if options.algorithms:
        unknown = sorted(set(options.algorithms) - set(ALGORITHM_ORDER))
        if unknown:
            print(f"error: unknown algorithm(s) {unknown}; known: {list(ALGORITHM_ORDER)}", file=sys.stderr)
            return 2
    policies = discover_policies(run_dir, options.algorithms)
    if not policies:
        print(f"error: no trained policies under {run_dir} (expected <algorithm>/seed_<i>/policy/)",
              file=sys.stderr)
        return 2
    try:
        condition = condition_from_options(options, training_env(run_dir, policies))
    except ValueError as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 2
    print(f"[evaluate] {condition.name}: {condition.label}", file=sys.stderr)
    try:
        result, out = evaluate_condition(run_dir, condition, options.algorithms, force=options.force,
                                         log=lambda s: print(s, file=sys.stderr))
        paper = report.load_paper_tables()
        text = report.condition_tables(result, paper)
        atomic_write(out / "tables.md", text)
        if options.figures:
            report.condition_figures(result, load_episodes(out), out, prefix="")
    except OSError as e:  # an unwritable run directory, a full disk
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 1
    print(text)
    print(f"[evaluate] written to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
