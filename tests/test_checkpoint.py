"""Checkpoints (uavjax.checkpoint): exact round trip of a multi-seed TrainState, keep-last-N, atomicity
under a crash, and rejection of damaged files and of checkpoints of another config."""
from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax import experts
from uavjax.checkpoint import Checkpointer, CheckpointError, ConfigMismatchError, config_differences
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.trainer import TrainState, make_train
from uavjax import presets

REPO = Path(__file__).resolve().parents[1]


def tiny_config(**overrides) -> TrainConfig:
    fields = dict(algorithm="td3_lstm_bc", env=EnvConfig(episode_steps=10), window=4, episodes=16,
                  num_envs=4, updates_per_step=1, batch_size=16, buffer_steps=40, warmup_steps=4,
                  policy_delay=2, actor_freeze_steps=0, actor_hidden=(16,), critic_hidden=(16,),
                  lstm_size=8, bc_steps=10, bc_batch_size=16, bc_regularisation="none",
                  chunk_rounds=2)
    fields.update(overrides)
    return presets.load(**fields)


CONFIG = tiny_config()
SEEDS = (3, 5)


@pytest.fixture(scope="module")
def state() -> TrainState:
    """A 2-seed TrainState whose every leaf holds random bits (so a wrong byte cannot hide as 0)."""
    trainer = make_train(CONFIG)
    expert = experts.ExpertDataset(observations=jnp.ones((2, 10, 15)), actions=jnp.ones((2, 10, 6)))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(SEEDS))
    shape = jax.eval_shape(jax.vmap(trainer.init, in_axes=(0, None)), keys, expert)
    leaves, treedef = jax.tree.flatten(shape)
    rng = np.random.default_rng(0)
    out = []
    for s in leaves:
        if np.issubdtype(s.dtype, np.floating):
            out.append(rng.normal(size=s.shape).astype(s.dtype))
        else:
            out.append(rng.integers(0, 2**31 - 1, size=s.shape).astype(s.dtype))
    return jax.tree.unflatten(treedef, out)


LOGS = {"rounds": {"return_mean": [[-1.25, float("nan")], [0.1, 1e-30]]}, "note": "x"}


def save(directory, state, step=0, keep=3, config=CONFIG):
    with Checkpointer(directory, keep=keep) as ckpt:
        return ckpt.save(step, state, config=config, seeds=SEEDS, logs=LOGS, extra={"k": 1})


def restore(directory, target, config=CONFIG, **kw):
    with Checkpointer(directory) as ckpt:
        return ckpt.restore(target, config=config, seeds=SEEDS, **kw)


def assert_identical(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_round_trip_is_exact(tmp_path, state):
    save(tmp_path, state, step=2)
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state)
    restored = restore(tmp_path, target)
    assert restored.step == 2 and restored.seeds == SEEDS
    assert isinstance(restored.state, TrainState)
    assert_identical(restored.state, state)
    assert restored.state.key.dtype == np.uint32
    assert restored.extra == {"k": 1}
    got = restored.logs["rounds"]["return_mean"]
    assert got[0][0] == -1.25 and np.isnan(got[0][1]) and got[1][1] == 1e-30


def test_no_pickle_on_restore(tmp_path, state, monkeypatch):
    save(tmp_path, state)

    def forbidden(*a, **k):
        raise AssertionError("pickle used")

    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", forbidden)
    assert_identical(restore(tmp_path, state).state, state)


def test_keeps_the_last_n(tmp_path, state):
    for step in range(5):
        save(tmp_path, state, step=step, keep=2)
    with Checkpointer(tmp_path, keep=2) as ckpt:
        assert ckpt.steps == [3, 4] and ckpt.latest_step == 4
    assert restore(tmp_path, state).step == 4
    assert restore(tmp_path, state, step=3).step == 3
    with pytest.raises(CheckpointError, match="no complete checkpoint at step 1"):
        restore(tmp_path, state, step=1)


