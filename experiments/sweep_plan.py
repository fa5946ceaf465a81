"""The plan of a sweep: the presets, and the configurations, expert and conditions that flags and
a preset resolve to (nothing runs here; :mod:`experiments.sweep_stages` runs a plan)."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
from pathlib import Path
from typing import Any

from experiments import studies as studies_registry
from experiments.cli import given
from uavjax import algorithms
from uavjax import presets
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import UsageError
from uavjax.experts import CONTROLLER_EXPERTS
from uavjax.io import file_digest, read_json, write_json
from uavjax.suite import Condition, normal_condition, paper_conditions

PIPELINE_ORDER: tuple[str, ...] = ("ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc")
"""The paper's order of training (Section 4.3): the agents from scratch, the expert, the BC agents."""
EXPERT_SOURCES: tuple[str, ...] = ("td3", "td3_lstm")
FORMAT_VERSION = 1


def _pipeline_position(name: str) -> tuple:
    """Training order: agents from scratch before the expert before the BC agents; a variant after
    its base."""
    entry = algorithms.get(name)
    return entry.clones_expert, PIPELINE_ORDER.index(entry.base), name != entry.base, name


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
    # Sized by measurement on the shared 2-core CPU (docs/learning.md): the from-scratch
    # agents get what fits, the BC agents start from a cloned PD expert and need few online episodes.
    "quick": Preset(
        description="all five algorithms x 4 seeds in under 10 minutes on 2 CPU cores (compilation "
                    "included); observation-only PD controller as the BC expert",
        # The from-scratch agents at their experiments.train defaults (the preset converges
        # there); the BC agents start from a cloned PD expert, which the Q-filtered online phase
        # keeps: TD3-LSTM-BC (4 seeds) ends at 0.0401-0.0404 after 3200 episodes (measured). From a
        # trained TD3 expert (0.0427, --expert trained) it needs more to pass it: 0.0415-0.0423 at
        # 3200, 0.0414-0.0418 at 4800, 0.0410-0.0414 at 5600; 4800 keeps the sweep under 10 minutes.
        # TD3-BC needs its default 4800 (0.0409-0.0414 at 2400, 0.0403-0.0409 at 4000, 0.0399-0.0405
        # at 4800).
        episodes={**{name: presets.preset_fields(name)["episodes"] for name in ("ddpg", "td3", "td3_lstm")},
                  "td3_bc": 4800, "td3_lstm_bc": 4800},
        expert="pd",
    ),
    # The paper: 1000 episodes x 4 seeds per algorithm, dt 0.1, 200 steps; 8 envs side by side
    # (125 rounds), one gradient update per environment transition (200 per episode), a replay
    # buffer of 64 000 transitions; the expert from the trained TD3 / TD3-LSTM policies.
    "protocol": Preset(
        description="the paper's protocol: 1000 episodes x 4 seeds per algorithm, dt 0.1, 200 steps, "
                    "expert data from the trained TD3 and TD3-LSTM policies",
        episodes={a: 1000 for a in PIPELINE_ORDER},
        train={"num_envs": 8, "updates_per_step": 8, "buffer_steps": 8000, "chunk_rounds": 5},
        expert="trained", expert_episodes=64, noise_seeds=10,
        studies=tuple(studies_registry.REGISTRY),  # at the studies' own sizes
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
                         "methods": ["bc_only", "bc_td3bc", "bc_qfilter"],
                         "batch_size": 32, "bc_batch_size": 32, "lstm_size": 8, "actor_hidden": [16],
                         "critic_hidden": [16], "expert_episodes": 4, "noise_episodes": 2},
            "learner": {"seeds": 2, "episodes": 64, "episode_steps": 10, "warmup_steps": 16,
                        "actor_freeze_steps": 16, "actor_lr_ramp_steps": 16, "batch_size": 32,
                        "actor_hidden": [16], "critic_hidden": [16], "env_scale": 8,
                        "rows": ["preset", "no_value_transform", "published", "envs_256"]},
            "quadrotor": {"seeds": 2, "algorithms": ["td3_bc", "td3"], "vehicles": ["nominal"],
                          "bc_episodes": 8, "scratch_episodes": 8, "num_envs": 4, "episode_steps": 20,
                          "bc_steps": 20, "expert_episodes": 2, "eval_episodes": 2, "eval_steps": 50,
                          "warmup_steps": 8, "batch_size": 16, "actor_hidden": [16], "critic_hidden": [16]},
        },
    ),
}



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
    grid: Any = None                      # a uavjax.grid.Grid trained per algorithm (best point reported)

    def config_dict(self) -> dict:
        d = {"format_version": FORMAT_VERSION, "name": self.name, "preset": self.preset,
             "algorithms": list(self.algorithms), "trained_algorithms": list(self.trained),
             "seeds": list(self.seeds), "train_env": self.train_env.to_dict(),
             "train_configs": {a: self.configs[a].to_dict() for a in self.trained},
             "expert": self.expert, "conditions": [c.to_dict() for c in self.conditions]}
        if self.grid is not None:
            d["grid"] = self.grid.to_json()
        return d


