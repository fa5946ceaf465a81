"""Reproduce the paper's four experiments (SPEC §5): ``python -m experiments.sweep [--preset quick]``.

The pipeline of the paper's Section 4.3, one stage after the other, each printed as it starts:

1. train DDPG, TD3 and TD3-LSTM (:func:`uavjax.runner.run_training`, all seeds in one program,
   with a progress bar per training);
2. build the expert dataset (``DIR/expert/expert.npz``, with its metadata): ``--expert trained`` rolls
   out the trained TD3 and TD3-LSTM policies (the best seed of each by its training-task position MAE,
   or all seeds with ``--expert-policies all``), ``--expert pd`` the observation-only PD controller,
   ``--expert PATH`` loads a dataset saved by :func:`uavjax.experts.save`. Collection is DAgger-style
   (executed actions carry Gaussian noise of std ``--expert-noise``, labels are the expert's clean
   actions) from rest starts and random starts, half each;
3. pre-train (behaviour cloning) and train TD3-BC and TD3-LSTM-BC from it;
4. evaluate every policy and the reference rows on Experiments 2–4
   (:mod:`experiments.evaluate`: ``DIR/eval/<condition>/``);
5. write ``DIR/metrics.json``, the figures ``DIR/figures/fig01…fig11*.png`` and ``DIR/report.md``
   (Tables 2–7 beside the paper's figures; rendered from ``metrics.json``), and print a summary;
6. ``--studies general_tracker ablation`` (default: none for ``quick`` and ``smoke``, both for
   ``paper``; ``--studies`` alone: none): run each named extra study after the paper's experiments
   into ``DIR/<study>/`` — ``general_tracker`` (issue 5, :mod:`experiments.general_tracker`: one
   TD3-LSTM-BC on a distribution of references, scored on held-out ones) and ``ablation`` (issue 7,
   :mod:`experiments.ablation`: BC only / BC + TD3 / BC + TD3+BC against the expert) — and append
   each one's table, with a paragraph explaining it, as its own section of ``DIR/report.md``,
   rendered from the study's JSON (``DIR/<study>/<study>.json``). The ``smoke`` preset runs them at
   tiny sizes (``Preset.study_sizes``), the others at the studies' own defaults (the README's).

Presets (``--preset``): ``quick`` (the default; every algorithm on 4 seeds in under 10 minutes on a
2-core CPU, compilation included; PD expert), ``paper`` (the paper's protocol: 1000 episodes × 4 seeds
per algorithm, dt 0.1, 200 steps; trained-policy expert; hours) and ``smoke`` (a tiny end-to-end run for
the tests). Every flag overrides the preset: ``--algorithms td3 td3_lstm_bc --seeds 2 --episodes 300
--out runs/x --expert pd|trained|PATH``, any TrainConfig field as ``--train.FIELD`` and any field of
the training task as ``--env.FIELD``.

Resumable: every stage leaves a marker (``DIR/<algorithm>/sweep_done.json``, the expert file's
metadata, ``DIR/eval/<condition>/metrics.json``, ``DIR/metrics.json``, ``DIR/<study>/sweep_study.json``
with the study's full arguments) holding a digest of its inputs; running the same command again skips
what is done, and an interrupted training continues from the runner's latest checkpoint (the general
tracker's too). A different configuration in the same ``--out`` is refused, a study's included
(use another ``--out``, or ``--no-resume`` to redo everything there); adding a study to a finished
run only runs that study.

Exit status: 0 done, 1 a training failed, 2 bad arguments.
"""
from __future__ import annotations

import os

if __name__ == "__main__" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    # Before jax starts its backend. Level 1 compiles the training programs 2-3x faster than XLA's
    # default on this CPU and gave bit-identical results at the same speed (README "Reproducing the
    # paper"); set XLA_FLAGS yourself to choose another level.
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=1").strip()

import dataclasses
import json
import math
import shlex
import sys
import time
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import tyro

from experiments import studies as studies_registry
from experiments.evaluate import EnvOverrides
from uavjax import algorithms, report
from uavjax.report import fmt
from uavjax.suite import Condition, evaluate_condition, load_episodes, normal_condition, paper_conditions
from experiments.cli import one_line, parse_trajectory_params
from uavjax.config import ALGORITHMS, ConfigError, TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.io import atomic_write, file_digest, json_digest, read_json, write_json

PIPELINE_ORDER: tuple[str, ...] = ("ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc")
EXPERT_SOURCES: tuple[str, ...] = ("td3", "td3_lstm")
FORMAT_VERSION = 1
STUDIES: tuple[str, ...] = tuple(studies_registry.REGISTRY)
"""The extra studies ``--studies`` can run after the paper's experiments (:mod:`experiments.studies`)."""


