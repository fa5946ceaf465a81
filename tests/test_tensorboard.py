"""TensorBoard event files of a training run, read back with TensorBoard's own reader (EventAccumulator).

* every value of each seed's ``train_log.csv`` is in its events (``<algorithm>/tb/[<run id>/]seed_<i>/``)
  at the CSV's episodes, with
  the cloned policy's evaluation at step 0, the learning rate, the exploration noise, the speeds and
  the resolved config; a grid point's events carry its own values (the ramped actor rate);
* a full disk while writing events stops the command line with one line (exit 1), half a record on
  disk; the rerun repeats no step although the first run wrote events past its last checkpoint;
* ``tensorboard=False`` / ``--no-tensorboard`` writes none, and a later resume with events writes the
  chunks trained without them from the logs; ``experiments.sweep`` passes its flag to its trainings.

Values compare exactly: the events and the CSV both hold the logs' float32 numbers.
"""
from __future__ import annotations

import csv
import errno
import json
import math
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
from tensorboard.plugins.hparams import plugin_data_pb2

from uavjax import tensorboard_events
from uavjax.runner import run_training
from uavjax.trainer import ramped_hyperparams

from tiny_run import CONFIG, SEEDS, tiny_expert, tiny_flags

EXPERT = tiny_expert()
ROUND_COLUMNS = {"return_mean": "train/return_mean", "return_std": "train/return_std",
                 "critic_loss": "train/critic_loss", "actor_loss": "train/actor_loss",
                 "q_mean": "train/q_mean"}
EVAL_COLUMNS = {"eval_position_mae": "eval/position_mae", "eval_position_rmse": "eval/position_rmse",
                "eval_velocity_mae": "eval/velocity_mae", "eval_return": "eval/return"}
BC_START = {"eval/position_mae": "position_mae", "eval/position_rmse": "position_rmse",
            "eval/velocity_mae": "velocity_mae", "eval/return": "return_"}  # metrics.json's keys


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return run_training(CONFIG, SEEDS, tmp_path_factory.mktemp("reference"), expert=EXPERT, progress=False)


def read_events(tb_dir: Path) -> EventAccumulator:
    """Every event of ``tb_dir``, none dropped (no reservoir sampling, no purge of repeated steps)."""
    acc = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0, "tensors": 0},
                           purge_orphaned_data=False)
    acc.Reload()
    return acc


