"""The training driver (uavjax.runner) and its CLI (experiments.train): outputs, bit-exact resume,
fallback past a damaged checkpoint, the non-finite stop, and the command line's messages.

One tiny configuration is compiled once (the runner caches compiled programs per config) and every
run here reuses it; tests/test_reproducibility.py uses the same configuration. It is ``td3_bc`` (MLP
actor, behaviour-cloning pre-training) because the LSTM actor costs another 40% of compile time; the
runner does not depend on the actor, and tests/test_policy.py covers the LSTM window carry.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavjax.programs as prog
from uavjax import experts
from uavjax.checkpoint import Checkpointer, ConfigMismatchError
from uavjax.config import ConfigError, TrainConfig
from uavjax.policy import load_policy
from uavjax.runner import NonFiniteError, run_training
from uavjax.trainer import window_policy

REPO = Path(__file__).resolve().parents[1]

from tiny_run import tiny_flags, CONFIG, EPISODE_STEPS, SEEDS, TINY, tiny_expert  # noqa: F401



EXPERT = tiny_expert()


def log_differences(a, b, path="logs") -> list[str]:
    """Paths where two nested log structures differ (compared through JSON, so NaN equals NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(a)} vs {sorted(b)}"]
        return [d for k in a for d in log_differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and a and isinstance(a[0], (list, dict)):
        if len(a) != len(b):
            return [f"{path}: lengths {len(a)} vs {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in log_differences(x, y, f"{path}[{i}]")]
    return [] if json.dumps(a) == json.dumps(b) else [f"{path}: {a} vs {b}"]


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.asarray(x).tobytes() == np.asarray(y).tobytes()
                                      for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The uninterrupted reference run, with its progress output."""
    out = tmp_path_factory.mktemp("full")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        result = run_training(CONFIG, SEEDS, out, expert=EXPERT, progress=True)
    return result, err.getvalue()


def test_outputs(full):
    result, err = full
    assert result.complete and result.chunks_done == CONFIG.num_chunks and result.resumed_from is None
    # (0 when an earlier test file of this session compiled the same config: then it says so)
    assert result.compile_seconds > 0 or "(cached)" in err
    assert result.run_seconds > 0
    assert [p.name for p in result.seed_dirs] == ["seed_0", "seed_1"]
    for i, seed_dir in enumerate(result.seed_dirs):
        assert (seed_dir / "policy" / "policy.json").is_file()
        rows = list(csv.DictReader(open(seed_dir / "train_log.csv")))
        assert len(rows) == CONFIG.rounds
        assert [int(r["episodes"]) for r in rows] == [4, 8, 12, 16]
        assert [r["eval_position_mae"] != "" for r in rows] == [False, True, False, True]
        assert float(rows[-1]["return_mean"]) == result.logs["rounds"]["return_mean"][i][-1]
        # By hand: rounds of g = 0-9, 10-19, …; updates from g = 4, numbered u = g - 4, the actor
        # after every odd u (policy delay 2, no freeze); no random warm-up.
        assert [int(r["critic_updates"]) for r in rows] == [6, 10, 10, 10]
        assert [int(r["actor_updates"]) for r in rows] == [3, 5, 5, 5]
        assert [int(r["random_steps"]) for r in rows] == [0, 0, 0, 0]
        assert len(list(csv.DictReader(open(seed_dir / "bc_loss.csv")))) == CONFIG.bc_steps
        metrics = json.loads((seed_dir / "metrics.json").read_text())
        evaluation = metrics["evaluation"]
        assert evaluation["integrator"] == "explicit"
        assert set(evaluation["position"]["mae"]) == {"x", "y", "z", "overall"}
        # The loaded policy's evaluation repeats the trainer's evaluation at the last chunk's end.
        np.testing.assert_allclose(evaluation["position"]["mae"]["overall"],
                                   metrics["training"]["final_eval"]["position_mae"], rtol=1e-6)
        assert metrics["timing_seconds"]["compile"] == result.compile_seconds
    # The cloned actor's evaluation, before the online phase: one seed's init + pretrain + evaluate
    # on its own (unvmapped) gives the same figures.
    from uavjax.trainer import make_train

    trainer = make_train(CONFIG)
    start = jax.jit(lambda key: trainer.evaluate(trainer.pretrain(trainer.init(key, EXPERT))[0].agent.actor))
    for i, seed in enumerate(SEEDS):
        expected = start(jax.random.PRNGKey(seed))
        training = json.loads((result.seed_dirs[i] / "metrics.json").read_text())["training"]
        got = training["bc_start_eval"]["position_mae"]
        np.testing.assert_allclose(got, float(expected.position_mae), rtol=1e-5)
        assert got != training["final_eval"]["position_mae"]  # the online phase moved the actor


def test_progress_bar_and_timings_are_shown(full):
    _, err = full
    assert "td3_bc x2 seeds" in err and "eval_mae=" in err and "ret=" in err
    assert "compile" in err and "run" in err


def test_loaded_policy_acts_like_the_train_state(full):
    result, _ = full
    from uavjax.agents.td3 import make_agent

    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(5), (9, 15)), np.float32)
    for i, seed_dir in enumerate(result.seed_dirs):
        params = jax.tree.map(lambda x: x[i], result.state.agent.actor)
        init, apply = window_policy(make_agent(CONFIG), params)
        apply = jax.jit(apply)
        policy = load_policy(seed_dir / "policy")
        carry_ref, carry = init(jnp.asarray(obs[0])), policy.reset(obs[0])
        for o in obs:
            expected, carry_ref = apply(carry_ref, jnp.asarray(o))
            action, carry = policy.act(carry, o)
            np.testing.assert_array_equal(action, np.asarray(expected))


def test_resume_is_bit_exact(full, tmp_path):
    reference, _ = full
    partial = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, stop_after_chunks=1)
    assert not partial.complete and partial.chunks_done == 1 and partial.seed_dirs == []
    with Checkpointer(tmp_path / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == [0, 1]
    resumed = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    assert resumed.resumed_from == 1 and resumed.complete
    assert leaves_equal(resumed.state, reference.state)
    assert log_differences(resumed.logs, reference.logs) == []
    for a, b in zip(resumed.seed_dirs, reference.seed_dirs):
        assert (a / "train_log.csv").read_bytes() == (b / "train_log.csv").read_bytes()
        assert (a / "policy" / "actor.msgpack").read_bytes() == (b / "policy" / "actor.msgpack").read_bytes()


def test_checkpoint_every(full, tmp_path):
    reference, _ = full
    result = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, checkpoint_every=5)
    with Checkpointer(tmp_path / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == [0, CONFIG.num_chunks]  # the last chunk is always saved
    assert leaves_equal(result.state, reference.state)


def test_checkpoint_interval(full, tmp_path):
    """The time rule: an interval longer than the run saves only the start and the end; an
    interval of 0 saves after every chunk (the kept ones: the latest 3)."""
    reference, _ = full
    result = run_training(CONFIG, SEEDS, tmp_path / "long", expert=EXPERT, progress=False,
                          checkpoint_every=None, checkpoint_interval=1e9)
    with Checkpointer(tmp_path / "long" / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == [0, CONFIG.num_chunks]
    assert leaves_equal(result.state, reference.state)
    result = run_training(CONFIG, SEEDS, tmp_path / "zero", expert=EXPERT, progress=False,
                          checkpoint_every=None, checkpoint_interval=0.0)
    with Checkpointer(tmp_path / "zero" / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == list(range(CONFIG.num_chunks + 1))[-3:]
    assert leaves_equal(result.state, reference.state)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_damaged_latest_checkpoint_falls_back_to_the_previous(full, tmp_path):
    reference, _ = full
    run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, stop_after_chunks=1)
    step_dir = tmp_path / CONFIG.algorithm / "checkpoints" / "1"
    biggest = max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    data = bytearray(biggest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    biggest.write_bytes(bytes(data))
    with pytest.warns(RuntimeWarning, match="skipping checkpoint step 1: .* damaged"):
        resumed = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    assert resumed.resumed_from == 0
    assert leaves_equal(resumed.state, reference.state)


def test_resume_with_another_config_is_refused(full):
    reference, _ = full
    out = reference.run_dir.parent
    with pytest.raises(ConfigMismatchError, match=r"critic_lr \(checkpoint") as info:
        run_training(CONFIG.replace(critic_lr=0.5), SEEDS, out, expert=EXPERT, progress=False)
    assert info.value.fields == ("critic_lr",)
    with pytest.raises(ConfigMismatchError, match="seeds"):
        run_training(CONFIG, (0, 2), out, expert=EXPERT, progress=False)
    other = experts.ExpertDataset(observations=EXPERT.observations + 1, actions=EXPERT.actions)
    with pytest.raises(ConfigMismatchError, match="another expert dataset"):
        run_training(CONFIG, SEEDS, out, expert=other, progress=False)


def test_nonfinite_values_stop_the_run_and_keep_the_last_good_checkpoint(full, tmp_path):
    """A NaN learning rate for seed 1 (hyperparameters live in the state, so the same compiled
    program runs) makes its critic NaN in round 2, the first round of chunk 1."""
    reference, _ = full
    run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, stop_after_chunks=1)
    ckpt_dir = tmp_path / CONFIG.algorithm / "checkpoints"
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), reference.state)
    with Checkpointer(ckpt_dir) as ckpt:
        good = ckpt.restore(target, config=CONFIG, seeds=SEEDS)
        sha = ckpt.read_meta(1)["expert_sha256"]
        lr = np.array(good.state.hp.critic_lr)
        lr[1] = np.nan
        bad = good.state.replace(hp=good.state.hp.replace(critic_lr=lr))
        ckpt.save(1, bad, config=CONFIG, seeds=SEEDS, logs=good.logs, expert_sha256=sha)
    with pytest.raises(NonFiniteError) as info:
        run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    e = info.value
    assert e.seed == 1 and e.round == 2 and e.last_good_step == 1
    assert "critic parameters" in e.quantities
    assert "in round 2 (episodes 8-11" in str(e) and "seed 1" in str(e)
    assert "last good checkpoint (step 1)" in str(e)
    with Checkpointer(ckpt_dir) as ckpt:
        assert ckpt.steps == [0, 1]
        assert ckpt.restore(target, config=CONFIG, seeds=SEEDS).step == 1
    assert not (tmp_path / CONFIG.algorithm / "seed_0").exists()


def test_rerun_of_a_finished_run_rewrites_outputs_without_compiling(full, monkeypatch):
    reference, _ = full
    monkeypatch.setattr(prog, "PROGRAM_CACHE", {})  # as in a fresh process
    policy_bytes = (reference.seed_dirs[1] / "policy" / "actor.msgpack").read_bytes()
    again = run_training(CONFIG, SEEDS, reference.run_dir.parent, expert=EXPERT, progress=False)
    assert again.complete and again.resumed_from == CONFIG.num_chunks and again.compile_seconds == 0.0
    assert all(p.chunk is None for p in prog.PROGRAM_CACHE.values())
    assert leaves_equal(again.state, reference.state)
    assert (again.seed_dirs[1] / "policy" / "actor.msgpack").read_bytes() == policy_bytes
    assert again.metrics[1]["evaluation"] == reference.metrics[1]["evaluation"]


def test_state_buffers_are_donated(full):
    """The chunk call takes the state's buffers over (no second copy of the replay buffer), also after
    the host copy that a checkpoint makes."""
    from uavjax import runner
    from uavjax.checkpoint import host_copy

    programs, cached = prog.cached_programs(CONFIG, len(SEEDS), runner.prepare_expert(CONFIG, EXPERT))
    assert cached
    state, _ = programs.pretrain(programs.init(runner.seed_keys(SEEDS), runner.prepare_expert(CONFIG, EXPERT)))
    jax.tree.map(host_copy, state)
    replay_obs = state.replay.obs
    new_state, _ = programs.chunk(state, jnp.int32(0))
    assert replay_obs.is_deleted()
    assert all(x.is_deleted() for x in jax.tree.leaves(state))
    assert not new_state.replay.obs.is_deleted()


def test_argument_errors():
    # A chunk length that does not divide the rounds is lowered to the largest divisor that does.
    uneven = CONFIG.replace(chunk_rounds=CONFIG.rounds + 1)
    assert uneven.rounds_per_chunk == CONFIG.rounds and uneven.num_chunks == 1
    with pytest.raises(ValueError, match="clones an expert"):
        run_training(CONFIG, SEEDS, "/nonexistent")
    with pytest.raises(ValueError, match="distinct"):
        run_training(CONFIG, (1, 1), "/nonexistent", expert=EXPERT)


# -- the command line -------------------------------------------------------------------------------
def cli_flags(config: TrainConfig) -> list[str]:
    return tiny_flags(config.env.episode_steps)


def test_cli_trains_with_a_pd_expert(full, tmp_path, capsys):
    """Same flags as CONFIG and a PD expert of the same shape: the compiled program is reused."""
    from experiments.train import main

    rc = main(["--out", str(tmp_path), "--seeds", "2", "--expert", "pd", "--expert-episodes", "3",
               "--no-progress", *cli_flags(CONFIG)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    dataset = experts.load(tmp_path / "expert_pd.npz")
    assert dataset.observations.shape == (3, EPISODE_STEPS, 15)
    assert dataset.metadata["source"] == "pd_controller(mode='observation')"
    assert dataset.metadata["execution_noise_std"] == 0.5
    for seed in SEEDS:
        assert load_policy(tmp_path / CONFIG.algorithm / f"seed_{seed}" / "policy").config == CONFIG
    assert "seed 1: position MAE" in captured.out and "compile" in captured.out


def test_cli_clones_a_trained_policy_or_the_weak_pd(full, tmp_path, capsys):
    """``--expert DIR/<algorithm>/seed_<i>`` collects the saved policy, ``--expert pd_weak`` the weak
    PD: every label is the expert's own clean action on the recorded observation (the policy replayed
    through its numpy interface, the weak PD written out here)."""
    from experiments.train import main

    result, _ = full
    for spec, name in ((str(result.seed_dirs[0]), "expert_policy.npz"), ("pd_weak", "expert_pd_weak.npz")):
        out = tmp_path / name
        rc = main(["--out", str(out), "--seeds", "2", "--expert", spec, "--expert-episodes", "2",
                   "--expert-noise", "1.0", "--no-progress", *cli_flags(CONFIG)])
        captured = capsys.readouterr()
        assert rc == 0, captured.err
        dataset = experts.load(out / name)
        obs, actions = np.asarray(dataset.observations), np.asarray(dataset.actions)
        assert obs.shape == (2, EPISODE_STEPS, 15)
        if name == "expert_policy.npz":
            assert dataset.metadata["source"] == "policy td3_bc"
            policy = load_policy(result.seed_dirs[0])
            labels = np.stack([policy.act(policy.reset(o), o)[0] for o in obs.reshape(-1, 15)])  # window 1
        else:
            target, prev = obs[..., 12:15], np.concatenate([obs[:, :1, 12:15], obs[:, :-1, 12:15]], 1)
            labels = np.concatenate([6 * (target - obs[..., 0:3]) + 4 * ((target - prev) / 0.1 - obs[..., 3:6]),
                                     -4 * obs[..., 6:9] - 4 * obs[..., 9:12]], -1).clip(-5, 5)
        np.testing.assert_allclose(actions.reshape(labels.shape), labels, rtol=1e-4, atol=1e-4)


def test_cli_config_error_is_one_line(capsys):
    from experiments.train import main

    assert main(["--out", "/nonexistent", "--episodes", "100", "--num-envs", "16"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: TrainConfig.episodes = 100 is invalid: allowed a multiple of num_envs = 16"
    assert not any("Traceback" in line for line in err)
    with pytest.raises(SystemExit) as e:  # a parse error
        main(["--out", "/nonexistent", "--algorithm", "sac"])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: invalid choice 'sac' for argument '--algorithm'")

def test_cli_damaged_expert_file_is_refused(tmp_path, capsys):
    from experiments.train import main

    path = tmp_path / "expert.npz"
    experts.save(EXPERT, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert main(["--out", str(tmp_path), "--expert", str(path), *cli_flags(CONFIG)]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: ") and "not a readable expert dataset" in last


def test_cli_bad_flag_value(capsys):
    from experiments.train import main

    with pytest.raises(SystemExit) as info:
        main(["--out", "/nonexistent", "--num-envs", "abc"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--num-envs" in err and "abc" in err


def test_cli_help():
    proc = subprocess.run([sys.executable, "-m", "experiments.train", "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage: python -m experiments.train" in proc.stdout
    for flag in ("--out", "--seeds", "--expert", "--episodes", "--num-envs", "--env.dt", "--algorithm",
                 "--task", "--quadrotor.mass"):
        assert flag in proc.stdout


def test_logs_of_a_checkpoint_older_than_a_round_field_get_empty_cells(tmp_path):
    """A run resumed from a checkpoint written before RoundLog had its counters: the old rounds'
    cells are empty, the later ones filled."""
    from uavjax.run_logs import ROUND_FIELDS, complete_logs, write_round_csv

    config = CONFIG.replace(episodes=8, chunk_rounds=1)  # 2 rounds, 1 per chunk
    old = {f: [[-1.0]] for f in ("return_mean", "return_std", "critic_loss", "actor_loss", "q_mean",
                                 "nonfinite")}
    old["nonfinite"] = [[0.0]]
    logs = complete_logs({"bc_loss": [[]], "rounds": old,
                           "eval": {f: [[0.5]] for f in ("position_mae", "position_rmse",
                                                          "velocity_mae", "return_")}})
    assert set(logs["rounds"]) == set(ROUND_FIELDS)
    for f in ROUND_FIELDS:
        logs["rounds"][f][0].append(7.0 if f in ("critic_updates", "actor_updates") else 0.0)
    for f in logs["eval"]:
        logs["eval"][f][0].append(0.25)
    write_round_csv(tmp_path / "log.csv", config, logs, 0)
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    assert [r["critic_updates"] for r in rows] == ["", "7"]
    assert [r["random_steps"] for r in rows] == ["", "0"]