# -- presets --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Preset:
    """A named sweep. ``train``/``env``: TrainConfig/EnvConfig fields shared by every algorithm;
    ``per_algorithm``: extra TrainConfig fields of one algorithm; ``episodes``: per algorithm."""

    description: str
    episodes: dict[str, int]
    seeds: int = 4
    train: dict[str, Any] = dataclasses.field(default_factory=dict)
    env: dict[str, Any] = dataclasses.field(default_factory=dict)
    per_algorithm: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    expert: str = "pd"
    expert_episodes: int = 64
    expert_noise: float = 0.5
    noise_seeds: int = 5
    studies: tuple[str, ...] = ()
    """Extra studies run by default (``--studies``)."""
    study_sizes: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    """Per study, the arguments passed to it (field names of its command line; the rest keep the
    study's own defaults)."""


PRESETS: dict[str, Preset] = {
    # Sized by measurement on the shared 2-core CPU (README "Reproducing the paper"): the from-scratch
    # agents get what fits, the BC agents start from a cloned PD expert and need few online episodes.
    "quick": Preset(
        description="all five algorithms x 4 seeds in under 10 minutes on 2 CPU cores (compilation "
                    "included); observation-only PD controller as the BC expert",
        episodes={"ddpg": 1024, "td3": 1024, "td3_lstm": 256, "td3_bc": 256, "td3_lstm_bc": 128},
        train={"chunk_rounds": 8},
        expert="pd",
    ),
    # The paper: 1000 episodes x 4 seeds per algorithm, dt 0.1, 200 steps; 8 envs side by side
    # (125 rounds), one gradient update per environment transition (200 per episode), a replay
    # buffer of 64 000 transitions; the expert from the trained TD3 / TD3-LSTM policies.
    "paper": Preset(
        description="the paper's protocol: 1000 episodes x 4 seeds per algorithm, dt 0.1, 200 steps, "
                    "expert data from the trained TD3 and TD3-LSTM policies",
        episodes={a: 1000 for a in PIPELINE_ORDER},
        train={"num_envs": 8, "updates_per_step": 8, "buffer_steps": 8000, "chunk_rounds": 5},
        expert="trained", expert_episodes=64, noise_seeds=10,
        studies=STUDIES,  # at the studies' own (README) sizes
    ),
    # Tiny, for the tests: every stage runs, nothing learns much.
    "smoke": Preset(
        description="tiny end-to-end run for the tests (well under a minute of training)",
        episodes={a: 8 for a in PIPELINE_ORDER}, seeds=2,
        train={"num_envs": 4, "batch_size": 32, "bc_batch_size": 32, "buffer_steps": 400,
               "warmup_steps": 16, "actor_freeze_steps": 16, "actor_hidden": (16,),
               "critic_hidden": (16,), "lstm_size": 8, "bc_steps": 20, "chunk_rounds": 2},
        per_algorithm={"td3_lstm": {"window": 4}, "td3_lstm_bc": {"window": 4}},
        expert="pd", expert_episodes=4, noise_seeds=2,
        # Not run by default; with --studies, each at a size that runs in well under a minute.
        study_sizes={
            "general_tracker": {"seeds": 2, "episodes": 32, "bc_steps": 20, "bc_batch_size": 32,
                                "lstm_size": 8, "actor_hidden": [16], "expert_episodes": 2,
                                "references": ["spiral/test", "spiral/default"]},
            "ablation": {"seeds": 2, "episodes": 8, "num_envs": 4, "experts": ["pd"], "bc_steps": 20,
                         "batch_size": 32, "bc_batch_size": 32, "lstm_size": 8, "actor_hidden": [16],
                         "critic_hidden": [16], "expert_episodes": 4, "noise_episodes": 2},
        },
    ),
}


# -- flags ----------------------------------------------------------------------------------------
def _train_overrides():
    hints = typing.get_type_hints(TrainConfig)
    defaults = TrainConfig(algorithm="td3")
    fields = []
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("algorithm", "episodes", "env"):
            continue
        fields.append((f.name, Annotated[Optional[hints[f.name]], tyro.conf.arg(
            help=f"TrainConfig.{f.name} for every algorithm (default: the preset's, else "
                 f"{getattr(defaults, f.name)!r}; see python -m experiments.train --help)")],
            dataclasses.field(default=None)))
    return dataclasses.make_dataclass("TrainOverrides", fields, kw_only=True)


