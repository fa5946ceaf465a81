"""Does the online phase improve on its expert? An ablation of the BC agents' online phase.

For each expert (:data:`EXPERTS`: the observation-only PD with its deadbeat gains, the plain linear
PD, the weak PD; or a trained policy's directory ``DIR/<algorithm>/seed_<i>``, the paper's protocol,
whose outputs go to ``OUT/policy_<algorithm>_seed_<i>/``), trains TD3-LSTM-BC on 4 seeds several ways (:data:`METHODS`; by default behaviour
cloning only, the published learner's TD3+BC online phase, plain TD3 after BC (the paper's Algorithm 1) on
the stable learner, and the Q-filtered online phase, this project's default) and evaluates every
policy deterministically on the spiral (docs/task.md §4), under the paper's action noise (σ = 0.5, 8 noise
episodes) and at dt 0.05, beside the expert itself, each seed's own BC start and the limit, with the
share of the expert-to-limit gap each row closes.

    python -m experiments.studies.ablation [--algorithm td3_lstm_bc] [--seeds 4] [--episodes 11200]
    python -m experiments.studies.ablation --algorithm td3_bc --experts pd --methods bc_only bc_td3 bc_qfilter
    python -m experiments.studies.ablation --experts pd_linear runs/td3/td3/seed_3

Every method trains through :func:`uavjax.runner.run_training` into ``OUT/<expert>/<method>/``
(checkpoints, resume, the non-finite stop; ``bc_only`` stops after behaviour cloning, its checkpoint
0), on the expert data of :func:`uavjax.experts.build` saved as ``OUT/<expert>/expert.npz``, and is
evaluated by :mod:`uavjax.suite` (noise keys ``PRNGKey(0 … n-1)``). Writes ``OUT/ablation.json``
(the per-seed figures and, under ``args``, the arguments) and ``OUT/ablation.md`` (the Markdown
table of :func:`markdown`, also printed). The size flags (``--num-envs``, ``--bc-steps``,
``--batch-size``, ``--bc-batch-size``, ``--lstm-size``, ``--actor-hidden``, ``--critic-hidden``:
TrainConfig's defaults when not given; ``--expert-episodes``, ``--noise-episodes``) exist for quick
runs such as the sweep's smoke preset (``experiments.sweep --studies ablation``).
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import tyro

from experiments.studies import StudyOptions, args_dict, args_from_dict, command_line
from uavjax import algorithms
from uavjax import experts as _experts
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import UsageError
from uavjax.io import atomic_write, write_json

NAME = "ablation"
CONDITIONS = {
    "clean": {},
    "noise_0.5": {"action_noise_std": 0.5},
    "dt_0.05": {"dt": 0.05, "episode_steps": 400},
}
"""The evaluation conditions: EnvConfig overrides of the paper's task (from rest)."""
NOISE_EPISODES = 8


METHODS: dict[str, dict] = {
    "bc_only": {},                                # Phase 1 only (the online phase is not run)
    # The online phase on the published learner (the `published` overlay): Algorithm 1, plain TD3 after BC;
    # TD3+BC (this project's default before the Q-filter); the latter with 3-step targets, 3 critic
    # updates per lockstep step and α 5.
    "bc_td3": {"overlays": ("published",), "bc_regularisation": "none"},
    "bc_td3bc": {"overlays": ("published",), "bc_regularisation": "td3bc"},
    "bc_td3bc_nstep": {"overlays": ("published",), "bc_regularisation": "td3bc", "n_step": 3,
                       "updates_per_step": 3, "td3bc_alpha": 5.0},
    # The same losses on the preset's learner; the Q-filtered one is the preset's.
    "bc_td3_stable": {"bc_regularisation": "none"},
    "bc_td3bc_stable": {"bc_regularisation": "td3bc"},
    "bc_qfilter": {"bc_regularisation": "qfilter"},
}
"""The online phases compared: TrainConfig overrides per method."""

METHOD_DESCRIPTIONS: dict[str, str] = {
    "bc_only": "no online phase",
    "bc_td3": "{episodes} online episodes of plain TD3, the paper's Algorithm 1 (published learner)",
    "bc_td3bc": "{episodes} online episodes regularised by TD3+BC (published learner)",
    "bc_td3bc_nstep": "{episodes} online episodes regularised by TD3+BC with 3-step targets, 3 critic "
                      "updates per lockstep step and α = 5 (published learner)",
    "bc_td3_stable": "{episodes} online episodes of plain TD3 (Algorithm 1) on the preset's learner",
    "bc_td3bc_stable": "{episodes} online episodes regularised by TD3+BC on the preset's learner",
    "bc_qfilter": "{episodes} online episodes with the Q-filtered BC term on the preset's learner, "
                  "this project's default",
}
"""One phrase per :data:`METHODS` entry for reports (``{episodes}``: the online episodes)."""

