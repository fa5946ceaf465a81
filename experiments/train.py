"""Train one algorithm on several seeds: ``python -m experiments.train --algorithm td3_lstm_bc --seeds 4 --out DIR``.

Every :class:`~uavjax.config.TrainConfig` field is a flag (``--episodes 256 --num-envs 16``,
``--actor-hidden 64 64``, ``--env.dt 0.05``, ``--env.trajectory-params radius=3 speed=0.3``). Results,
checkpoints and the expert dataset go under ``--out`` (see :mod:`uavjax.runner`); an interrupted run
continues from its latest checkpoint when started again with the same flags.

Behaviour-cloning agents (``td3_bc``, ``td3_lstm_bc``) need expert data: ``--expert pd`` (the default for
them) collects it with the observation-only PD controller (:func:`uavjax.experts.build`: half the
episodes from rest, half from random starts, its actions executed with Gaussian noise of std
``--expert-noise``, each state labelled with the controller's clean action, DAgger-style), and saves
it as ``DIR/expert_pd.npz`` (reused by a later run with the same settings); ``--expert PATH`` loads a
dataset saved by :func:`uavjax.experts.save`.

An ``--out`` that holds a run of another config (or other seeds, or other expert data) is refused,
naming the differing fields, unless ``--overwrite`` is given; ``--no-resume`` starts this same run over.

Exit status: 0 done, 1 training failed (non-finite values, a failed write such as a full disk: the
last complete checkpoint is kept, rerun the same command to resume), 2 bad arguments (a bad flag or
config value, an unusable ``--out``, a damaged expert file, a run directory of another config). Every
error is one line ``error: ...`` on stderr, without a traceback.
"""
from __future__ import annotations

import dataclasses
import re
import sys
import typing
from pathlib import Path
from typing import Annotated, Any, Optional

import tyro

from uavjax.config import ALGORITHMS, BC_REGULARISATIONS, CRITIC_INPUTS, ConfigError, TrainConfig
from uavjax.envs.uav_env import INITIAL_STATES, EnvConfig
from experiments.cli import parse_trajectory_params

EXPERT_FILE = "expert_pd.npz"