TrainOverrides = _train_overrides()
AlgorithmName = Literal[ALGORITHMS]  # type: ignore[valid-type]
StudyName = Literal[STUDIES]  # type: ignore[valid-type]


@dataclasses.dataclass(kw_only=True)
class Options:
    """Reproduce the paper's Tables 2–7 and Figures 1–11 (train, build the expert, evaluate, report)."""

    preset: Annotated[Literal["quick", "paper", "smoke"], tyro.conf.arg(
        help="quick: 5 algorithms x 4 seeds in < 10 min on 2 cores, PD expert; paper: 1000 episodes x "
             "4 seeds, trained-policy expert (hours); smoke: tiny, for tests")] = "quick"
    out: Annotated[Optional[Path], tyro.conf.arg(help="run directory (default runs/<preset>)")] = None
    algorithms: Annotated[Optional[tuple[AlgorithmName, ...]], tyro.conf.arg(
        help="algorithms to train and report (default: all five)")] = None
    seeds: Annotated[Optional[int], tyro.conf.arg(help="seeds per algorithm (0 … n-1)")] = None
    episodes: Annotated[Optional[int], tyro.conf.arg(
        help="training episodes per seed for every algorithm (rounded up to a multiple of num_envs); "
             "default: the preset's per-algorithm numbers")] = None
    expert: Annotated[Optional[str], tyro.conf.arg(
        help="BC expert: 'pd' (observation-only PD controller), 'trained' (the trained TD3 and "
             "TD3-LSTM policies; trains them if needed) or the path of a saved dataset "
             "(default: the preset's: quick/smoke pd, paper trained)")] = None
    expert_policies: Annotated[Literal["best", "all"], tyro.conf.arg(
        help="--expert trained: the best seed of each of TD3/TD3-LSTM (by training-task position "
             "MAE) or all their seeds")] = "best"
    expert_episodes: Annotated[Optional[int], tyro.conf.arg(
        help="expert episodes collected (half from rest, half from random starts)")] = None
    expert_noise: Annotated[Optional[float], tyro.conf.arg(
        help="std of the Gaussian execution noise of the expert rollouts (m/s²); labels stay clean")] = None
    expert_seed: Annotated[int, tyro.conf.arg(help="key of the expert collection")] = 0
    noise_seeds: Annotated[Optional[int], tyro.conf.arg(
        help="Experiment 3: noise episodes averaged per policy (keys 0 … n-1)")] = None
    disturbance: Annotated[float, tyro.conf.arg(help="Experiment 3: action noise σ")] = 0.5
    studies: Annotated[Optional[tuple[StudyName, ...]], tyro.conf.arg(
        help="extra studies run after the paper's experiments, each into DIR/<study>/ and as its own "
             "section of report.md: general_tracker (issue 5), ablation (issue 7); '--studies' alone "
             "runs none (default: the preset's: quick/smoke none, paper both; smoke runs them at tiny "
             "sizes, the others at the studies' own)")] = None
    generalisation_dt: Annotated[float, tyro.conf.arg(help="Experiment 4: step length, s")] = 0.05
    resume: Annotated[bool, tyro.conf.arg(
        help="skip finished stages and continue interrupted trainings (--no-resume redoes all)")] = True
    progress: Annotated[bool, tyro.conf.arg(help="progress bars")] = True
    figures: Annotated[bool, tyro.conf.arg(help="write the PNG figures")] = True
    train: Annotated[TrainOverrides, tyro.conf.arg(help="TrainConfig fields for every algorithm")] = \
        dataclasses.field(default_factory=TrainOverrides)
    env: Annotated[EnvOverrides, tyro.conf.arg(help="fields of the training task (EnvConfig)")] = \
        dataclasses.field(default_factory=EnvOverrides)


class UsageError(ValueError):
    pass


# -- the plan -------------------------------------------------------------------------------------
@dataclasses.dataclass
class Plan:
    name: str
    preset: str
    out: Path
    algorithms: tuple[str, ...]           # reported
    trained: tuple[str, ...]              # trained (reported + expert sources), pipeline order
    seeds: tuple[int, ...]
    configs: dict[str, TrainConfig]
    train_env: EnvConfig
    expert: dict | None                   # None: no BC agent
    conditions: list[Condition]
    notes: list[str]
    command: str
    studies: dict[str, dict] = dataclasses.field(default_factory=dict)  # name -> resolved arguments

    def config_dict(self) -> dict:
        return {"format_version": FORMAT_VERSION, "name": self.name, "preset": self.preset,
                "algorithms": list(self.algorithms), "trained_algorithms": list(self.trained),
                "seeds": list(self.seeds), "train_env": self.train_env.to_dict(),
                "train_configs": {a: self.configs[a].to_dict() for a in self.trained},
                "expert": self.expert, "conditions": [c.to_dict() for c in self.conditions]}