EXPERTS: dict[str, str] = dict(_experts.CONTROLLER_EXPERTS)
"""The experts a study can clone, with a phrase for reports."""


@dataclasses.dataclass(frozen=True)
class Args:
    """The ablation's arguments. The sizes (``num_envs`` … ``critic_hidden``; ``None``: TrainConfig's
    default) are for quick runs such as the sweep's smoke preset."""

    algorithm: str = "td3_lstm_bc"
    """the BC agent: td3_lstm_bc or td3_bc"""
    seeds: int = 4
    """seeds per method, trained side by side"""
    episodes: Optional[int] = None
    """online episodes per seed (default: TrainConfig's for the algorithm)"""
    experts: tuple[str, ...] = ("pd", "pd_linear", "pd_weak")
    """experts cloned (pd: the deadbeat PD; pd_linear: the plain linear PD; pd_weak: the weak PD; or
    a trained policy's directory DIR/<algorithm>/seed_<i>, as the paper's protocol clones)"""
    methods: tuple[str, ...] = ("bc_only", "bc_td3bc", "bc_td3_stable", "bc_qfilter")
    """online phases compared (see METHODS)"""
    num_envs: Optional[int] = None
    bc_steps: Optional[int] = None
    batch_size: Optional[int] = None
    bc_batch_size: Optional[int] = None
    lstm_size: Optional[int] = None
    actor_hidden: Optional[tuple[int, ...]] = None
    critic_hidden: Optional[tuple[int, ...]] = None
    expert_episodes: int = 64
    """expert episodes collected, half from rest, half from random starts"""
    noise_episodes: int = NOISE_EPISODES
    """episodes averaged under action noise"""


SIZE_FIELDS = ("num_envs", "bc_steps", "batch_size", "bc_batch_size", "lstm_size", "actor_hidden",
               "critic_hidden")


def train_config(args: Args, method: str | None = None):
    """The TrainConfig of ``method`` (:data:`METHODS`), or, without one, the algorithm's preset."""
    from uavjax import presets

    sizes = {k: getattr(args, k) for k in ("episodes", *SIZE_FIELDS) if getattr(args, k) is not None}
    overrides = METHODS[method] if method is not None else {}
    return presets.load(args.algorithm, **sizes, **overrides)


def study_args(args: Args) -> dict:
    """The arguments as stored (``episodes`` resolved to the number the run uses, so that a change of
    TrainConfig's default shows as a different study)."""
    d = args_dict(args)
    if d["episodes"] is None:
        d["episodes"] = train_config(args).episodes
    return d


def describe(args: Args) -> str:
    return (f"study ablation: {args.algorithm}, {args.seeds} seed(s) x "
            f"{args.episodes or train_config(args).episodes} episodes, experts "
            f"{', '.join(args.experts)}, methods {', '.join(args.methods)}")


def conditions(noise_episodes: int):
    """The :class:`~uavjax.suite.Condition` objects of :data:`CONDITIONS`."""
    from uavjax.suite import Condition

    return {name: Condition(name, name, EnvConfig(**overrides),
                            tuple(range(noise_episodes)) if "action_noise_std" in overrides else (0,))
            for name, overrides in CONDITIONS.items()}


def is_policy_expert(name: str) -> bool:
    """``name`` is a trained policy's directory (``DIR/<algorithm>/seed_<i>``), not a controller."""
    return name not in EXPERTS and Path(name).is_dir()


def expert_dir(name: str) -> str:
    """The expert's directory name under OUT: the controller's name, or ``policy_<algorithm>_<seed dir>``."""
    if not is_policy_expert(name):
        return name
    path = Path(name).resolve()
    path = path.parent if path.name == "policy" else path
    return f"policy_{path.parent.name}_{path.name}"


@functools.lru_cache(maxsize=None)
def _policy(name: str):
    """The trained policy at ``name``, loaded once (every condition and the collection use it)."""
    from uavjax.policy import load_policy

    return load_policy(name)


