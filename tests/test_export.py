"""Exported policies (uavjax.export, experiments.export): ONNX in onnxruntime and the reloaded
StableHLO, each run in a process without uavjax, equal Policy.act within 1e-5 on 1000 observations
of real episodes (5 episodes of 200 steps, the carry carried across the steps), for a paper-task
TD3-LSTM-BC and a quadrotor TD3; the sidecars name the policy and the observation layout."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.export import main as export_main
from uavjax import presets
from uavjax.agents.td3 import make_agent
from uavjax.control import pd_controller
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.envs.tasks import task_of
from uavjax.envs.uav_env import OBSERVATION_LAYOUT, EnvConfig
from uavjax.export import common, export
from uavjax.io import json_digest
from uavjax.policy import load_policy, save_policy
from uavjax.quadrotor_control import lee_controller

EPISODES, STEPS = 5, 200
TOLERANCE = 1e-5
PAPER = EnvConfig(initial_state="random_offset")
CASES = {
    "paper_td3_lstm_bc": dict(algorithm="td3_lstm_bc", env=PAPER, window=4),
    "quadrotor_td3": dict(algorithm="td3", env=QuadrotorConfig(reference_distribution="train"), window=1),
    # An MLP whose newest frame reads the target's motion from the carry, with velocity feedback.
    "paper_td3_window": dict(algorithm="td3", env=PAPER, window=3, actor_init_damping=1.0),
}


def tiny_policy(path, algorithm: str, env, window: int, **fields):
    """A saved, freshly initialised tiny actor whose last layer starts large (actions far from 0)."""
    config = presets.load(algorithm=algorithm, env=env, window=window, actor_hidden=(16,),
                          critic_hidden=(16,), lstm_size=8, actor_init_scale=0.5, **fields)
    agent = make_agent(config)
    params = agent.actor.init(jax.random.PRNGKey(3), jnp.zeros((1, agent.window, agent.observation_size)))
    return load_policy(save_policy(path, config, params))


def episode_observations(env_config) -> np.ndarray:
    """``[EPISODES, STEPS, obs]``: what the task's controller (PD or Lee's) sees in its episodes."""
    env = task_of(env_config).make_env(env_config)
    init, apply = (pd_controller(env_config) if isinstance(env_config, EnvConfig)
                   else lee_controller(env_config, "observation"))

    def one(key):
        state = env.reset(key)

        def body(c, _):
            state, carry = c
            action, carry = apply(carry, state.obs)
            return (env.step(state, action), carry), state.obs

        return jax.lax.scan(body, (state, init(state.obs)), None, length=STEPS)[1]

    return np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(0), EPISODES)))


def policy_actions(policy, observations: np.ndarray) -> np.ndarray:
    """``Policy.act`` step by step over ``[B, T, obs]``, its carry carried: ``[B, T, A]``."""
    carry, actions = policy.reset(observations[:, 0]), []
    for t in range(observations.shape[1]):
        action, carry = policy.act(carry, observations[:, t])
        actions.append(action)
    return np.stack(actions, 1)


# Runs where a deployed policy runs: jax and onnxruntime, no uavjax; the carry is the graph's own.
DEPLOYED = textwrap.dedent("""
    import json, sys
    import jax, numpy as np, onnxruntime as ort

    out = {}
    for name, files in json.loads(sys.argv[1]).items():
        meta = json.load(open(files["onnx"] + ".json"))
        obs = np.load(files["observations"])[..., :meta["observation_size"]]
        session = ort.InferenceSession(files["onnx"])
        hlo = jax.export.deserialize(bytearray(open(files["stablehlo"], "rb").read()))
        stateful = meta["window"] > 1
        carry_onnx = carry_hlo = np.repeat(obs[:, :1], meta["window"], axis=1)
        onnx_actions, hlo_actions = [], []
        for t in range(obs.shape[1]):
            if stateful:
                a, carry_onnx = session.run(None, {"observation": obs[:, t], "carry_in": carry_onnx})
                b, carry_hlo = hlo.call(obs[:, t], carry_hlo)
            else:
                (a,), b = session.run(None, {"observation": obs[:, t]}), hlo.call(obs[:, t])
            onnx_actions.append(a)
            hlo_actions.append(np.asarray(b))
        out[name + "_onnx"], out[name + "_stablehlo"] = np.stack(onnx_actions, 1), np.stack(hlo_actions, 1)
        out[name + "_carry_onnx"], out[name + "_carry_stablehlo"] = carry_onnx, np.asarray(carry_hlo)
    assert "uavjax" not in sys.modules
    np.savez(sys.argv[2], **out)
""")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Per case: the policy, its episodes' observations, and the exports written by the command line."""
    root = tmp_path_factory.mktemp("export")
    cases, episodes = {}, {}
    for name, spec in CASES.items():
        policy = tiny_policy(root / name / "seed_0" / "policy", **spec)
        if repr(spec["env"]) not in episodes:
            episodes[repr(spec["env"])] = episode_observations(spec["env"])
        obs = episodes[repr(spec["env"])]
        np.save(root / f"{name}_obs.npy", obs)
        files = {"observations": str(root / f"{name}_obs.npy")}
        for fmt, suffix in (("onnx", ".onnx"), ("stablehlo", ".stablehlo")):
            files[fmt] = str(root / "out" / f"{name}{suffix}")
            assert export_main([str(root / name / "seed_0"), "--format", fmt, "--out", files[fmt]]) == 0
        cases[name] = dict(policy=policy, observations=obs, files=files)
    results = root / "deployed.npz"
    subprocess.run([sys.executable, "-c", DEPLOYED, json.dumps({k: c["files"] for k, c in cases.items()}),
                    str(results)], check=True, timeout=120)
    deployed = dict(np.load(results))
    return {k: dict(c, deployed=deployed, name=k) for k, c in cases.items()}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("fmt", ["onnx", "stablehlo"])