def make_plan(options: Options, argv: list[str] | None = None) -> Plan:
    preset = PRESETS[options.preset]
    notes: list[str] = []
    reported = algorithms.ordered(options.algorithms or PIPELINE_ORDER)
    seeds = options.seeds if options.seeds is not None else preset.seeds
    if seeds < 1:
        raise UsageError(f"--seeds = {seeds} is invalid: allowed an integer >= 1")
    expert_spec = options.expert or preset.expert
    uses_bc = any(a.endswith("_bc") for a in reported)
    if uses_bc and expert_spec not in ("pd", "trained") and not Path(expert_spec).is_file():
        raise UsageError(f"--expert {expert_spec!r}: no such file (use 'pd', 'trained' or the path of a "
                         "dataset saved by uavjax.experts.save)")
    trained = set(reported)
    if uses_bc and expert_spec == "trained":
        extra = [a for a in EXPERT_SOURCES if a not in trained]
        if extra:
            notes.append(f"--expert trained: also training {', '.join(extra)} (the expert's source), "
                         "not reported")
        trained |= set(EXPERT_SOURCES)
    trained_order = tuple(a for a in PIPELINE_ORDER if a in trained)

    env_fields = dict(preset.env)
    env_fields.update({k: v for k, v in dataclasses.asdict(options.env).items() if v is not None})
    if options.env.trajectory_params is not None:
        env_fields["trajectory_params"] = parse_trajectory_params(options.env.trajectory_params)
    train_env = EnvConfig(**env_fields)
    # Flags override the preset's shared and per-algorithm fields.
    flags = {k: v for k, v in dataclasses.asdict(options.train).items() if v is not None}
    configs = {}
    for alg in trained_order:
        fields = {**preset.train, **preset.per_algorithm.get(alg, {}), **flags}
        num_envs = fields.get("num_envs", TrainConfig.num_envs)
        episodes = options.episodes if options.episodes is not None else preset.episodes[alg]
        if episodes < 1:
            raise UsageError(f"--episodes = {episodes} is invalid: allowed an integer >= 1")
        # An invalid num_envs is left to TrainConfig, which names the field and the allowed range.
        if isinstance(num_envs, int) and num_envs >= 1 and episodes % num_envs:
            rounded = math.ceil(episodes / num_envs) * num_envs
            notes.append(f"{alg}: {episodes} episodes is not a multiple of num_envs = {num_envs}; "
                         f"training {rounded}")
            episodes = rounded
        config = TrainConfig(algorithm=alg, env=train_env, episodes=episodes, **fields)
        if config.rounds % config.chunk_rounds:
            notes.append(f"{alg}: chunk_rounds {config.chunk_rounds} does not divide its "
                         f"{config.rounds} rounds; using {config.rounds_per_chunk}")
            config = config.replace(chunk_rounds=config.rounds_per_chunk)
        configs[alg] = config

    expert = None
    if uses_bc:
        n = options.expert_episodes if options.expert_episodes is not None else preset.expert_episodes
        noise = options.expert_noise if options.expert_noise is not None else preset.expert_noise
        if n < 2 and expert_spec in ("pd", "trained"):
            raise UsageError(f"--expert-episodes = {n} is invalid: allowed an integer >= 2")
        if not noise >= 0:
            raise UsageError(f"--expert-noise = {noise} is invalid: allowed a number >= 0")
        expert = {"spec": expert_spec, "episodes": n, "execution_noise_std": float(noise),
                  "seed": options.expert_seed, "policies": options.expert_policies}
        if expert_spec not in ("pd", "trained"):
            expert = {"spec": "file", "path": str(Path(expert_spec).resolve()),
                      "sha256": file_digest(expert_spec)}
    noise_seeds = options.noise_seeds if options.noise_seeds is not None else preset.noise_seeds
    if noise_seeds < 1:
        raise UsageError(f"--noise-seeds = {noise_seeds} is invalid: allowed an integer >= 1")
    if not options.disturbance > 0:
        raise UsageError(f"--disturbance = {options.disturbance} is invalid: allowed a number > 0")
    if not options.generalisation_dt > 0:
        raise UsageError(f"--generalisation-dt = {options.generalisation_dt} is invalid: allowed > 0")
    conditions = paper_conditions(train_env, options.disturbance, noise_seeds, options.generalisation_dt)
    out = options.out if options.out is not None else Path("runs") / options.preset
    command = "python -m experiments.sweep" + ("" if not argv else " " + shlex.join(argv))
    names = options.studies if options.studies is not None else preset.studies
    studies = {name: studies_registry.resolve(name, preset.study_sizes.get(name, {}))
               for name in dict.fromkeys(names)}
    return Plan(name=out.name, preset=options.preset, out=out, algorithms=reported,
                trained=trained_order, seeds=tuple(range(seeds)), configs=configs, train_env=train_env,
                expert=expert, conditions=conditions, notes=notes, command=command, studies=studies)