def test_other_config_is_rejected_naming_the_fields(tmp_path, state):
    save(tmp_path, state)
    other = CONFIG.replace(critic_lr=0.5, env=CONFIG.env.replace(dt=0.05))
    with pytest.raises(ConfigMismatchError) as info:
        restore(tmp_path, state, config=other)
    assert set(info.value.fields) == {"critic_lr", "env.dt"}
    message = str(info.value)
    assert f"critic_lr (checkpoint {CONFIG.critic_lr!r}, now 0.5)" in message
    assert f"env.dt (checkpoint {CONFIG.env.dt!r}, now 0.05)" in message
    with pytest.raises(ConfigMismatchError, match="seeds"):
        with Checkpointer(tmp_path) as ckpt:
            ckpt.restore(state, config=CONFIG, seeds=(3, 6))
    assert config_differences(CONFIG.to_dict(), CONFIG.to_dict()) == []


def test_fields_added_to_the_config_later_are_compatible_at_their_defaults():
    from uavjax.checkpoint import config_mismatches

    old = CONFIG.to_dict()
    del old["env"]["integrator"], old["tau"]  # as if written before these fields existed
    assert config_mismatches(old, CONFIG) == ([], ["env.integrator", "tau"])
    other = CONFIG.replace(tau=0.5, env=CONFIG.env.replace(integrator="semi_implicit"))
    assert config_mismatches(old, other) == (["env.integrator", "tau"], [])
    assert config_mismatches(CONFIG.to_dict(), CONFIG) == ([], [])
    removed = dict(CONFIG.to_dict(), no_longer_a_field=1)
    assert config_mismatches(removed, CONFIG) == (["no_longer_a_field"], [])


def test_other_structure_is_rejected(tmp_path, state):
    save(tmp_path, state)
    wrong = state.replace(key=np.zeros((3, 2), np.uint32))
    with pytest.raises(CheckpointError, match=r"does not fit the target structure: leaf \.key"):
        restore(tmp_path, wrong)
    with pytest.raises(CheckpointError, match="leaves recorded"):
        restore(tmp_path, {"a": np.zeros(2)})


def _data_files(step_dir: Path) -> list[Path]:
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.stat().st_size > 1000]
    return sorted(files, key=lambda p: -p.stat().st_size)


def _flip(path: Path, offset: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    i = len(data) // 2 if offset is None else offset
    data[i] ^= 0x5A
    path.write_bytes(bytes(data))


# orbax's failed reads can leave a tensorstore callback on a closed event loop (harmless noise)
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["truncate_data", "flip_data", "delete_data", "edit_logs",
                                    "break_meta_json"])