def expert_source(name: str, env_config: EnvConfig):
    """The expert ``name`` built for ``env_config``'s dt (``(name, init, apply)``); a trained policy
    acts the same at every dt."""
    if is_policy_expert(name):
        return _experts.from_policy(_policy(name), expert_dir(name))
    return _experts.controller_expert(name, env_config)


def _expert_identity(name: str) -> dict:
    """What the saved expert data must match besides the sizes: the controller, or the policy's bytes."""
    if not is_policy_expert(name):
        return {"source": name}
    policy = _policy(name)
    return {"source": f"policy {policy.config.algorithm}", "policy_sha256": policy.params_sha256}


def _mae(metrics: dict) -> float:
    return float(metrics["position"]["mae"]["overall"])


def _expert_rows(name: str, conds: dict) -> dict:
    """The expert itself (told each condition's dt) and as cloned (the training dt's gains)."""
    from uavjax import suite

    itself = {c: _mae(suite.evaluate_controller(cond, *expert_source(name, cond.env)[1:])[0])
              for c, cond in conds.items()}
    # The controller reads only dt and the integrator of its config: where a condition keeps the
    # training dt it is the controller above, and its figure is reused.
    cloned = {c: itself[c] if cond.env.dt == EnvConfig().dt else
              _mae(suite.evaluate_controller(cond, *expert_source(name, EnvConfig())[1:])[0])
              for c, cond in conds.items()}
    return {"expert": itself, "expert_as_cloned": cloned}


def run(args: Args, out: Path, *, resume: bool = True, overwrite: bool = False, log=print) -> dict:
    """Every expert × method into ``out`` (see the module docstring); returns the data of
    ``out/ablation.json``."""
    import jax

    from uavjax import experts, suite
    from uavjax.policy import Policy
    from uavjax.runner import run_training

    for flag, given, known in (("--methods", args.methods, METHODS), ("--experts", args.experts, EXPERTS)):
        unknown = [m for m in given if m not in known and not (flag == "--experts" and is_policy_expert(m))]
        if unknown:
            raise UsageError(f"{flag}: unknown {unknown}; known: {list(known)}")
    out = Path(out)
    base = train_config(args)
    conds = conditions(args.noise_episodes)
    results: dict = {}
    for expert_name in args.experts:
        results[expert_name] = _expert_rows(expert_name, conds)
        log(f"== expert {expert_name}: {results[expert_name]['expert']}, as cloned: "
            f"{results[expert_name]['expert_as_cloned']}")
        dataset, _ = experts.load_or_build(
            out / expert_dir(expert_name) / "expert.npz",
            {**_expert_identity(expert_name), "env": base.env.to_dict(), "num_episodes": args.expert_episodes},
            lambda: experts.build(base.env, [expert_source(expert_name, base.env)], args.expert_episodes),
            reuse=resume)
        for method in args.methods:
            t0 = time.time()
            config = train_config(args, method)
            result = run_training(config, args.seeds, out / expert_dir(expert_name), expert=dataset,
                                  name=method, resume=resume, overwrite=overwrite, checkpoint_every=None,
                                  checkpoint_interval=30.0,
                                  stop_after_chunks=0 if method == "bc_only" else None)
            actors = jax.tree.map(np.asarray, result.state.agent.actor)
            policies = [Policy(config, jax.tree.map(lambda x, i=i: x[i], actors)) for i in range(args.seeds)]
            results[expert_name][method] = {
                c: [_mae(m) for m in suite.evaluate_policies(policies, cond)[0]] for c, cond in conds.items()}
            if result.logs.get("bc_start"):  # this method's own clone (its window and learner)
                results[expert_name][method]["bc_start"] = result.logs["bc_start"]["position_mae"]
            results[expert_name][method]["seconds"] = time.time() - t0
            log(f"   {method}: {results[expert_name][method]}")
    results["limit_clean"] = _mae(suite.solve_limit(EnvConfig())[0])
    results["args"] = study_args(args)
    results["train_config"] = base.to_dict()
    data = _json_data(results)
    write_json(out / "ablation.json", data)
    atomic_write(out / "ablation.md", markdown(data, args) + "\n")
    return data


def _json_data(results: dict) -> dict:
    import json

    from uavjax.io import to_jsonable

    return json.loads(json.dumps(to_jsonable(results), default=str))