# -- helpers --------------------------------------------------------------------------------------
def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def _normal_train_config(d: dict) -> dict:
    """A stored TrainConfig dict as the current code writes it (fields added since take their
    defaults); raises if it no longer fits."""
    return _jsonable(TrainConfig.from_dict(d).to_dict())


def _normal_config(d: dict) -> dict:
    """A stored ``config.json`` as the current code writes it."""
    return {**d, "train_env": EnvConfig.from_dict(d["train_env"]).to_dict(),
            "train_configs": {a: _normal_train_config(c) for a, c in d["train_configs"].items()},
            "conditions": [normal_condition(c) for c in d["conditions"]]}


def _same(old: dict | None, current: dict, normalise) -> bool:
    if not isinstance(old, dict):
        return False
    try:
        return _jsonable(normalise(old)) == _jsonable(current)
    except (KeyError, TypeError, ValueError):
        return False


class Stages:
    """Numbered stage lines on stdout."""

    def __init__(self, total: int):
        self.total, self.n, self.t0 = total, 0, time.perf_counter()

    def start(self, text: str) -> None:
        self.n += 1
        print(f"[sweep {self.n}/{self.total} +{time.perf_counter() - self.t0:5.0f}s] {text}", flush=True)

    @staticmethod
    def info(text: str) -> None:
        print(f"    {text}", flush=True)


# -- stages ---------------------------------------------------------------------------------------
def _train_marker(plan: Plan, alg: str) -> Path:
    return plan.out / alg / "sweep_done.json"


def train_stage(plan: Plan, alg: str, expert, expert_sha: str | None, resume: bool, progress: bool,
                stages: Stages) -> dict:
    from uavjax.runner import run_training

    config = plan.configs[alg]
    inputs = _jsonable({"config": config.to_dict(), "seeds": list(plan.seeds), "expert_sha256": expert_sha})
    digest = json_digest(inputs)
    marker_path = _train_marker(plan, alg)
    marker = read_json(marker_path) if resume else None
    what = (f"train {algorithms.label(alg)}: {len(plan.seeds)} seed(s) x {config.episodes} episodes "
            f"({config.rounds} rounds of {config.num_envs} envs"
            + (f", after {config.bc_steps} behaviour-cloning steps" if config.uses_bc else "") + ")")
    same = marker is not None and _same(
        marker.get("inputs"), inputs, lambda d: {**d, "config": _normal_train_config(d["config"])})
    if same and all(
            (plan.out / alg / f"seed_{s}" / "policy" / "policy.json").exists() for s in plan.seeds):
        stages.start(what + " — done already, skipped")
        return marker
    stages.start(what)
    t = time.perf_counter()
    result = run_training(config, list(plan.seeds), plan.out, expert=expert, resume=resume,
                          progress=progress, overwrite=not resume)
    if not result.complete:
        raise RuntimeError(f"{alg}: training stopped after chunk {result.chunks_done}")
    import numpy as np

    maes = [m["evaluation"]["position"]["mae"]["overall"] for m in result.metrics]
    final_returns = [m["training"]["final_return_mean"] for m in result.metrics]
    marker = {"digest": digest, "inputs": inputs, "algorithm": alg, "episodes": config.episodes,
              "seeds": list(plan.seeds),
              "train_task_position_mae": maes, "final_return_mean": final_returns,
              "compile_seconds": result.compile_seconds, "run_seconds": result.run_seconds,
              "checkpoint_seconds": result.checkpoint_seconds, "wall_seconds": time.perf_counter() - t,
              "resumed_from_chunk": result.resumed_from, "expert_sha256": expert_sha}
    write_json(marker_path, marker)
    stages.info(f"{algorithms.label(alg)}: training-task position MAE per seed "
                + ", ".join(fmt(v) for v in maes) + f" (mean {fmt(float(np.mean(maes)))}); "
                f"wall {marker['wall_seconds']:.0f} s")
    return marker


