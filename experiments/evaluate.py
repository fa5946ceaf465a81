"""Evaluate every policy of a run directory on any condition and print the paper-style tables.

``python -m experiments.evaluate --run DIR --trajectory spiral --dt 0.05 --action-noise-std 0.5``

Every :class:`~uavjax.envs.uav_env.EnvConfig` field is a flag; a field that is not given keeps the
value of the task the policies were trained on (the run's ``config.json``, or the first policy's
stored training config), except that the start is always at rest (the paper's protocol) and
``--episode-steps`` defaults to the number of steps that keeps the training episode's duration (20 s
at dt 0.1: 400 steps at dt 0.05). With action noise the figures are averaged over ``--noise-seeds``
episodes (noise keys ``PRNGKey(0) … PRNGKey(n-1)``); without noise one deterministic episode is run.

The rows, the evaluation and what is written (``DIR/eval/<condition-name>/``: ``metrics.json``,
``episodes.npz``, ``tables.md`` and four PNG figures) are :func:`uavjax.suite.evaluate_condition`'s;
an evaluation whose inputs (condition, policies) have not changed is not recomputed (``--force``
recomputes it). ``--matrix`` runs :mod:`experiments.matrix` instead.
"""
from __future__ import annotations

import os

if __name__ == "__main__" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    # Before jax starts its backend. Level 1 compiles 2-3x faster than XLA's default on this CPU and
    # gave bit-identical results at the same speed (README "Reproducing the paper").
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=1").strip()

import dataclasses
import sys
import typing
from pathlib import Path
from typing import Annotated, Optional

import tyro

from experiments.cli import one_line, parse_trajectory_params
from uavjax import algorithms
from uavjax.envs.uav_env import INITIAL_STATES, EnvConfig
from uavjax.io import atomic_write
from uavjax.suite import Condition, condition, discover_policies, evaluate_condition, load_episodes, training_env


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
        help=f"only these algorithms (default: every one found; {', '.join(algorithms.names())})")] = None
    tell_policy_dt: Annotated[bool, tyro.conf.arg(
        help="at another dt, run the policies with Policy.at_dt (their target-velocity feature "
             "divides by the dt they run at, as a controller knows its sample time); "
             "--no-tell-policy-dt keeps the training dt in the features")] = True
    figures: Annotated[bool, tyro.conf.arg(help="write the PNG figures")] = True
    force: Annotated[bool, tyro.conf.arg(help="recompute even if the same evaluation exists")] = False
    env: Annotated[EnvOverrides, tyro.conf.arg(name="")] = dataclasses.field(default_factory=EnvOverrides)


def condition_from_options(options: Options, base: EnvConfig) -> Condition:
    """The :func:`uavjax.suite.condition` of the flags on the training task ``base``."""
    given = {k: v for k, v in dataclasses.asdict(options.env).items() if v is not None}
    if "trajectory_params" in given:
        given["trajectory_params"] = parse_trajectory_params(given["trajectory_params"],
                                                              "--trajectory-params")
    return condition(base, given, noise_seeds=options.noise_seeds, tell_policy_dt=options.tell_policy_dt,
                     name=options.name)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--matrix" in argv:  # policies x references x disturbances: experiments/matrix.py
        from experiments.matrix import main as matrix_main
        return matrix_main([a for a in argv if a != "--matrix"])
    from experiments.cli import parse

    options = parse(Options, argv, prog="python -m experiments.evaluate",
                    description=__doc__.split("\n\n")[0])
    from uavjax import report

    run_dir = options.run
    if not run_dir.is_dir():
        print(f"error: --run {run_dir}: no such directory", file=sys.stderr)
        return 2
    if options.algorithms:
        unknown = sorted(set(options.algorithms) - set(algorithms.names()))
        if unknown:
            print(f"error: unknown algorithm(s) {unknown}; known: {list(algorithms.names())}", file=sys.stderr)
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
