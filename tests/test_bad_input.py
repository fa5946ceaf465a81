"""Bad input gets a clear error, and nothing unsafe is used.

Every case here is one bad input and asserts what its error message says:

* configs: each field checked at construction, the error naming the field, the value and what is
  allowed (``TrainConfig``, ``EnvConfig``, ``from_dict``, ``replace``);
* the command line (``experiments.train``): a bad flag or value prints one line ``error: ...`` and
  exits 2, without a traceback, before anything is compiled or collected;
* files: damaged, foreign or non-finite expert datasets and policies are refused whole (nothing of
  them is returned), without unpickling anything;
* output directories: a run directory of another config is refused (unless overwrite), one under a
  regular file is refused before training, and a full disk (ENOSPC injected at the write) stops with
  a message naming what is kept; the rerun resumes and ends bit for bit where an undisturbed run ends.

The training cases reuse the configuration of tests/test_runner.py (one compile per session).
"""
from __future__ import annotations

import errno
import json
import os
import pickle
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavjax.programs as prog
from uavjax import experts
from uavjax.checkpoint import Checkpointer, CheckpointWriteError, ConfigMismatchError
from uavjax.config import ConfigError, TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.policy import META_FILE, PolicyError, load_policy, save_policy
from uavjax.runner import OutputError, run_training

from tiny_run import tiny_flags, CONFIG, EPISODE_STEPS, SEEDS, TINY, tiny_expert  # noqa: F401
ENV10 = EnvConfig(episode_steps=10)
SMALL = dict(algorithm="td3", env=ENV10, episodes=16, num_envs=4, batch_size=16, buffer_steps=40,
             warmup_steps=4, actor_hidden=(16,), critic_hidden=(16,))



EXPERT = tiny_expert()


# == configs ========================================================================================
def _from_dict_with(**extra):
    d = TrainConfig(**SMALL).to_dict()
    env = extra.pop("env", None)
    if env:
        d["env"].update(env)
    d.update(extra)
    return lambda: TrainConfig.from_dict(d)