def scalars(acc: EventAccumulator) -> dict[str, list[tuple[int, float]]]:
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def expected_from_csv(seed_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """The CSV's values per tag at its episodes (no entry for a round without updates)."""
    with open(seed_dir / "train_log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    start = json.loads((seed_dir / "metrics.json").read_text())["training"]["bc_start_eval"]
    out = {tag: [(0, start[key])] for tag, key in BC_START.items()}
    out.update({tag: [] for tag in ROUND_COLUMNS.values()})
    for row in rows:
        step = int(row["episodes"])
        for column, tag in {**ROUND_COLUMNS, **EVAL_COLUMNS}.items():
            if row[column] and math.isfinite(float(row[column])):
                out[tag].append((step, float(row[column])))
    return out


def tb_dir(seed_dir: Path) -> Path:
    """``<algorithm>/tb/[<run id>/]seed_<i>`` of a seed directory ``<algorithm>/[<run id>/]seed_<i>``."""
    run_dir = seed_dir.parent if seed_dir.parent.name == CONFIG.algorithm else seed_dir.parent.parent
    return run_dir / "tb" / seed_dir.relative_to(run_dir)


def check_against_csv(seed_dir: Path, config=CONFIG, trained_steps=(8, 16)) -> EventAccumulator:
    """The events of ``seed_dir``'s run hold exactly its CSV's values, each step once; the speeds at
    the ends of the chunks trained with events on (``trained_steps``)."""
    acc = read_events(tb_dir(seed_dir))
    got = scalars(acc)
    for tag, values in expected_from_csv(seed_dir).items():
        assert got[tag] == values, tag
    steps = [(r + 1) * config.num_envs for r in range(config.rounds)]
    lr = np.float32(config.actor_lr)
    assert got["train/actor_lr"] == [(s, float(lr)) for s in steps]
    assert got["train/exploration_noise"] == [(s, float(np.float32(config.exploration_noise))) for s in steps]
    assert ("train/exploration_noise_min" in got) == config.per_env_noise
    for tag in ("speed/env_steps_per_s", "speed/updates_per_s"):
        assert [s for s, _ in got[tag]] == list(trained_steps) and all(v > 0 for _, v in got[tag]), tag
    text = acc.Tensors("config/text_summary")
    assert len(text) == 1 and text[0].step == 0
    toml = text[0].tensor_proto.string_val[0].decode()
    assert toml == f"```toml\n{(seed_dir.parent / 'config.toml').read_text()}```"
    return acc


def test_every_csv_value_the_config_and_the_hyperparameters_are_in_the_events(reference):
    for seed, seed_dir in zip(SEEDS, reference.seed_dirs):
        assert tb_dir(seed_dir) == reference.run_dir / "tb" / f"seed_{seed}"
        acc = check_against_csv(seed_dir)
        content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
        hparams = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info.hparams
        assert hparams["algorithm"].string_value == "td3_bc" and hparams["seed"].number_value == seed
        assert hparams["actor_lr"].number_value == CONFIG.actor_lr
        files = tensorboard_events.event_files(tb_dir(seed_dir))
        assert len(files) == 1 and files[0].name.startswith("events.out.tfevents.")


def test_a_grid_point_logs_its_own_ramped_actor_rate(tmp_path):
    """A grid's runs in ``tb/<run id>/seed_<i>``, each with its point's rate, ramped as the program ramps it."""
    config = CONFIG.replace(actor_lr_ramp_steps=12, actor_lr_final_fraction=0.5)
    result = run_training(config, [0], tmp_path, expert=EXPERT, progress=False,
                          grid={"actor_lr": [1e-4, 3e-4]})
    for (run_id, point, _), seed_dir in zip(result.runs(), result.seed_dirs):
        assert tb_dir(seed_dir) == result.run_dir / "tb" / run_id / "seed_0"
        got = scalars(read_events(tb_dir(seed_dir)))
        last_steps = (np.arange(point.rounds) + 1) * point.env.episode_steps - 1
        lr = [float(ramped_hyperparams(point, point.hyperparams(), g).actor_lr) for g in last_steps]
        assert got["train/actor_lr"] == [((r + 1) * point.num_envs, v) for r, v in enumerate(lr)]
        assert len(set(lr)) > 1  # the ramp and the decay show
        assert got["eval/position_mae"][-1][1] == pytest.approx(
            json.loads((seed_dir / "metrics.json").read_text())["training"]["final_eval"]["position_mae"])


class _HalfWritten:
    """A file whose write puts half the bytes on disk and then fails as a full disk does."""

    def __init__(self, file):
        self.file = file

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.file.close()

    def write(self, data: bytes):
        self.file.write(data[:len(data) // 2])
        self.file.flush()
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.file.name)


def test_cli_full_disk_while_writing_events_is_one_line_and_the_rerun_repeats_no_step(
        reference, tmp_path, monkeypatch, capsys):
    """seed_1's write of the last chunk fails half-way (after seed_0's, whole, past checkpoint 0, the
    last the command line wrote): exit 1, one line; the rerun resumes from step 0, cuts both seeds'
    events after it (and the torn record), and ends with every step once, the reference's values."""
    from experiments.train import main

    expert = tmp_path / "expert.npz"
    from uavjax import experts

    experts.save(EXPERT, expert)
    out = tmp_path / "out"
    argv = ["--out", out, "--seeds", "2", "--expert", expert, "--no-progress", *tiny_flags()]
    opened = Counter()
    real_open = open

    def full_disk_open(path, mode="r", *args, **kwargs):
        file = real_open(path, mode, *args, **kwargs)
        if Path(path).parent.name == "seed_1":
            opened[path] += 1
            if opened[path] == 3:  # the start, chunk 0, then chunk 1
                return _HalfWritten(file)
        return file

    monkeypatch.setattr(tensorboard_events, "open", full_disk_open, raising=False)
    assert main([str(a) for a in argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert not any("Traceback" in line for line in err), err
    errors = [line for line in err if line.startswith("error:")]
    torn = tensorboard_events.event_files(out / CONFIG.algorithm / "tb" / "seed_1")[0]
    assert errors == [f"error: writing the TensorBoard events {torn} failed (OSError: No space left on "
                      "device); the latest complete checkpoint, step 0, is intact: rerun to resume "
                      "from it (--no-tensorboard, tensorboard=False: train without events)"]
    monkeypatch.undo()

    assert main([str(a) for a in argv]) == 0
    for seed_dir, ref_dir in zip(sorted((out / CONFIG.algorithm).glob("seed_*")), reference.seed_dirs):
        assert (seed_dir / "train_log.csv").read_bytes() == (ref_dir / "train_log.csv").read_bytes()
        check_against_csv(seed_dir)  # every step once: the first run's after step 0 are cut
        files = tensorboard_events.event_files(tb_dir(seed_dir))
        assert len(files) == 2
        for path in files:  # whole records only: the torn one is cut
            records = list(RawEventFileLoader(str(path)).Load())
            assert sum(len(r) + 16 for r in records) == path.stat().st_size


def test_no_tensorboard_writes_none_and_a_resume_with_events_writes_the_chunks_from_the_logs(
        reference, tmp_path, capsys):
    from experiments.train import main

    from uavjax import experts

    expert = tmp_path / "expert.npz"
    experts.save(EXPERT, expert)
    out = tmp_path / "off"
    assert main([str(a) for a in ["--out", out, "--seeds", "2", "--expert", expert, "--no-progress",
                                  "--no-tensorboard", *tiny_flags()]]) == 0
    assert (out / CONFIG.algorithm / "seed_0" / "train_log.csv").is_file()
    assert not [p for p in out.rglob("*") if p.name == "tb" or "tfevents" in p.name]

    run_training(CONFIG, SEEDS, tmp_path / "later", expert=EXPERT, progress=False, stop_after_chunks=1,
                 tensorboard=False)
    assert not list((tmp_path / "later").rglob("*tfevents*"))
    result = run_training(CONFIG, SEEDS, tmp_path / "later", expert=EXPERT, progress=False)
    assert result.resumed_from == 1
    for seed_dir in result.seed_dirs:
        check_against_csv(seed_dir, trained_steps=(16,))  # chunk 0 from the checkpoint's logs


@pytest.mark.parametrize("flags, expected", [([], True), (["--no-tensorboard"], False)])
def test_the_sweep_passes_its_tensorboard_flag_to_every_training(tmp_path, monkeypatch, capsys, flags,
                                                                  expected):
    import uavjax.runner
    from experiments.sweep import main

    seen = []

    def first_training(*args, **kwargs):
        seen.append(kwargs["tensorboard"])
        raise RuntimeError("stopped at the first training")

    monkeypatch.setattr(uavjax.runner, "run_training", first_training)
    assert main(["--preset", "smoke", "--out", str(tmp_path / "sweep"), "--no-progress", *flags]) == 1
    assert seen == [expected]
    assert "error: stopped at the first training" in capsys.readouterr().err
