"""A NaN or an infinity during training stops the run at the next chunk boundary at the latest, with a
message that names the quantity, the seed and the round, and leaves the last good checkpoint intact:
listed, restorable, and byte for byte the state before the fault; a rerun resumes from it.

Faults are injected between chunks through the runner's compiled programs (``Programs.chunk`` and
``pretrain`` are wrapped for one test), so that every case reuses the one compiled program of the
configuration that tests/test_runner.py compiles too:

* ``actor_lr`` / ``critic_lr`` made NaN for seed 1 in the state that enters a chunk: the compiled
  update itself then produces the NaN in the chunk's first round (flagged in ``RoundLog.nonfinite``);
* a NaN written into the parameters, the replay buffer or the logs that a chunk returns (as if an
  update or a rollout had produced it where nothing flags it within the chunk);
* a NaN in the cloned actor after behaviour-cloning pre-training (no checkpoint exists yet).
"""
from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavjax.programs as prog
from uavjax import experts, runner
from uavjax.checkpoint import Checkpointer, host_copy
from uavjax.runner import NonFiniteError, run_training

from tiny_run import tiny_flags, CONFIG, EPISODE_STEPS, SEEDS, TINY, tiny_expert  # noqa: F401
BAD = 1  # the seed index that goes wrong
RPC = CONFIG.rounds_per_chunk



