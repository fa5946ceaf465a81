"""One flag dialect: every command spells a config field's flag the same way (read from the parsers
tyro builds from the dataclasses)."""
import argparse
import collections
import dataclasses
import importlib
import warnings

import tyro

from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig

COMMANDS = ("experiments.train", "experiments.sweep", "experiments.evaluate", "experiments.matrix",
            "experiments.studies.ablation", "experiments.studies.learner",
            "experiments.studies.general_tracker", "experiments.studies.quadrotor")


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    out = set()
    for action in parser._actions:
        out |= {s for s in action.option_strings if s.startswith("--")}
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _flags(sub)
    return out


def _command_flags() -> dict[str, set[str]]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return {c: _flags(tyro.extras.get_parser(importlib.import_module(c).Options)) for c in COMMANDS}


def test_a_config_field_has_one_flag_in_every_command():
    train_fields = {f.name.replace("_", "-") for f in dataclasses.fields(TrainConfig)} - {"env"}
    env_fields = {f.name.replace("_", "-") for f in dataclasses.fields(EnvConfig)}
    spellings = collections.defaultdict(set)
    for command, flags in _command_flags().items():
        for flag in flags:
            name = flag[2:]
            if name in train_fields:
                spellings[name].add(flag)
            elif name.split(".")[-1] in env_fields and not name.startswith("quadrotor."):
                spellings[name.split(".")[-1]].add(flag)
    allowed = {**{n: {f"--{n}"} for n in train_fields}, **{n: {f"--env.{n}"} for n in env_fields}}
    # a study's own argument of the same name (e.g. the learner's --episode-steps) is the env field
    wrong = {n: s - allowed[n] for n, s in spellings.items() if s - allowed[n] and n != "episode-steps"}
    assert wrong == {}
    flags = _command_flags()
    assert {"--num-envs", "--batch-size", "--tau", "--env.dt"} <= flags["experiments.train"]
    assert {"--num-envs", "--batch-size", "--tau", "--env.dt", "--overlay"} <= flags["experiments.sweep"]
    assert {"--env.dt", "--env.action-noise-std"} <= flags["experiments.evaluate"]
