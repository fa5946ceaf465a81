"""Evaluate every policy of a run directory on any condition and print the paper-style tables.

``python -m experiments.evaluate --run DIR --env.trajectory spiral --env.dt 0.05 --env.action-noise-std 0.5``

Every :class:`~uavjax.envs.uav_env.EnvConfig` field is a flag; a field that is not given keeps the
value of the task the policies were trained on (the run's ``config.json``, or the first policy's
stored training config), except that the start is always at rest (the paper's protocol) and
``--env.episode-steps`` defaults to the number of steps that keeps the training episode's duration (20 s
at dt 0.1: 400 steps at dt 0.05). With action noise the figures are averaged over ``--noise-seeds``
episodes (noise keys ``PRNGKey(0) … PRNGKey(n-1)``); without noise one deterministic episode is run.

The rows, the evaluation and what is written (``DIR/eval/<condition-name>/``: ``metrics.json``,
``episodes.npz``, ``tables.md`` and four PNG figures) are :func:`uavjax.suite.evaluate_condition`'s;
an evaluation whose inputs (condition, policies) have not changed is not recomputed (``--force``
recomputes it). ``--matrix`` runs :mod:`experiments.matrix` instead.

A run of the quadrotor task (``experiments.train --task quadrotor``) is scored instead on every
quadrotor evaluation reference beside Lee's controller, nominal and randomised vehicle
(``--noise-seeds`` randomised episodes per reference, default 16): ``DIR/eval/quadrotor/``.
"""
from __future__ import annotations

from experiments.cli import default_xla_flags

if __name__ == "__main__":
    default_xla_flags()  # before jax starts its backend

import dataclasses
import sys
from pathlib import Path
from typing import Optional

from experiments.cli import given, run_main
from experiments.flags import EnvFlags
from uavjax import algorithms
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import UsageError
from uavjax.suite import Condition, condition, discover_policies, evaluate_condition, load_episodes, training_env


@dataclasses.dataclass(kw_only=True)
class Options:
    """Evaluate the policies of a run directory on one condition (any EnvConfig field)."""

    run: Path
    """run directory (a sweep's runs/<name> or an experiments.train --out)"""
    name: Optional[str] = None
    """condition name (directory under DIR/eval/); default derived from the fields"""
    noise_seeds: Optional[int] = None
    """noise episodes averaged when action_noise_std > 0 (keys PRNGKey(0..n-1); default 5)"""
    algorithms: Optional[tuple[str, ...]] = None
    """only these algorithms (default: every one found)"""
    tell_policy_dt: bool = True
    """at another dt, run the policies with Policy.at_dt (their target-velocity feature divides by the
    dt they run at, as a controller knows its sample time); --no-tell-policy-dt keeps the training dt
    in the features"""
    figures: bool = True
    """write the PNG figures"""
    force: bool = False
    """recompute even if the same evaluation exists"""
    env: EnvFlags = dataclasses.field(default_factory=EnvFlags)


def condition_from_options(options: Options, base: EnvConfig) -> Condition:
    """The :func:`uavjax.suite.condition` of the flags on the training task ``base``."""
    return condition(base, given(options.env, "--env."), noise_seeds=options.noise_seeds,
                     tell_policy_dt=options.tell_policy_dt, name=options.name)


def evaluate(options: Options) -> int:
    from uavjax import report
    from uavjax.io import atomic_write

    run_dir = options.run
    if not run_dir.is_dir():
        raise UsageError(f"--run {run_dir}: no such directory")
    if options.algorithms:
        unknown = sorted(set(options.algorithms) - set(algorithms.names()))
        if unknown:
            raise UsageError(f"unknown algorithm(s) {unknown}; known: {list(algorithms.names())}")
    policies = discover_policies(run_dir, options.algorithms)
    if not policies:
        raise UsageError(f"no trained policies under {run_dir} (expected <algorithm>/seed_<i>/policy/)")
    if _task(policies) == "quadrotor":
        return evaluate_quadrotor(options, policies)
    cond = condition_from_options(options, training_env(run_dir, policies))
    print(f"[evaluate] {cond.name}: {cond.label}", file=sys.stderr)
    result, out = evaluate_condition(run_dir, cond, options.algorithms, force=options.force,
                                     log=lambda s: print(s, file=sys.stderr))
    text = report.condition_tables(result, report.load_paper_tables())
    atomic_write(out / "tables.md", text)
    if options.figures:
        report.condition_figures(result, load_episodes(out), out, prefix="")
    print(text)
    print(f"[evaluate] written to {out}", file=sys.stderr)
    return 0


def _task(policies: dict) -> str:
    import json

    first = next(iter(policies.values()))[0]
    return json.loads((first / "policy.json").read_text())["train_config"].get("task", "paper")


def evaluate_quadrotor(options: Options, policies: dict) -> int:
    """A quadrotor run: its policies and Lee's controller (both gain sets) on every evaluation
    reference, nominal and randomised vehicle (:func:`experiments.studies.quadrotor.score_policies`);
    ``DIR/eval/quadrotor/scores.json`` and ``tables.md``. The paper task's condition flags do not apply."""
    from experiments.studies.quadrotor import score_policies
    from experiments.studies.quadrotor_report import tables
    from uavjax.io import atomic_write, write_json

    if given(options.env, "--env."):
        raise UsageError("the --EnvConfig flags set a condition of the paper's task; a quadrotor run is "
                         "scored on its evaluation references, nominal and randomised")
    episodes = options.noise_seeds or 16
    scores = score_policies(policies, eval_episodes=episodes, log=lambda s: print(s, file=sys.stderr))
    out = options.run / "eval" / "quadrotor"
    out.mkdir(parents=True, exist_ok=True)
    text = tables({"args": {"eval_episodes": episodes}, "scores": scores})
    atomic_write(out / "tables.md", text)
    write_json(out / "scores.json", scores)
    print(text)
    print(f"[evaluate] written to {out}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--matrix" in argv:  # policies x references x disturbances: experiments/matrix.py
        from experiments.matrix import main as matrix_main
        return matrix_main([a for a in argv if a != "--matrix"])
    return run_main(Options, argv, evaluate, prog="python -m experiments.evaluate", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