EXPERT = tiny_expert()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (compiles the programs that every test here reuses)."""
    return run_training(CONFIG, SEEDS, tmp_path_factory.mktemp("reference"), expert=EXPERT,
                        progress=False)


@pytest.fixture(scope="module")
def programs(reference):
    programs, cached = prog.cached_programs(CONFIG, len(SEEDS), runner.prepare_expert(CONFIG, EXPERT))
    assert cached
    return programs


def _set(x, index, value=np.nan):
    """``x`` (a device or host array) with ``x[index] = value``, as a new device array."""
    x = np.array(x, copy=True)
    x[index] = value
    return jnp.asarray(x)


def _first_float_leaf(tree):
    return next(x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating))


def _replace_first_leaf(tree, fn):
    leaves, treedef = jax.tree.flatten(tree)
    i = next(i for i, x in enumerate(leaves) if jnp.issubdtype(x.dtype, jnp.floating))
    leaves[i] = fn(leaves[i])
    return jax.tree.unflatten(treedef, leaves)


# -- the faults: (corrupt the state entering the chunk, corrupt what the chunk returns) ------------
def _lr(name):
    def corrupt_in(state):
        return state.replace(hp=state.hp.replace(**{name: _set(getattr(state.hp, name), BAD)}))
    return corrupt_in, None


def _actor_params_out(out):
    state, logs = out
    actor = _replace_first_leaf(state.agent.actor, lambda x: _set(x, (BAD, 0)))
    return state.replace(agent=state.agent.replace(actor=actor)), logs


def _replay_out(out):
    state, logs = out
    return state.replace(replay=state.replay.replace(obs=_set(state.replay.obs, (BAD, 0)))), logs


def _round_log_out(field, value, round_in_chunk):
    def corrupt_out(out):
        state, (rounds, evals) = out
        rounds = rounds._replace(**{field: _set(getattr(rounds, field), (BAD, round_in_chunk), value)})
        return state, (rounds, evals)
    return corrupt_out


def _eval_out(out):
    state, (rounds, evals) = out
    return state, (rounds, evals._replace(position_mae=_set(evals.position_mae, BAD)))


FAULTS = {
    # name: (corrupt_in, corrupt_out, quantity named, round within the chunk)
    "actor_lr_nan": (*_lr("actor_lr"), "actor parameters", 0),
    "critic_lr_nan": (*_lr("critic_lr"), "critic parameters", 0),
    "actor_params_nan": (None, _actor_params_out, "actor parameters", RPC - 1),
    "replay_nan": (None, _replay_out, "replay buffer", RPC - 1),
    "critic_loss_inf": (None, _round_log_out("critic_loss", np.inf, 1), "critic loss", 1),
    "nonfinite_action_flag": (None, _round_log_out("nonfinite", 1.0, 0),
                              "a non-finite action, loss or parameter within the round", 0),
    "training_return_nan": (None, _round_log_out("return_mean", np.nan, 1), "training return", 1),
    "evaluation_nan": (None, _eval_out, "evaluation metrics", RPC - 1),
}


@contextlib.contextmanager
def faulty_chunk(monkeypatch, programs, at_chunk, corrupt_in=None, corrupt_out=None):
    """Wrap the compiled chunk: at chunk ``at_chunk`` record the state that enters it (a host copy,
    before it is donated), then corrupt the input and/or the output. Yields the record."""
    real = programs.chunk
    seen = {}

    def chunk(state, index):
        if int(index) != at_chunk:
            return real(state, index)
        seen["state_in"] = jax.tree.map(host_copy, state)
        if corrupt_in is not None:
            state = corrupt_in(state)
        out = real(state, index)
        return corrupt_out(out) if corrupt_out is not None else out

    monkeypatch.setattr(programs, "chunk", chunk)
    yield seen
    monkeypatch.setattr(programs, "chunk", real)


def _target(reference):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), reference.state)


def _assert_same_bytes(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()


def _assert_kept(reference, ckpt_dir, step, state_before):
    """The last good checkpoint is the latest, restores, and holds exactly the pre-fault state."""
    with Checkpointer(ckpt_dir) as ckpt:
        assert ckpt.latest_step == step
        good = ckpt.restore(_target(reference), config=CONFIG, seeds=SEEDS)
    assert good.step == step
    _assert_same_bytes(good.state, state_before)
    n = step * RPC  # its logs are the reference's up to that point
    assert good.logs["rounds"]["return_mean"] == [r[:n] for r in reference.logs["rounds"]["return_mean"]]


@pytest.mark.parametrize("at_chunk", [0, 1])
@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_stops_at_the_chunk_boundary_and_keeps_the_last_good_checkpoint(
        reference, programs, monkeypatch, tmp_path, fault, at_chunk):
    corrupt_in, corrupt_out, quantity, round_in_chunk = FAULTS[fault]
    with faulty_chunk(monkeypatch, programs, at_chunk, corrupt_in, corrupt_out) as seen:
        with pytest.raises(NonFiniteError) as info:
            run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    e, message = info.value, str(info.value)
    bad_round = at_chunk * RPC + round_in_chunk
    lo, hi = bad_round * CONFIG.num_envs, (bad_round + 1) * CONFIG.num_envs - 1
    assert e.seed == SEEDS[BAD] and e.round == bad_round and e.last_good_step == at_chunk
    assert any(q.startswith(quantity) for q in e.quantities), e.quantities
    assert quantity in message and f"seed {SEEDS[BAD]}" in message
    assert f"in round {bad_round} (episodes {lo}-{hi}; chunk {at_chunk}," in message
    assert f"the last good checkpoint (step {at_chunk})" in message and "training stopped" in message
    ckpt_dir = tmp_path / CONFIG.algorithm / "checkpoints"
    _assert_kept(reference, ckpt_dir, at_chunk, seen["state_in"])
    with Checkpointer(ckpt_dir) as ckpt:  # nothing of the bad chunk was written
        assert ckpt.steps == list(range(at_chunk + 1))
    assert not list((tmp_path / CONFIG.algorithm).glob("seed_*"))


def test_rerun_after_the_stop_resumes_from_the_kept_checkpoint_bit_for_bit(reference, programs,
                                                                         monkeypatch, tmp_path):
    corrupt_in, corrupt_out, _, _ = FAULTS["critic_lr_nan"]
    with faulty_chunk(monkeypatch, programs, 1, corrupt_in, corrupt_out):
        with pytest.raises(NonFiniteError):
            run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    again = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)  # the fault is gone
    assert again.complete and again.resumed_from == 1
    _assert_same_bytes(again.state, reference.state)
    for a, b in zip(again.seed_dirs, reference.seed_dirs):
        assert (a / "policy" / "actor.msgpack").read_bytes() == (b / "policy" / "actor.msgpack").read_bytes()
        assert (a / "train_log.csv").read_bytes() == (b / "train_log.csv").read_bytes()


def test_with_checkpoint_every_2_the_older_checkpoint_is_kept(reference, programs, monkeypatch,
                                                               tmp_path):
    """Checkpoints every 2 chunks: a fault in chunk 1 keeps step 0 (the check still runs every chunk)."""
    with faulty_chunk(monkeypatch, programs, 1, None, _actor_params_out) as seen:
        with pytest.raises(NonFiniteError, match=r"the last good checkpoint \(step 0\)") as info:
            run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, checkpoint_every=2)
    assert info.value.last_good_step == 0 and info.value.round == RPC * 2 - 1
    with Checkpointer(tmp_path / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == [0]
    assert "state_in" in seen


def test_nan_after_behaviour_cloning_writes_no_checkpoint(reference, programs, monkeypatch, tmp_path):
    real = programs.pretrain

    def pretrain(state):
        state, losses = real(state)
        actor = _replace_first_leaf(state.agent.actor, lambda x: _set(x, (BAD, 0)))
        return state.replace(agent=state.agent.replace(actor=actor)), losses

    monkeypatch.setattr(programs, "pretrain", pretrain)
    with pytest.raises(NonFiniteError) as info:
        run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    message = str(info.value)
    assert "after behaviour-cloning pre-training of seed 1: actor parameters" in message
    assert "no checkpoint was written" in message
    assert info.value.round is None and info.value.last_good_step is None
    with Checkpointer(tmp_path / CONFIG.algorithm / "checkpoints") as ckpt:
        assert ckpt.steps == []


def test_cli_reports_the_stop_in_one_line_with_exit_status_1(reference, programs, monkeypatch,
                                                             tmp_path, capsys):
    from experiments.train import main

    expert_path = tmp_path / "expert.npz"
    experts.save(EXPERT, expert_path)
    flags = tiny_flags()
    out = tmp_path / "out"
    with faulty_chunk(monkeypatch, programs, 1, None, _actor_params_out):
        rc = main(["--out", str(out), "--seeds", "2", "--expert", str(expert_path), "--no-progress",
                   "--checkpoint-every", "1", *flags])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert err[-1].startswith("error: non-finite values in round 3 (episodes 12-15; chunk 1")
    assert "seed 1: actor parameters" in err[-1] and "last good checkpoint (step 1)" in err[-1]
    assert not any("Traceback" in line for line in err)