def test_damaged_checkpoint_is_rejected(tmp_path, state, damage):
    step_dir = save(tmp_path, state)
    files = _data_files(step_dir)
    meta = step_dir / "meta" / "metadata"
    if damage == "truncate_data":
        with open(files[0], "r+b") as f:
            f.truncate(files[0].stat().st_size // 2)
    elif damage == "flip_data":
        _flip(files[0])
    elif damage == "delete_data":
        files[0].unlink()
    elif damage == "edit_logs":  # valid JSON, different content: only the checksum can tell
        text = meta.read_text()
        assert "-1.25" in text
        meta.write_text(text.replace("-1.25", "-1.5"))
    elif damage == "break_meta_json":
        meta.write_text(meta.read_text()[:-20])
    with pytest.raises(CheckpointError, match="damaged"):
        restore(tmp_path, state)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_flipped_byte_anywhere_is_never_restored_silently(tmp_path, state):
    """For every file of the array store: a flipped byte either raises or was in bytes that orbax does
    not read (then the restored state is still exact). Orbax alone returns wrong values silently."""
    raised = k = 0
    while True:
        step_dir = save(tmp_path, state)  # a fresh copy; file names differ between saves: pick by rank
        files = sorted((p for p in (step_dir / "state").rglob("*") if p.is_file()),
                       key=lambda p: (p.parent.name, -p.stat().st_size, p.name))
        if k >= len(files):
            break
        _flip(files[k])
        k += 1
        try:
            restored = restore(tmp_path, state)
        except CheckpointError:
            raised += 1
        else:
            assert_identical(restored.state, state)
    assert raised >= 2


def test_crash_before_finalisation_leaves_no_complete_checkpoint(tmp_path, state):
    """A writer killed after writing all of step 1's data but before orbax's rename: step 1 is never
    listed or restored, step 0 restores intact, and step 1 can be written again afterwards."""
    save(tmp_path, state, step=0)
    script = textwrap.dedent(f"""
        import os, numpy as np
        from orbax.checkpoint._src.path import atomicity
        from uavjax.checkpoint import Checkpointer
        from uavjax.config import TrainConfig
        from uavjax.envs.uav_env import EnvConfig

        async def crash(self, *args, **kwargs):
            os._exit(17)

        atomicity.AtomicRenameTemporaryPath.finalize = crash
        tree = {{"a": np.arange(1000.0)}}
        Checkpointer({str(tmp_path)!r}).save(1, tree, config=TrainConfig(), seeds=[0])
        print("not reached")
    """)
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 17, proc.stderr[-2000:]
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith("1")]
    assert leftovers and all("tmp" in name for name in leftovers)
    with Checkpointer(tmp_path) as ckpt:
        assert ckpt.steps == [0]
    assert_identical(restore(tmp_path, state).state, state)
    save(tmp_path, state, step=1)
    with Checkpointer(tmp_path) as ckpt:
        assert ckpt.steps == [0, 1]


def test_metadata_is_plain_json(tmp_path, state):
    step_dir = save(tmp_path, state)
    meta = json.loads((step_dir / "meta" / "metadata").read_text())
    assert meta["config"] == json.loads(json.dumps(CONFIG.to_dict()))
    assert meta["seeds"] == list(SEEDS) and len(meta["sha256"]) == 64
    assert meta["leaves"][0]["path"].startswith(".agent.actor")
    assert not any(name.endswith((".pkl", ".pickle")) for name in os.listdir(step_dir))


def test_a_cluster_members_helper_process_writes_the_same_checkpoint(tmp_path, state):
    """ClusterCheckpointer (a jax.distributed member's checkpointer) hands its saves to a helper
    process: the files are those of a plain Checkpointer (a plain one restores them exactly; same
    digest), keep-last-N holds, and a bad step reaches the member as CheckpointWriteError."""
    from uavjax.checkpoint import CheckpointWriteError
    from uavjax.cluster_checkpoint import ClusterCheckpointer

    with ClusterCheckpointer(tmp_path / "cluster", keep=2) as ckpt:
        for step in range(3):
            ckpt.save(step, state, config=CONFIG, seeds=SEEDS, logs=LOGS, extra={"k": 1})
        assert ckpt.steps == [1, 2]
        assert ckpt._writer.submit(os.getpid).result() != os.getpid()  # written elsewhere
    with ClusterCheckpointer(tmp_path / "broken") as ckpt:
        shutil.rmtree(tmp_path / "broken")
        (tmp_path / "broken").write_text("a file where the directory was")
        with pytest.raises(CheckpointWriteError, match="writing checkpoint step 4 .* no complete checkpoint"):
            ckpt.save(4, state, config=CONFIG, seeds=SEEDS)
    save(tmp_path / "plain", state, step=2)
    restored = restore(tmp_path / "cluster", state)
    assert restored.step == 2 and restored.extra == {"k": 1}
    assert_identical(restored.state, state)
    with Checkpointer(tmp_path / "cluster") as a, Checkpointer(tmp_path / "plain") as b:
        assert a.read_meta(2)["sha256"] == b.read_meta(2)["sha256"]