def test_exports_equal_policy_act_over_episodes(exported, case, fmt):
    c = exported[case]
    policy, obs = c["policy"], c["observations"]
    assert obs.shape[:2] == (EPISODES, STEPS) and np.all(np.isfinite(obs))
    want = policy_actions(policy, obs)
    got = c["deployed"][f"{case}_{fmt}"]
    assert got.shape == want.shape
    error = np.max(np.abs(got - want))
    print(f"{case} {fmt}: max |action - Policy.act| = {error:.2e} over {got.shape[0] * got.shape[1]} steps")
    assert error <= TOLERANCE
    assert np.std(want) > 0.1 * policy.agent.action_bound  # the actions say something
    assert np.mean(np.abs(want) > 0.99 * policy.agent.action_bound) < 0.5  # not all saturated
    n, k = policy.actor_observation_size, policy.window
    if k > 1:
        assert np.array_equal(c["deployed"][f"{case}_carry_{fmt}"], obs[:, -k:, :n])


def test_sidecar_names_the_policy_and_its_observation(exported):
    for case, c in exported.items():
        policy = c["policy"]
        stored = json.loads((policy.path / "policy.json").read_text())
        for fmt in ("onnx", "stablehlo"):
            meta = json.loads(open(c["files"][fmt] + ".json").read())
            assert meta["format"] == fmt and meta["algorithm"] == CASES[case]["algorithm"]
            assert meta["config_sha256"] == json_digest(policy.config.to_dict())
            assert meta["params_sha256"] == stored["params_sha256"]
            assert meta["window"] == policy.window and meta["observation_size"] == policy.actor_observation_size
            names = [t["name"] for t in meta["inputs"] + meta["outputs"]]
            assert names == (["observation", "carry_in", "action", "carry_out"] if policy.window > 1
                             else ["observation", "action"])
    paper = json.loads(open(exported["paper_td3_lstm_bc"]["files"]["onnx"] + ".json").read())
    assert paper["observation_layout"] == {k: [s.start, s.stop] for k, s in OBSERVATION_LAYOUT.items()}
    quad = json.loads(open(exported["quadrotor_td3"]["files"]["stablehlo"] + ".json").read())
    assert list(quad["observation_layout"]) == ["position_error", "velocity_error", "rotation", "body_rate",
                                                "last_action", "preview"]
    assert quad["observation_transform"]["input_scale"] == pytest.approx(
        exported["quadrotor_td3"]["policy"].agent.actor.input_scale)


def test_onnx_graph_is_named_checked_and_carries_the_sidecar(exported):
    import onnx

    from uavjax.export.onnx_export import OPSET

    model = onnx.load(exported["paper_td3_lstm_bc"]["files"]["onnx"])
    onnx.checker.check_model(model, full_check=True)
    assert [o.version for o in model.opset_import] == [OPSET]
    assert [i.name for i in model.graph.input] == ["observation", "carry_in"]
    assert [o.name for o in model.graph.output] == ["action", "carry_out"]
    props = {p.key: p.value for p in model.metadata_props}
    assert props["config_sha256"] == common.config_sha256(exported["paper_td3_lstm_bc"]["policy"])
    assert json.loads(props["observation_layout"])["target_position"] == [12, 15]


def test_c_format_goes_to_export_c_and_gets_a_sidecar(exported, tmp_path):
    policy = exported["paper_td3_lstm_bc"]["policy"]
    paths = export(policy, "c", tmp_path / "c")
    assert paths[-1] == tmp_path / "c.json" and all(p.exists() for p in paths)
    meta = json.loads(paths[-1].read_text())
    assert meta["format"] == "c" and meta["files"] == [f"c/{p.name}" for p in paths[:-1]]


@pytest.mark.parametrize("argv, message", [
    (["{missing}", "--format", "onnx", "--out", "{tmp}/x.onnx"], "no such file or directory"),
    (["{seed}", "--format", "pdf", "--out", "{tmp}/x.onnx"], "invalid choice 'pdf'"),
    (["{seed}", "--format", "onnx", "--out", "{tmp}"], "is a directory"),
])
def test_command_line_errors_are_one_line(exported, tmp_path, capsys, argv, message):
    seed = str(exported["quadrotor_td3"]["policy"].path.parent)
    argv = [a.format(missing=tmp_path / "nothing", seed=seed, tmp=tmp_path) for a in argv]
    if "pdf" in argv:  # tyro's parse error exits
        with pytest.raises(SystemExit) as exit_:
            export_main(argv)
        code = exit_.value.code
    else:
        code = export_main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: ") and message in err and "\n" not in err


@pytest.mark.parametrize("fmt, failing", [("onnx", "x.onnx"), ("stablehlo", "x.stablehlo.json"),
                                          ("c", "uavjax_policy.c")])
def test_a_full_disk_is_one_line_naming_the_file(exported, tmp_path, capsys, monkeypatch, fmt, failing):
    import errno

    from uavjax import io

    real = io.atomic_write

    def write(path, data):
        if path.name == failing:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(io, "atomic_write", write)
    seed = str(exported["quadrotor_td3"]["policy"].path.parent)
    out = tmp_path / ("x" if fmt == "c" else f"x.{fmt}")
    assert export_main([seed, "--format", fmt, "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: writing {tmp_path}") and f"{failing} failed (OSError: No space left" in err
    assert "\n" not in err and "no partial file is left" in err
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