def _expert_policies(plan: Plan, markers: dict[str, dict], which: str) -> list[tuple[str, int]]:
    out = []
    for alg in EXPERT_SOURCES:
        maes = markers[alg]["train_task_position_mae"]
        if which == "all":
            out += [(alg, s) for s in plan.seeds]
        else:
            best = min(range(len(maes)), key=lambda i: maes[i])
            out.append((alg, plan.seeds[best]))
    return out


def expert_stage(plan: Plan, markers: dict[str, dict], resume: bool, stages: Stages):
    """The BC expert dataset (built by :func:`uavjax.experts.build`, or reused when its metadata
    matches), saved as ``DIR/expert/expert.npz``."""
    from uavjax import experts

    spec = plan.expert
    path = plan.out / "expert" / "expert.npz"
    if spec["spec"] == "file":
        wanted = {"sweep_source": f"file {spec['path']}", "sweep_file_sha256": spec["sha256"]}
    else:
        sources = (["pd_controller(mode='observation')"] if spec["spec"] == "pd" else
                   [f"{alg}/seed_{s}" for alg, s in _expert_policies(plan, markers, spec["policies"])])
        policy_digests = {src: file_digest(plan.out / src / "policy" / "policy.json")
                          for src in sources if spec["spec"] == "trained"}
        wanted = {"sweep_source": spec["spec"], "sweep_sources": sources,
                  "sweep_policy_digests": policy_digests, "sweep_env": plan.train_env.to_dict(),
                  "sweep_episodes": spec["episodes"], "sweep_seed": spec["seed"],
                  "sweep_execution_noise_std": spec["execution_noise_std"]}
    dataset = experts.find(path, wanted) if resume else None
    if dataset is not None:
        stages.start(f"expert dataset: {dataset.metadata.get('description', spec)} — done already, "
                     f"reusing {path}")
        return dataset
    if spec["spec"] == "file":
        stages.start(f"expert dataset: loading {spec['path']}")
        dataset = experts.load(spec["path"])
        description = (f"the dataset {spec['path']} ({dataset.num_episodes} episodes, "
                       f"metadata {json.dumps(dataset.metadata)[:200]})")
        dataset = experts.ExpertDataset(dataset.observations, dataset.actions,
                                        {**dataset.metadata, **wanted, "description": description})
        dataset, _ = experts.load_or_build(path, wanted, lambda: dataset, reuse=False)
    else:
        n, noise = spec["episodes"], spec["execution_noise_std"]
        if spec["spec"] == "pd":
            who, sources_ = "the observation-only PD controller", [experts.pd_expert(plan.train_env)]
        else:
            who = "the trained policies " + ", ".join(wanted["sweep_sources"])
            sources_ = [experts.from_policy(plan.out / src / "policy", src) for src in wanted["sweep_sources"]]
        stages.start(f"expert dataset: {experts.describe(who, n, len(sources_), noise)}")
        dataset, _ = experts.load_or_build(path, wanted, lambda: experts.build(
            plan.train_env, sources_, n, execution_noise_std=noise, seed=spec["seed"], description=who,
            metadata=wanted), reuse=False)
    stages.info(f"saved {dataset.num_episodes} episodes x {dataset.observations.shape[1]} steps to {path}")
    return dataset


def _training_summary(plan: Plan, markers: dict[str, dict]) -> dict:
    import numpy as np

    out = {}
    for alg in plan.algorithms:
        m = markers[alg]
        r, e = np.asarray(m["final_return_mean"]), np.asarray(m["train_task_position_mae"])
        ddof = 1 if len(r) > 1 else 0
        out[alg] = {"episodes": m["episodes"], "seeds": m["seeds"],
                    "final_return_mean": float(r.mean()), "final_return_std": float(r.std(ddof=ddof)),
                    "final_return_per_seed": m["final_return_mean"],
                    "train_task_position_mae_mean": float(e.mean()),
                    "train_task_position_mae_std": float(e.std(ddof=ddof)),
                    "train_task_position_mae_per_seed": m["train_task_position_mae"],
                    "compile_seconds": m["compile_seconds"], "run_seconds": m["run_seconds"],
                    "wall_seconds": m["wall_seconds"],
                    "config": plan.configs[alg].to_dict()}
    return out