CONFIG_CASES = {
    "unknown algorithm": (lambda: TrainConfig(algorithm="sac"),
                          "TrainConfig.algorithm = 'sac' is invalid: allowed one of ('ddpg', 'td3', "),
    "batch larger than the buffer": (lambda: TrainConfig(**dict(SMALL, batch_size=200)),
                                     "TrainConfig.batch_size = 200 is invalid: allowed <= "
                                     "buffer_steps * num_envs = 160"),
    "window 0": (lambda: TrainConfig(**dict(SMALL, window=0)),
                 "TrainConfig.window = 0 is invalid: allowed an integer >= 1"),
    "window longer than the episode": (lambda: TrainConfig(**dict(SMALL, window=12)),
                                       "TrainConfig.window = 12 is invalid: allowed <= "
                                       "env.episode_steps = 10"),
    "episodes not a multiple of num_envs": (lambda: TrainConfig(**dict(SMALL, episodes=18)),
                                            "TrainConfig.episodes = 18 is invalid: allowed a multiple "
                                            "of num_envs = 4"),
    "warm-up longer than the run": (lambda: TrainConfig(**dict(SMALL, warmup_steps=41)),
                                    "TrainConfig.warmup_steps = 41 is invalid: allowed <= the run's "
                                    "40 steps"),
    "bool as a learning rate": (lambda: TrainConfig(**dict(SMALL, actor_lr=True)),
                                "TrainConfig.actor_lr = True is invalid: allowed a number in (0, 1]"),
    "NaN discount": (lambda: TrainConfig(**dict(SMALL, gamma=float("nan"))),
                     "TrainConfig.gamma = nan is invalid: allowed a number in (0, 1]"),
    "negative noise": (lambda: TrainConfig(**dict(SMALL, exploration_noise=-0.1)),
                       "TrainConfig.exploration_noise = -0.1 is invalid: allowed a finite number >= 0"),
    "hidden sizes not a tuple": (lambda: TrainConfig(**dict(SMALL, actor_hidden=64)),
                                 "TrainConfig.actor_hidden = 64 is invalid: allowed a non-empty tuple "
                                 "of integers >= 1"),
    "string for a flag": (lambda: TrainConfig(**dict(SMALL, bootstrap_truncation="yes")),
                          "TrainConfig.bootstrap_truncation = 'yes' is invalid: allowed True or False"),
    "BC regularisation without BC": (lambda: TrainConfig(**dict(SMALL, bc_regularisation="weighted")),
                                     "TrainConfig.bc_regularisation = 'weighted' is invalid: allowed "
                                     "'none' unless the algorithm is td3_bc or td3_lstm_bc"),
    "unknown critic input": (lambda: TrainConfig(**dict(SMALL, critic_input="shared")),
                             "TrainConfig.critic_input = 'shared' is invalid: allowed one of "
                             "('own', 'actor_features')"),
    "env not an EnvConfig": (lambda: TrainConfig(env={"dt": 0.1}),
                             "TrainConfig.env = {'dt': 0.1} is invalid: allowed an env config of a task "
                             "(EnvConfig, QuadrotorConfig)"),
    "dt 0": (lambda: EnvConfig(dt=0), "EnvConfig.dt = 0.0 is invalid: allowed dt > 0 (seconds)"),
    "unknown trajectory": (lambda: EnvConfig(trajectory="lemniscate"),
                           "EnvConfig.trajectory = 'lemniscate' is invalid: allowed a registered "
                           "reference family (unknown trajectory 'lemniscate'; known trajectories: "
                           "['circle', "),
    "trajectory parameter not a number": (lambda: EnvConfig(trajectory_params={"radius": "big"}),
                                          "EnvConfig.trajectory_params = {'radius': 'big'} is invalid: "
                                          "allowed a mapping of parameter names to finite numbers"),
    "infinite trajectory parameter": (lambda: EnvConfig(trajectory_params={"radius": float("inf")}),
                                      "EnvConfig.trajectory_params = {'radius': inf} is invalid"),
    "trajectory parameters not pairs": (lambda: EnvConfig(trajectory_params=5),
                                        "EnvConfig.trajectory_params = 5 is invalid"),
    "unknown trajectory parameter": (lambda: EnvConfig(trajectory_params={"radus": 2.0}),
                                     "EnvConfig.trajectory_params = {'radus': 2.0} is invalid: allowed "
                                     "the parameters of 'spiral' only (trajectory 'spiral' has no "
                                     "parameter(s) ['radus']; its parameters are ['climb', 'radius', "
                                     "'rate'])"),
    "unknown integrator": (lambda: EnvConfig(integrator="rk4"),
                           "EnvConfig.integrator = 'rk4' is invalid: allowed one of ('explicit', "
                           "'semi_implicit')"),
    "unknown TrainConfig field in a stored dict": (_from_dict_with(batchsize=16),
                                                   "unknown TrainConfig field(s) ['batchsize']; known "
                                                   "fields: ['actor_freeze_steps'"),
    "unknown EnvConfig field in a stored dict": (_from_dict_with(env={"dtt": 0.1}),
                                                 "unknown EnvConfig field(s) ['dtt']; known fields: "
                                                 "['action_delay_steps'"),
    "bad value in a stored dict": (_from_dict_with(num_envs=0),
                                   "TrainConfig.num_envs = 0 is invalid: allowed an integer >= 1"),
    "unknown field in replace": (lambda: TrainConfig(**SMALL).replace(lr=0.1),
                                 "unknown TrainConfig field(s) ['lr']; known fields:"),
    "unknown field in EnvConfig.replace": (lambda: ENV10.replace(steps=5),
                                           "unknown EnvConfig field(s) ['steps']; known fields:"),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES))