# -- flags mirroring the configs (built from their fields, so they follow every change there) ----------
def _attribute_docs(cls) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Attributes`` block (``a, b, c:`` and ``a … b:`` too)."""
    doc = cls.__doc__ or ""
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, str] = {}
    current: list[str] = []
    in_block = False
    for line in doc.splitlines():
        if re.match(r"\s*Attributes\b.*:\s*$", line):
            in_block = True
            continue
        if not in_block:
            continue
        m = re.match(r"^\s{4,8}([A-Za-z_][\w, …]*?):\s+(.*)$", line)
        if m and any(n.strip() in names for n in re.split(r"[,…]", m.group(1))):
            parts = [n.strip() for n in re.split(r"[,]", m.group(1))]
            if "…" in m.group(1):
                lo, hi = (p.strip() for p in m.group(1).split("…"))
                current = names[names.index(lo):names.index(hi) + 1]
            else:
                current = [p for p in parts if p in names]
            for n in current:
                out[n] = m.group(2).strip()
        elif current and line.strip():
            for n in current:
                out[n] += " " + line.strip()
        elif not line.strip():
            current = []
    return out


_CHOICES = {"algorithm": ALGORITHMS, "critic_input": CRITIC_INPUTS,
            "bc_regularisation": BC_REGULARISATIONS, "initial_state": INITIAL_STATES}


def _mirror(cls, name: str, overrides: dict[str, tuple[Any, Any, str]]):
    """A plain dataclass with ``cls``'s fields, types and defaults but no validation (so that tyro
    only parses, and the config's own validation runs afterwards, where its error is ours to print).
    ``overrides`` maps a field to ``(type, default factory, help)``."""
    hints = typing.get_type_hints(cls)
    docs = _attribute_docs(cls)
    fields = []
    for f in dataclasses.fields(cls):
        help_text = docs.get(f.name, "")
        if f.name in _CHOICES:
            help_text = (help_text + " " if help_text else "") + f"Choices: {', '.join(_CHOICES[f.name])}."
        if f.name in overrides:
            typ, factory, help_text = overrides[f.name]
            spec = dataclasses.field(default_factory=factory)
        elif f.default_factory is not dataclasses.MISSING:
            typ, spec = hints[f.name], dataclasses.field(default_factory=f.default_factory)
        else:
            typ, spec = hints[f.name], dataclasses.field(default=f.default)
        fields.append((f.name, Annotated[typ, tyro.conf.arg(help=help_text or None)], spec))
    return dataclasses.make_dataclass(name, fields, kw_only=True)


EnvOptions = _mirror(EnvConfig, "EnvOptions", {
    "trajectory_params": (tuple[str, ...], tuple,
                          "overrides of the reference family's parameters as NAME=VALUE pairs "
                          "(e.g. radius=3 speed=0.3)"),
})
TrainOptions = _mirror(TrainConfig, "TrainOptions", {"env": (EnvOptions, EnvOptions, "the training task")})


@dataclasses.dataclass(kw_only=True)
class Options:
    """Train one algorithm of the TD3 family on several seeds (uavjax.runner.run_training)."""

    out: Annotated[Path, tyro.conf.arg(help="output directory (results, checkpoints, expert data)")]
    seeds: Annotated[int, tyro.conf.arg(help="number of seeds, trained side by side in one program")] = 4
    first_seed: Annotated[int, tyro.conf.arg(help="seeds are first_seed … first_seed + seeds - 1")] = 0
    expert: Annotated[Optional[str], tyro.conf.arg(
        help="expert data for td3_bc / td3_lstm_bc: 'pd' (collect with the observation-only PD "
             "controller; the default for them) or the path of a saved dataset")] = None
    expert_episodes: Annotated[int, tyro.conf.arg(help="episodes collected by --expert pd")] = 64
    expert_noise: Annotated[float, tyro.conf.arg(
        help="--expert pd: std of the Gaussian execution noise (m/s²); labels stay clean")] = 0.5
    expert_seed: Annotated[int, tyro.conf.arg(help="--expert pd: key of the collection")] = 0
    resume: Annotated[bool, tyro.conf.arg(
        help="continue from the latest checkpoint in --out (--no-resume starts over)")] = True
    overwrite: Annotated[bool, tyro.conf.arg(
        help="replace a run of another config, seeds or expert data found in --out (without it, "
             "such a directory is refused)")] = False
    progress: Annotated[bool, tyro.conf.arg(help="show a progress bar")] = True
    keep_checkpoints: Annotated[int, tyro.conf.arg(help="checkpoints kept (the latest ones)")] = 3
    checkpoint_every: Annotated[int, tyro.conf.arg(
        help="write a checkpoint every this many chunks (chunk_rounds rounds each; the last chunk is "
             "always saved)")] = 1
    config: Annotated[TrainOptions, tyro.conf.arg(name="")] = dataclasses.field(default_factory=TrainOptions)


class UsageError(ValueError):
    pass


def build_config(options: Options) -> TrainConfig:
    """The validated :class:`TrainConfig` of the parsed flags (``ConfigError``/``ValueError`` if invalid)."""
    fields = dataclasses.asdict(options.config)
    env = fields.pop("env")
    env["trajectory_params"] = parse_trajectory_params(env["trajectory_params"])
    return TrainConfig(env=EnvConfig(**env), **fields)


def make_pd_expert(config: TrainConfig, out: Path, episodes: int, noise: float, seed: int):
    """``out/expert_pd.npz``: the observation-only PD controller on the training task
    (:func:`uavjax.experts.build`), reused if the same settings made it."""
    from uavjax import experts

    path = out / EXPERT_FILE
    wanted = {"source": "pd_controller(mode='observation')", "seed": seed, "num_episodes": episodes,
              "execution_noise_std": noise, "env": config.env.replace(action_noise_std=0.0).to_dict()}
    dataset, _ = experts.load_or_build(path, wanted, lambda: experts.build(
        config.env, [experts.pd_expert(config.env)], episodes, execution_noise_std=noise, seed=seed,
        description="the observation-only PD controller"))
    return dataset, path


def main(argv: list[str] | None = None) -> int:
    from experiments.cli import one_line, parse

    options = parse(Options, argv, prog="python -m experiments.train",
                    description=__doc__.split("\n\n")[0])
    from uavjax.checkpoint import CheckpointError, ConfigMismatchError
    from uavjax.runner import (NonFiniteError, OutputError, check_output_dir,
                               check_run_dir, run_training)

    try:
        config = build_config(options)
        for name in ("seeds", "expert_episodes", "keep_checkpoints", "checkpoint_every"):
            if getattr(options, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} = {getattr(options, name)} is invalid: "
                                 "allowed an integer >= 1")
        if options.first_seed < 0:
            raise UsageError(f"--first-seed = {options.first_seed} is invalid: allowed an integer >= 0")
        if not options.expert_noise >= 0:
            raise UsageError(f"--expert-noise = {options.expert_noise} is invalid: allowed a number >= 0")
        check_output_dir(options.out)
        seeds = list(range(options.first_seed, options.first_seed + options.seeds))
        if not options.overwrite:  # before the expert data are collected into --out
            check_run_dir(options.out, config, seeds)
        expert = None
        if config.uses_bc:
            spec = options.expert or "pd"
            if spec != "pd" and not Path(spec).is_file():
                raise UsageError(f"--expert {spec!r}: no such file (use 'pd' or the path of a dataset "
                                 "saved by uavjax.experts.save)")
            if spec == "pd":
                expert, path = make_pd_expert(config, options.out, options.expert_episodes,
                                              options.expert_noise, options.expert_seed)
                print(f"expert: {expert.num_episodes} PD episodes in {path}", file=sys.stderr)
            else:
                from uavjax import experts

                expert = experts.load(spec)
        elif options.expert is not None:
            print(f"note: --expert is ignored: {config.algorithm} does not clone an expert", file=sys.stderr)
    except (ConfigError, UsageError, ValueError, OSError) as e:  # OSError: OutputError, a full disk
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 2

    try:
        result = run_training(config, seeds, options.out, expert=expert, resume=options.resume,
                              progress=options.progress, keep_checkpoints=options.keep_checkpoints,
                              checkpoint_every=options.checkpoint_every, overwrite=options.overwrite)
    except ConfigMismatchError as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 2
    except (NonFiniteError, CheckpointError, OutputError, OSError) as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 1
    for seed, m in zip(result.seeds, result.metrics):
        mae = m["evaluation"]["position"]["mae"]["overall"]
        print(f"seed {seed}: position MAE {mae:.4f} (overall, training task)  {result.run_dir / f'seed_{seed}'}")
    print(f"compile {result.compile_seconds:.1f} s, run {result.run_seconds:.1f} s, "
          f"checkpoints {result.checkpoint_seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