def report_stage(plan: Plan, markers: dict, expert_meta: dict | None, cond_results: dict,
                 resume: bool, figures: bool, stages: Stages) -> dict:
    digest = json_digest({"config": plan.config_dict(),
                      "training": {a: markers[a]["digest"] for a in plan.algorithms},
                      "expert": (expert_meta or {}).get("sha256"),
                      "conditions": {k: v["inputs_digest"] for k, v in cond_results.items()},
                      "figures": figures})
    metrics_path, report_path = plan.out / "metrics.json", plan.out / "report.md"
    old = read_json(metrics_path) if resume else None
    figure_paths = [plan.out / "figures" / name for name in report.FIGURES] if figures else []
    if (old and old.get("inputs_digest") == digest and report_path.exists()
            and all(p.exists() for p in figure_paths)):
        stages.start(f"metrics, figures and report — done already ({report_path})")
        return old
    stages.start("metrics.json, figures 1–11 and report.md")
    metrics = {
        "format_version": FORMAT_VERSION,
        "inputs_digest": digest,
        "run": {"name": plan.name, "preset": plan.preset, "command": plan.command,
                "algorithms": list(plan.algorithms), "seeds": list(plan.seeds),
                "integrator": plan.train_env.integrator, "train_env": plan.train_env.to_dict(),
                "notes": plan.notes},
        "training": _training_summary(plan, markers),
        "expert": {"description": (expert_meta or {}).get("description", "none (no BC agent)"),
                   **({"metadata": expert_meta} if expert_meta else {})},
        "conditions": cond_results,
        "exp4": plan.conditions[2].name,
        "paper": report.load_paper_tables(),
        "statistics": "mean and sample standard deviation (ddof 1) over the training seeds; under "
                      "action noise each seed's figure is the mean over the noise episodes",
        "rounding": "4 decimals, Python format(value, '.4f')",
    }
    write_json(metrics_path, metrics)
    loaded = json.loads(metrics_path.read_text())
    if figures:
        episodes = {name: load_episodes(plan.out / "eval" / name) for name in cond_results}
        report.sweep_figures(plan.out, loaded, episodes)
    atomic_write(report_path, report.render_report(loaded))
    stages.info(f"wrote {metrics_path}, {report_path}" + (f" and {len(figure_paths)} figures in "
                                                           f"{plan.out / 'figures'}" if figures else ""))
    return loaded


def _study_marker(plan: Plan, name: str) -> Path:
    return plan.out / name / "sweep_study.json"


def _check_studies(plan: Plan, resume: bool) -> None:
    """Refuse a study whose directory holds one run with other arguments (before anything runs)."""
    if not resume:
        return
    for name, args in plan.studies.items():
        path = _study_marker(plan, name)
        old = read_json(path)
        if old is None:
            continue
        old_args = old.get("args") if isinstance(old.get("args"), dict) else {}
        if _jsonable(old_args) != _jsonable(args):
            keys = sorted(k for k in set(old_args) | set(args) if old_args.get(k) != args.get(k))
            raise UsageError(f"{path} holds another configuration of the {name} study (differs in "
                             f"{keys}): use another --out, or --no-resume to redo everything in this "
                             "directory")


def study_stage(plan: Plan, name: str, resume: bool, stages: Stages) -> dict:
    """Run study ``name`` into ``DIR/<name>/`` (skipped when its marker says it ran with these
    arguments and its output is the one it wrote); returns its loaded result JSON."""
    module = studies_registry.get(name)
    args = plan.studies[name]
    out = plan.out / name
    output = out / studies_registry.output_file(name)
    marker_path = _study_marker(plan, name)
    digest = json_digest({"study": name, "args": args})
    marker = read_json(marker_path) if resume else None
    parsed = studies_registry.args_from_dict(module.Args, args)
    what = module.describe(parsed)
    if (marker is not None and marker.get("done") and marker.get("digest") == digest
            and output.exists() and marker.get("output_sha256") == file_digest(output)):
        stages.start(what + " — done already, skipped")
        return json.loads(output.read_text())
    stages.start(what)
    started = {"study": name, "digest": digest, "args": args, "done": False}
    write_json(marker_path, started)
    t = time.perf_counter()
    module.run(parsed, out, resume=resume, overwrite=not resume, log=Stages.info)
    if not output.exists():
        raise RuntimeError(f"study {name} wrote no {output}")
    write_json(marker_path, {**started, "done": True, "output": output.name,
                             "output_sha256": file_digest(output),
                             "wall_seconds": time.perf_counter() - t})
    stages.info(f"{name}: wrote {output} in {time.perf_counter() - t:.0f} s")
    return json.loads(output.read_text())