def test_bad_config_value_names_the_field_the_value_and_what_is_allowed(case):
    make, message = CONFIG_CASES[case]
    with pytest.raises(ConfigError) as info:
        make()
    assert message in str(info.value)
    assert "\n" not in str(info.value)


# == the command line =================================================================================
CLI_FLAGS = ["--algorithm", "td3", "--seeds", "2", "--no-progress", "--env.episode-steps", "10",
             "--episodes", "16", "--num-envs", "4", "--batch-size", "16", "--buffer-steps", "40",
             "--warmup-steps", "4", "--actor-hidden", "16", "--critic-hidden", "16"]


def cli_config(*extra: str) -> TrainConfig:
    from experiments.cli import parse
    from experiments.train import Options, build_config

    return build_config(parse(Options, ["--out", "unused", *CLI_FLAGS, *extra], prog="t", description=""))


@pytest.fixture
def no_training(monkeypatch):
    """The CLI cases must fail before anything is compiled, trained or collected."""
    def forbidden(*args, **kwargs):
        raise AssertionError("reached training")

    monkeypatch.setattr(prog.Programs, "compile", forbidden)
    monkeypatch.setattr(experts, "collect", forbidden)


def run_cli(argv, capsys) -> tuple[int, str]:
    from experiments.train import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # tyro's parse errors (printed by experiments.cli in one line)
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert err and not any("Traceback" in line for line in err), err
    return rc, err[-1]


def _foreign_checkpoint(run_dir: Path, config: TrainConfig, seeds=(0, 1)) -> Path:
    """A checkpoint of ``config`` (any state will do: the refusal reads only the metadata)."""
    with Checkpointer(run_dir / "checkpoints") as ckpt:
        return ckpt.save(1, {"a": np.arange(3.0)}, config=config, seeds=seeds)


def _policy(tmp_path: Path, config: TrainConfig, name="policy", fill=None) -> Path:
    from uavjax.agents.td3 import make_agent

    agent = make_agent(config)
    params = agent.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, agent.window, 15)))
    if fill is not None:
        params = jax.tree.map(lambda x: jnp.full_like(x, fill), params)
    return save_policy(tmp_path / name, config, params, metadata={"seed": 0})


CLI_CASES = {
    # name: (extra argv (``{tmp}`` is the test's directory), expected rc, expected text in the line)
    "flag value not a number": (["--num-envs", "abc"], 2,
                                "error: Error parsing --num-envs: invalid literal for int() with base "
                                "10: 'abc' (see python -m experiments.train --help)"),
    "unknown flag": (["--num-env", "4"], 2, "error: Unrecognized options: --num-env"),
    "config value out of range": (["--env.dt", "-0.1"], 2,
                                  "error: EnvConfig.dt = -0.1 is invalid: allowed dt > 0 (seconds)"),
    "unknown algorithm": (["--algorithm", "sac"], 2, "error: invalid choice 'sac' for argument '--algorithm'"),
    "trajectory params not NAME=VALUE": (["--env.trajectory-params", "radius"], 2,
                                         "error: --env.trajectory-params: 'radius' is not NAME=VALUE "
                                         "with a number VALUE"),
    "no seeds": (["--seeds", "0"], 2, "error: --seeds = 0 is invalid: allowed an integer >= 1"),
    "negative first seed": (["--first-seed", "-1"], 2,
                            "error: --first-seed = -1 is invalid: allowed an integer >= 0"),
    "checkpoint every 0 chunks": (["--checkpoint-every", "0"], 2,
                                  "error: --checkpoint-every = 0 is invalid: allowed an integer >= 1"),
    "0 devices": (["--devices", "0"], 2, "error: --devices = 0 is invalid: allowed an integer >= 1"),
    "devices that jax did not start with": (["--devices", "2"], 2,
                                            "error: --devices 2 could not take effect: jax started with 1 "
                                            "CPU device(s)"),
    "negative checkpoint seconds": (["--checkpoint-seconds", "-1"], 2,
                                    "error: --checkpoint-seconds = -1.0 is invalid: allowed a number >= 0"),
    "expert file missing": (["--algorithm", "td3_bc", "--expert", "{tmp}/missing.npz"], 2,
                            "error: --expert '{tmp}/missing.npz': not a controller, directory or file"),
    "expert policy directory damaged": (["--algorithm", "td3_bc", "--expert", "{tmp}"], 2,
                                        "error: --expert {tmp}: {tmp} is not a complete policy"),
}


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_cli_bad_value_is_one_line_and_exit_2(case, tmp_path, capsys, no_training):
    extra, rc_expected, text = CLI_CASES[case]
    fill = lambda s: s.replace("{tmp}", str(tmp_path))  # noqa: E731
    rc, line = run_cli(["--out", tmp_path / "out", *CLI_FLAGS, *map(fill, extra)], capsys)
    assert rc == rc_expected and fill(text) in line, line