def make_plan(options, argv: list[str] | None = None) -> Plan:
    """The :class:`Plan` of the parsed flags (``options``: :class:`experiments.sweep.Options`):
    the preset, overridden by every flag given; :class:`UsageError` for a bad value."""
    preset = PRESETS[options.preset]
    notes: list[str] = []
    reported = algorithms.ordered(options.algorithms or PIPELINE_ORDER)
    seeds = options.seeds if options.seeds is not None else preset.seeds
    if seeds < 1:
        raise UsageError(f"--seeds = {seeds} is invalid: allowed an integer >= 1")
    expert_spec = options.expert or preset.expert
    uses_bc = any(algorithms.get(a).clones_expert for a in reported)
    named = (*CONTROLLER_EXPERTS, "trained")
    if uses_bc and expert_spec not in named and not Path(expert_spec).is_file():
        raise UsageError(f"--expert {expert_spec!r}: no such file (use one of {', '.join(named)} or the "
                         "path of a dataset saved by uavjax.experts.save)")
    trained = set(reported)
    if uses_bc and expert_spec == "trained":
        extra = [a for a in EXPERT_SOURCES if a not in trained]
        if extra:
            notes.append(f"--expert trained: also training {', '.join(extra)} (the expert's source), "
                         "not reported")
        trained |= set(EXPERT_SOURCES)
    trained_order = tuple(sorted(trained, key=_pipeline_position))

    train_env = EnvConfig(**{**preset.env, **given(options.env)})
    # Flags override the preset's shared and per-algorithm fields.
    flags = given(options.train, "--")
    configs = {}
    for alg in trained_order:
        entry = algorithms.get(alg)  # a variant takes its base's preset settings
        fields = {**preset.train, **preset.per_algorithm.get(entry.base, {}),
                  **preset.per_algorithm.get(alg, {}), **flags}
        base = presets.preset_fields(entry.base)
        for name in options.overlay:
            base.update(presets.overlay_fields(name, entry.base))
        num_envs = {**base, **fields, **entry.overrides}["num_envs"]
        episodes = (options.episodes if options.episodes is not None
                    else preset.episodes.get(alg, preset.episodes[entry.base]))
        if episodes < 1:
            raise UsageError(f"--episodes = {episodes} is invalid: allowed an integer >= 1")
        # An invalid num_envs is left to TrainConfig, which names the field and the allowed range.
        if isinstance(num_envs, int) and num_envs >= 1 and episodes % num_envs:
            rounded = math.ceil(episodes / num_envs) * num_envs
            notes.append(f"{alg}: {episodes} episodes is not a multiple of num_envs = {num_envs}; "
                         f"training {rounded}")
            episodes = rounded
        config = entry.config(env=train_env, overlays=options.overlay, episodes=episodes, **fields)
        if config.rounds % config.chunk_rounds:
            notes.append(f"{alg}: chunk_rounds {config.chunk_rounds} does not divide its "
                         f"{config.rounds} rounds; using {config.rounds_per_chunk}")
            config = config.replace(chunk_rounds=config.rounds_per_chunk)
        configs[alg] = config

    expert = None
    if uses_bc:
        n = options.expert_episodes if options.expert_episodes is not None else preset.expert_episodes
        noise = options.expert_noise if options.expert_noise is not None else preset.expert_noise
        if n < 2 and expert_spec in named:
            raise UsageError(f"--expert-episodes = {n} is invalid: allowed an integer >= 2")
        if not noise >= 0:
            raise UsageError(f"--expert-noise = {noise} is invalid: allowed a number >= 0")
        expert = {"spec": expert_spec, "episodes": n, "execution_noise_std": float(noise),
                  "seed": options.expert_seed, "policies": options.expert_policies}
        if expert_spec not in named:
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
    grid = None
    if getattr(options, "grid", ()):
        from uavjax.grid import Grid

        try:
            grid = Grid.parse(options.grid)
            for config in configs.values():
                grid.configs(config)  # a bad point fails here, naming its field
        except ValueError as e:
            raise UsageError(f"--grid: {e}") from None
        notes.append(f"--grid: every algorithm trains the {len(grid)} points x {seeds} seeds in one "
                     "program; the best point (mean training-task position MAE) is the one reported")
    return Plan(name=out.name, preset=options.preset, out=out, algorithms=reported,
                trained=trained_order, seeds=tuple(range(seeds)), configs=configs, train_env=train_env,
                expert=expert, conditions=conditions, notes=notes, command=command, studies=studies,
                grid=grid)



# -- helpers --------------------------------------------------------------------------------------
def jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def normal_train_config(d: dict) -> dict:
    """A stored TrainConfig dict as the current code writes it (fields added since take their
    defaults); raises if it no longer fits."""
    return jsonable(TrainConfig.from_dict(d).to_dict())


def _normal_config(d: dict) -> dict:
    """A stored ``config.json`` as the current code writes it."""
    return {**d, "train_env": EnvConfig.from_dict(d["train_env"]).to_dict(),
            "train_configs": {a: normal_train_config(c) for a, c in d["train_configs"].items()},
            "conditions": [normal_condition(c) for c in d["conditions"]]}


def same_inputs(old: dict | None, current: dict, normalise) -> bool:
    if not isinstance(old, dict):
        return False
    try:
        return jsonable(normalise(old)) == jsonable(current)
    except (KeyError, TypeError, ValueError):
        return False


def check_config(plan: Plan, resume: bool) -> None:
    path = plan.out / "config.json"
    current = jsonable(plan.config_dict())
    old = read_json(path)
    same = old is not None and same_inputs(old, current, _normal_config)
    if resume and old is not None and not same:
        keys = sorted(k for k in set(old) | set(current) if old.get(k) != current.get(k))
        raise UsageError(f"{path} holds another configuration (differs in {keys}): use another --out, "
                         "or --no-resume to redo everything in this directory")
    if not same:
        write_json(path, current)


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



__all__ = ["EXPERT_SOURCES", "PIPELINE_ORDER", "PRESETS", "Plan", "Preset", "check_out_dir", "make_plan"]