def markdown(results: dict, args: Args) -> str:
    fmt = lambda v: f"{np.mean(v):.4f} ± {np.std(v):.4f}" if isinstance(v, list) else f"{v:.4f}"  # noqa: E731
    lines = ["| expert | method | clean | σ = 0.5 | dt 0.05 | worst seed (clean) | seeds better than their BC start (clean) | gap to the limit closed (clean) |",
             "|---|---|---|---|---|---|---|---|"]
    limit = results["limit_clean"]
    for expert_name in args.experts:
        r = results[expert_name]
        lines.append(f"| {expert_name} | expert itself (gains for each condition's dt) | "
                     + " | ".join(fmt(r["expert"][c]) for c in CONDITIONS) + " | | | |")
        lines.append(f"| {expert_name} | expert as cloned (dt 0.1 gains) | "
                     + " | ".join(fmt(r["expert_as_cloned"][c]) for c in CONDITIONS) + " | | | |")
        expert = float(np.mean(r["expert"]["clean"]))
        for method in args.methods:
            m = r[method]
            # Each seed's own BC start (recorded by the runner; older results: bc_only's, which had
            # the same seeds, dataset and Phase 1).
            start = m.get("bc_start") or (r["bc_only"]["clean"] if "bc_only" in r else None)
            better = (f"{sum(e < b for e, b in zip(m['clean'], start))}/{len(m['clean'])}"
                      if method != "bc_only" and start else "")
            lines.append(f"| {expert_name} | {method} | " + " | ".join(fmt(m[c]) for c in CONDITIONS)
                         + f" | {max(m['clean']):.4f} | {better} | {gap_closed(expert, m['clean'], limit)} |")
    lines.append(f"| — | optimal-control limit | {limit:.4f} | | | | | |")
    return "\n".join(lines)




def gap_closed(expert: float, policy: list[float], limit: float) -> str:
    """``(expert - policy) / (expert - limit)`` of the mean over seeds, in percent (negative: worse
    than the expert); empty when the expert is at the limit."""
    if not expert - limit > 1e-6:
        return ""
    return f"{100 * (expert - float(np.mean(policy))) / (expert - limit):.0f}%"


def section(data: dict) -> str:
    """The report section of the ablation study, from its ``ablation.json``."""
    args = args_from_dict(Args, data["args"]) if "args" in data else Args()
    config = data.get("train_config", {})
    episodes = config.get("episodes", args.episodes)
    noise_episodes = data.get("args", {}).get("noise_episodes", NOISE_EPISODES)
    return "\n".join([
        "## Extra study: does the online phase improve on its expert?",
        "",
        f"For each expert ({'; '.join(f'`{e}`, {EXPERTS.get(e, e)}' for e in args.experts)}), "
        f"{args.expert_episodes} DAgger-style expert episodes (half from random starts, half from rest) "
        f"are cloned into {algorithms.label(args.algorithm)} on {args.seeds} seed(s) "
        f"({config.get('bc_steps', '?')} behaviour-cloning updates), then trained as "
        + ", ".join(f"`{m}` ({METHOD_DESCRIPTIONS.get(m, m).format(episodes=episodes)})" for m in args.methods)
        + ". Every policy is scored deterministically on the spiral (dt 0.1, 200 steps), under "
        f"the paper's action noise σ = 0.5 (mean over {noise_episodes} noise episodes) and at dt 0.05 "
        "(400 steps), beside the expert (with the gains for each condition's dt, and as cloned, with "
        "the dt 0.1 gains) and the optimal-control limit. Overall position MAE (m), mean ± standard "
        "deviation over seeds (ddof 0); the last columns give the worst seed and how many seeds ended "
        "better than their own BC start (same seed, dataset and pre-training), and the share of the "
        "gap between the expert and the optimal-control limit that the mean closes, "
        "(expert − policy) / (expert − limit). Rendered from "
        "`ablation/ablation.json`.",
        "",
        markdown(data, args),
        "",
    ])



@dataclasses.dataclass(kw_only=True)
class Options(StudyOptions):
    """Does the online phase improve on its expert? (BC only, BC + TD3, BC + TD3+BC, …)"""

    out: Path = Path("runs/ablation")
    """output directory (expert data, one training per expert and method, results)"""
    args: Annotated[Args, tyro.conf.arg(name="")] = dataclasses.field(default_factory=Args)


def main(argv: list[str] | None = None) -> int:
    return command_line(Options, argv, prog="python -m experiments.studies.ablation", description=__doc__,
                        run=run, render=lambda data: markdown(data, args_from_dict(Args, data["args"])))


if __name__ == "__main__":
    sys.exit(main())