def test_cli_missing_out_is_one_line(capsys, no_training):
    rc, line = run_cli(CLI_FLAGS, capsys)
    assert rc == 2 and line.startswith("error: Required options: Missing from python -m experiments.train:")
    assert "--out PATH" in line


def test_cli_out_under_a_regular_file_is_refused_before_training(tmp_path, capsys, no_training):
    (tmp_path / "file.txt").write_text("x")
    rc, line = run_cli(["--out", tmp_path / "file.txt" / "sub", *CLI_FLAGS], capsys)
    assert rc == 2
    assert line.startswith(f"error: cannot write to the output directory {tmp_path / 'file.txt' / 'sub'} "
                           "(NotADirectoryError: Not a directory")


def test_cli_run_directory_of_another_config_is_refused_naming_the_fields(tmp_path, capsys, no_training):
    out = tmp_path / "out"
    old = cli_config("--critic-lr", "0.002", "--env.dt", "0.05")
    step_dir = _foreign_checkpoint(out / "td3", old)
    before = sorted(p.name for p in step_dir.rglob("*"))
    rc, line = run_cli(["--out", out, *CLI_FLAGS], capsys)
    assert rc == 2
    assert f"error: {out / 'td3'} holds another run, not overwritten: checkpoint" in line
    assert "differing fields: critic_lr (checkpoint 0.002, now 0.001), env.dt (checkpoint 0.05, now 0.1)" in line
    assert "--overwrite" in line
    assert sorted(p.name for p in step_dir.rglob("*")) == before  # untouched


def test_cli_run_directory_of_other_seeds_is_refused(tmp_path, capsys, no_training):
    out = tmp_path / "out"
    _foreign_checkpoint(out / "td3", cli_config(), seeds=(0, 1))
    rc, line = run_cli(["--out", out, *CLI_FLAGS, "--seeds", "3"], capsys)
    assert rc == 2 and "holds seeds [0, 1], not [0, 1, 2]" in line


def test_cli_finished_run_of_another_config_is_refused(tmp_path, capsys, no_training):
    """No checkpoints left, only the saved policies: they still say which config made them."""
    out = tmp_path / "out"
    _policy(out / "td3" / "seed_0", cli_config("--env.trajectory", "circle"))
    rc, line = run_cli(["--out", out, *CLI_FLAGS], capsys)
    assert rc == 2
    assert "seed_0/policy/policy.json was trained with a different config; differing fields: " \
           "env.trajectory (saved 'circle', now 'spiral')" in line


# == files ============================================================================================
def _expert_file(tmp_path: Path, dataset=EXPERT) -> Path:
    path = tmp_path / "expert.npz"
    experts.save(dataset, path)
    return path


def _write_npz(path: Path, observations, actions, meta: dict) -> Path:
    with open(path, "wb") as f:
        np.savez(f, observations=observations, actions=actions,
                 metadata=np.frombuffer(json.dumps(meta).encode(), np.uint8))
    return path