def studies_report_stage(plan: Plan, metrics: dict, results: dict[str, dict], stages: Stages) -> None:
    """``report.md`` as the paper's report followed by one section per study of this plan (rendered
    from the studies' JSON). Written only when it differs, so a rerun touches nothing."""
    path = plan.out / "report.md"
    text = report.render_report(metrics, studies_registry.sections(results))
    old = path.read_text() if path.exists() else None
    what = f"report.md: sections of {', '.join(results)}" if results else None
    if old == text:
        if what:
            stages.start(what + " — done already")
        return
    if what:
        stages.start(what)
    atomic_write(path, text)
    if what:
        stages.info(f"wrote {path}")


# -- main -----------------------------------------------------------------------------------------
def _check_config(plan: Plan, resume: bool) -> None:
    path = plan.out / "config.json"
    current = _jsonable(plan.config_dict())
    old = read_json(path)
    same = old is not None and _same(old, current, _normal_config)
    if resume and old is not None and not same:
        keys = sorted(k for k in set(old) | set(current) if old.get(k) != current.get(k))
        raise UsageError(f"{path} holds another configuration (differs in {keys}): use another --out, "
                         "or --no-resume to redo everything in this directory")
    if not same:
        write_json(path, current)


def run_sweep(plan: Plan, *, resume: bool = True, progress: bool = True, figures: bool = True) -> dict:
    """Run every stage of ``plan`` (skipping finished ones); returns the loaded ``metrics.json``."""
    from uavjax.checkpoint import expert_digest

    t0 = time.perf_counter()
    bc = [a for a in plan.trained if a.endswith("_bc")]
    first = [a for a in plan.trained if not a.endswith("_bc")]
    stages = Stages(len(plan.trained) + (1 if bc else 0) + len(plan.conditions) + 1
                    + (len(plan.studies) + 1 if plan.studies else 0))
    print(f"sweep '{plan.name}' (preset {plan.preset}) in {plan.out}: "
          + ", ".join(f"{algorithms.label(a)} {plan.configs[a].episodes} ep" for a in plan.trained)
          + f", {len(plan.seeds)} seed(s)"
          + (f"; then the studies {', '.join(plan.studies)}" if plan.studies else ""), flush=True)
    for note in plan.notes:
        print(f"note: {note}", flush=True)
    _check_config(plan, resume)
    _check_studies(plan, resume)
    markers: dict[str, dict] = {}
    for alg in first:
        markers[alg] = train_stage(plan, alg, None, None, resume, progress, stages)
    expert_meta = None
    if bc:
        dataset = expert_stage(plan, markers, resume, stages)
        sha = expert_digest(dataset)
        expert_meta = {**dataset.metadata, "sha256": sha, "num_episodes": dataset.num_episodes,
                       "path": str(plan.out / "expert" / "expert.npz")}
        for alg in bc:
            markers[alg] = train_stage(plan, alg, dataset, sha, resume, progress, stages)
    cond_results = {}
    for cond in plan.conditions:
        stages.start(f"evaluate: {cond.label}")
        result, _ = evaluate_condition(plan.out, cond, plan.algorithms, force=not resume,
                                       log=Stages.info)
        cond_results[cond.name] = result
    metrics = report_stage(plan, markers, expert_meta, cond_results, resume, figures, stages)
    studies = {name: study_stage(plan, name, resume, stages) for name in plan.studies}
    studies_report_stage(plan, metrics, studies, stages)
    print(report.summary_table(metrics), flush=True)
    print(f"sweep '{plan.name}' done in {time.perf_counter() - t0:.0f} s: {plan.out / 'report.md'}",
          flush=True)
    return metrics


def check_out_dir(out: Path) -> None:
    """Refuse, before anything runs, an ``--out`` that cannot become a writable directory: an existing
    file, a path under a file, or a directory (or first existing ancestor) without write access."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"--out {path}: {probe} is a file, so no directory can be made below it")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"--out {path}: {probe} is not writable")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from experiments.cli import parse

    options = parse(Options, argv, prog="python -m experiments.sweep", description=__doc__.split("\n\n")[0])
    from uavjax.checkpoint import CheckpointError, ConfigMismatchError
    from uavjax.runner import NonFiniteError, OutputError

    try:
        plan = make_plan(options, argv)
        check_out_dir(plan.out)
        run_sweep(plan, resume=options.resume, progress=options.progress, figures=options.figures)
    except ConfigMismatchError as e:
        print(f"error: {one_line(e)} (use another --out, or --no-resume)", file=sys.stderr)
        return 2
    except (NonFiniteError, CheckpointError, OutputError, OSError, RuntimeError) as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 1
    except (ConfigError, UsageError, ValueError) as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