def _flip_in_array_data(path: Path) -> None:
    """Flip one byte inside the stored observations (an uncompressed .npz member)."""
    data = bytearray(path.read_bytes())
    obs = np.asarray(EXPERT.observations)
    i = data.find(obs.tobytes()[:64])
    assert i > 0
    data[i + 100] ^= 0x40
    path.write_bytes(bytes(data))


def _alter_values(path: Path) -> None:
    """Rewrite the file as a valid .npz with one observation changed and the old metadata (as an
    edit or a foreign tool would): only the dataset's own checksum can tell."""
    with np.load(path) as f:
        obs, actions, meta = f["observations"].copy(), f["actions"], f["metadata"]
    obs[0, 0, 0] += 1.0
    with open(path, "wb") as f:
        np.savez(f, observations=obs, actions=actions, metadata=meta)


@pytest.fixture
def no_pickle(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("pickle used")

    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", forbidden)


def test_expert_with_a_flipped_byte_is_refused(tmp_path, no_pickle):
    path = _expert_file(tmp_path)
    _flip_in_array_data(path)
    with pytest.raises(ValueError, match=r"is not a readable expert dataset \(BadZipFile: Bad CRC-32 "
                                         r"for file 'observations.npy'\)"):
        experts.load(path)


def test_expert_with_altered_values_is_refused(tmp_path, no_pickle):
    path = _expert_file(tmp_path)
    _alter_values(path)
    with pytest.raises(ValueError, match="checksum mismatch, the expert dataset is corrupted"):
        experts.load(path)


def test_expert_truncated_is_refused(tmp_path, no_pickle):
    path = _expert_file(tmp_path)
    path.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(ValueError, match=f"{path} is not a readable expert dataset"):
        experts.load(path)


def test_expert_holding_pickled_objects_is_refused_without_unpickling(tmp_path, no_pickle):
    path = tmp_path / "objects.npz"
    with open(path, "wb") as f:  # np.savez pickles object arrays (with the real pickle: not patched)
        np.savez(f, observations=np.array([{"evil": 1}], dtype=object), actions=np.zeros(1),
                 metadata=np.frombuffer(b"{}", np.uint8))
    with pytest.raises(ValueError, match="not a readable expert dataset .*allow_pickle=False"):
        experts.load(path)


def test_expert_that_is_not_an_npz_is_refused(tmp_path):
    path = tmp_path / "expert.npz"
    path.write_text("observations,actions\n1,2\n")
    with pytest.raises(ValueError, match="not a readable expert dataset"):
        experts.load(path)


def test_expert_of_the_wrong_shape_is_refused(tmp_path):
    obs, actions = np.zeros((2, 10, 15), np.float32), np.zeros((2, 9, 6), np.float32)
    path = _write_npz(tmp_path / "e.npz", obs, actions,
                      {"format_version": 1, "sha256": experts._digest(obs, actions)})
    with pytest.raises(ValueError, match=r"expected observations \[M, N, obs\] and actions \[M, N, A\], "
                                         r"got \(2, 10, 15\) and \(2, 9, 6\)"):
        experts.load(path)
    # A well-formed dataset of another task's sizes is refused by the run that would clone it.
    from uavjax.runner import prepare_expert

    other = experts.ExpertDataset(np.zeros((2, 10, 14), np.float32), np.zeros((2, 10, 6), np.float32))
    with pytest.raises(ValueError, match=r"observations of 14 and actions of 6 numbers; the paper task "
                                         r"of this config has 15 and 6"):
        prepare_expert(TrainConfig(algorithm="td3_bc"), other)


def test_expert_of_another_format_version_is_refused(tmp_path):
    obs, actions = np.asarray(EXPERT.observations), np.asarray(EXPERT.actions)
    path = _write_npz(tmp_path / "e.npz", obs, actions,
                      {"format_version": 99, "sha256": experts._digest(obs, actions)})
    with pytest.raises(ValueError, match="unsupported expert dataset format 99"):
        experts.load(path)


def test_expert_with_nan_is_refused_on_load_and_in_memory(tmp_path):
    bad = EXPERT.replace(actions=EXPERT.actions.at[1, 2, 3].set(jnp.nan))
    path = _expert_file(tmp_path, bad)  # a valid file (its checksum matches) of bad values
    with pytest.raises(ValueError, match="holds non-finite values"):
        experts.load(path)
    with pytest.raises(ValueError, match="the expert dataset's actions hold non-finite values"):
        run_training(CONFIG, SEEDS, tmp_path / "out", expert=bad, progress=False)


def test_cli_corrupted_expert_file_is_one_line(tmp_path, capsys, no_training):
    path = _expert_file(tmp_path)
    _alter_values(path)
    rc, line = run_cli(["--out", tmp_path / "out", *CLI_FLAGS, "--algorithm", "td3_bc", "--expert", path],
                       capsys)
    assert rc == 2 and line == f"error: {path}: checksum mismatch, the expert dataset is corrupted"


def test_policy_with_nan_parameters_is_refused(tmp_path):
    path = _policy(tmp_path, TrainConfig(**SMALL), fill=np.nan)  # its digest is right
    with pytest.raises(PolicyError, match=r"holds non-finite parameters \(NaN or inf\) in .*refusing"):
        load_policy(path)


def test_policy_pointing_outside_its_directory_is_refused(tmp_path):
    path = _policy(tmp_path, TrainConfig(**SMALL))
    meta = json.loads((path / META_FILE).read_text())
    meta["params_file"] = "../../etc/passwd"
    (path / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match=r"params_file '\.\./\.\./etc/passwd' is invalid: allowed "
                                          r"'actor\.msgpack'"):
        load_policy(path)


def test_run_training_under_a_regular_file_is_refused_before_compiling(tmp_path, monkeypatch):
    monkeypatch.setattr(prog.Programs, "compile", lambda self: pytest.fail("compiled"))
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(OutputError, match=r"cannot write to the output directory .*file\.txt/sub/td3_bc "
                                          r"\(NotADirectoryError"):
        run_training(CONFIG, SEEDS, tmp_path / "file.txt" / "sub", expert=EXPERT, progress=False)


# == training-time faults (the compiled configuration of tests/test_runner.py) =========================
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return run_training(CONFIG, SEEDS, tmp_path_factory.mktemp("reference"), expert=EXPERT,
                        progress=False)


def _same_results(a_dirs, b_dirs):
    for a, b in zip(a_dirs, b_dirs, strict=True):
        for name in ("policy/actor.msgpack", "policy/policy.json", "train_log.csv", "bc_loss.csv"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _enospc(path=""):
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # orbax's aborted writes
def test_disk_full_at_a_checkpoint_write_keeps_the_previous_one(reference, tmp_path, monkeypatch):
    """ENOSPC raised inside orbax while it writes checkpoint 2 (the arrays are already in its
    temporary directory, the metadata fails): a clear error, step 1 intact, no temporary left, and
    the rerun resumes from step 1 to the undisturbed result."""
    from orbax.checkpoint._src.handlers import json_checkpoint_handler as jch

    real = jch.JsonCheckpointHandler._save_fn

    async def save_fn(self, x, directory):
        if f"{os.sep}{CONFIG.num_chunks}.orbax-checkpoint-tmp" in str(directory):
            raise _enospc(directory / "metadata")
        return await real(self, x, directory)

    monkeypatch.setattr(jch.JsonCheckpointHandler, "_save_fn", save_fn)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tensorstore's aborted background writes
        with pytest.raises(CheckpointWriteError) as info:
            run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    message = str(info.value)
    ckpt_dir = tmp_path / CONFIG.algorithm / "checkpoints"
    assert f"writing checkpoint step {CONFIG.num_chunks} to {ckpt_dir} failed (OSError: [Errno 28] " \
           "No space left on device" in message
    assert "the latest complete checkpoint, step 1, is intact: rerun to resume from it" in message
    assert info.value.step == CONFIG.num_chunks and info.value.kept == 1
    with Checkpointer(ckpt_dir) as ckpt:  # (opening it also removes any leftover of the failed write)
        assert ckpt.steps == [0, 1]
    assert not [p.name for p in ckpt_dir.iterdir() if "tmp" in p.name]
    assert not list((tmp_path / CONFIG.algorithm).glob("seed_*"))

    monkeypatch.setattr(jch.JsonCheckpointHandler, "_save_fn", real)  # space freed
    again = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    assert again.resumed_from == 1 and again.complete
    _same_results(again.seed_dirs, reference.seed_dirs)


def test_cli_disk_full_while_writing_the_results_is_one_line_and_the_rerun_writes_them(
        reference, tmp_path, monkeypatch, capsys):
    from uavjax import policy as policy_module

    expert_path = _expert_file(tmp_path)
    flags = tiny_flags()
    out = tmp_path / "out"
    argv = ["--out", out, "--seeds", "2", "--expert", expert_path, "--no-progress", *flags]
    real = policy_module.atomic_write

    def write(path, data):
        if path.parent.parent.name == "seed_1" and path.name == "actor.msgpack":
            raise _enospc(path)
        return real(path, data)

    monkeypatch.setattr(policy_module, "atomic_write", write)
    rc, line = run_cli(argv, capsys)
    run_dir = out / CONFIG.algorithm
    assert rc == 1
    assert line.startswith(f"error: writing the results to {run_dir} failed (OSError: [Errno 28] No "
                           "space left on device")
    assert (f"the finished training is kept in checkpoint step {CONFIG.num_chunks} in "
            f"{run_dir / 'checkpoints'}: rerun the same command to write them") in line
    assert not (run_dir / "seed_1" / "policy" / "policy.json").exists()

    monkeypatch.setattr(policy_module, "atomic_write", real)
    from experiments.train import main

    assert main([str(a) for a in argv]) == 0
    _same_results([run_dir / f"seed_{s}" for s in SEEDS], reference.seed_dirs)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_all_checkpoints_damaged_starts_over_and_uses_none_of_them(reference, tmp_path):
    run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, stop_after_chunks=1)
    ckpt_dir = tmp_path / CONFIG.algorithm / "checkpoints"
    for step in ("0", "1"):  # valid JSON with one changed value: only the checksum can tell
        meta = ckpt_dir / step / "meta" / "metadata"
        data = json.loads(meta.read_text())
        data["logs"]["bc_loss"][0][0] += 1.0
        meta.write_text(json.dumps(data))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        again = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    skipped = [str(w.message) for w in record if str(w.message).startswith("skipping checkpoint step")]
    assert len(skipped) == 2 and all("is damaged: SHA-256 mismatch" in m for m in skipped), skipped
    assert skipped[0].startswith("skipping checkpoint step 1: ") and "step 0: " in skipped[1]
    assert again.resumed_from is None and again.complete
    _same_results(again.seed_dirs, reference.seed_dirs)


def test_overwrite_replaces_a_run_of_another_config(reference, tmp_path):
    old = CONFIG.replace(critic_lr=0.002)
    _foreign_checkpoint(tmp_path / CONFIG.algorithm, old)
    _policy(tmp_path / CONFIG.algorithm / "seed_7", old)
    with pytest.raises(ConfigMismatchError, match=r"holds another run, not overwritten: .*critic_lr "
                                                  r"\(checkpoint 0.002, now 0.001\)") as info:
        run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False)
    assert info.value.fields == ("critic_lr",)
    result = run_training(CONFIG, SEEDS, tmp_path, expert=EXPERT, progress=False, overwrite=True)
    assert result.complete and result.resumed_from is None
    assert not (tmp_path / CONFIG.algorithm / "seed_7").exists()
    _same_results(result.seed_dirs, reference.seed_dirs)
