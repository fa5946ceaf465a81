"""Saved policies (uavjax.policy): exact actions after a save/load round trip, single observations and
batches, the functional form, and rejection of damaged or mismatched files."""
from __future__ import annotations

import json
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavjax
from uavjax import evaluation
from uavjax.agents.td3 import make_agent
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig, UAVTrackingEnv
from uavjax.policy import META_FILE, PARAMS_FILE, Policy, PolicyError, load_policy, save_policy
from uavjax.trainer import window_policy
from uavjax import presets

ENV = EnvConfig(episode_steps=12)


def config_for(algorithm: str) -> TrainConfig:
    # The published learner: its actors start away from zero, so that equal actions say something.
    return presets.load(algorithm=algorithm, overlays=("published",), env=ENV, window=4 if "lstm" in algorithm else 1,
                       episodes=16, num_envs=4, batch_size=16, buffer_steps=40, warmup_steps=4,
                       actor_freeze_steps=0, actor_hidden=(16,), critic_hidden=(16,), lstm_size=8,
                       bc_steps=0, bc_regularisation="none", chunk_rounds=2)


_PARAMS: dict = {}


def random_params(config: TrainConfig, seed: int = 0):
    """Actor parameters with O(1) entries, so that actions are far from 0 and any slip shows."""
    if (config.algorithm, seed) not in _PARAMS:
        agent = make_agent(config)

        @jax.jit
        def make(key):
            params = agent.actor.init(key, jnp.zeros((1, agent.window, 15)))
            leaves, treedef = jax.tree.flatten(params)
            keys = jax.random.split(jax.random.fold_in(key, 1), len(leaves))
            return jax.tree.unflatten(treedef, [0.5 * jax.random.normal(k, x.shape)
                                                for k, x in zip(keys, leaves)])

        _PARAMS[config.algorithm, seed] = make(jax.random.PRNGKey(seed))
    return _PARAMS[config.algorithm, seed]


def observations(n: int, batch: tuple = (), seed: int = 1) -> np.ndarray:
    return np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (n,) + batch + (15,)), np.float32)


@pytest.fixture(scope="module", params=["td3_lstm", "td3"])
def saved(request, tmp_path_factory):
    config = config_for(request.param)
    params = random_params(config)
    path = save_policy(tmp_path_factory.mktemp(request.param) / "policy", config, params,
                       metadata={"seed": 7})
    return config, params, path, load_policy(path)


def reference_actions(config, params, obs_seq):
    """The training code's policy (trainer.window_policy on the in-memory parameters), step by step."""
    init, apply = window_policy(make_agent(config), params)
    apply = jax.jit(apply)
    carry, actions = init(jnp.asarray(obs_seq[0])), []
    for obs in obs_seq:
        action, carry = apply(carry, jnp.asarray(obs))
        actions.append(np.asarray(action))
    return np.stack(actions)


def run_policy(policy: Policy, obs_seq):
    carry, actions = policy.reset(obs_seq[0]), []
    for obs in obs_seq:
        action, carry = policy.act(carry, obs)
        actions.append(action)
    return np.stack(actions), carry


def test_exported():
    assert uavjax.load_policy is load_policy and uavjax.Policy is Policy


def test_loaded_policy_gives_the_training_actions(saved):
    config, params, _, policy = saved
    obs = observations(7)
    actions, carry = run_policy(policy, obs)
    assert isinstance(actions, np.ndarray) and actions.dtype == np.float32 and actions.shape == (7, 6)
    assert np.abs(actions).max() > 0.1  # not a trivially zero policy
    np.testing.assert_array_equal(actions, reference_actions(config, params, obs))
    k = config.window
    np.testing.assert_array_equal(carry, obs[-k:])
    assert policy.window == k and policy.metadata == {"seed": 7}


def test_reset_fills_the_window_with_the_first_observation(saved):
    config, _, _, policy = saved
    obs = observations(1)[0]
    carry = policy.reset(obs)
    assert carry.shape == (config.window, 15)
    np.testing.assert_array_equal(carry, np.repeat(obs[None], config.window, 0))


def test_batch_of_observations(saved):
    config, params, _, policy = saved
    obs = observations(5, batch=(3,))  # [T, B, 15]
    carry = policy.reset(obs[0])
    assert carry.shape == (3, config.window, 15)
    batch_actions = []
    for o in obs:
        action, carry = policy.act(carry, o)
        assert action.shape == (3, 6)
        batch_actions.append(action)
    batch_actions = np.stack(batch_actions)
    for b in range(3):
        single, _ = run_policy(policy, obs[:, b])
        # A batched matmul (gemm) rounds differently from a single one (gemv): float32 rounding of
        # pre-activations of order 10 with these O(1) weights; the windows are identical.
        np.testing.assert_allclose(batch_actions[:, b], single, rtol=0, atol=5e-5)
    np.testing.assert_array_equal(carry, np.swapaxes(obs[-config.window:], 0, 1))


def test_shape_errors(saved):
    config, _, _, policy = saved
    with pytest.raises(ValueError, match=r"\(15,\) or \(B, 15\)"):
        policy.reset(np.zeros(14))
    with pytest.raises(ValueError, match="carry has shape"):
        policy.act(np.zeros((config.window, 15)), np.zeros((2, 15)))


def test_functional_form_scans_in_evaluation(saved):
    config, _, _, policy = saved
    env = UAVTrackingEnv(ENV)
    init, apply = policy.functional()
    episode = jax.jit(lambda key: evaluation.rollout(env, init, apply, key))(jax.random.PRNGKey(0))
    # The same episode driven step by step through the numpy interface.
    state = env.reset(jax.random.PRNGKey(0))
    carry, actions = policy.reset(np.asarray(state.obs)), []
    step = jax.jit(env.step)
    for _ in range(ENV.episode_steps):
        action, carry = policy.act(carry, np.asarray(state.obs))
        actions.append(action)
        state = step(state, jnp.asarray(action))
    np.testing.assert_allclose(np.asarray(episode.action), np.stack(actions), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(episode.position[-1]), np.asarray(state.pipeline_state.position),
                               rtol=1e-5, atol=1e-5)


def test_load_from_the_json_path_and_no_pickle(saved, monkeypatch):
    config, params, path, _ = saved

    def forbidden(*a, **k):
        raise AssertionError("pickle used")

    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    policy = load_policy(path / META_FILE)
    assert policy.config == config
    for a, b in zip(jax.tree.leaves(policy.params), jax.tree.leaves(params)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    meta = json.loads((path / META_FILE).read_text())
    assert meta["network"]["algorithm"] == config.algorithm and meta["network"]["window"] == config.window
    assert len(meta["params_sha256"]) == 64


def test_batched_parameters_are_refused(tmp_path):
    config = config_for("td3_lstm")
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), random_params(config))
    with pytest.raises(PolicyError, match="one seed's parameters"):
        save_policy(tmp_path / "p", config, stacked)


@pytest.fixture
def fresh(tmp_path):
    config = config_for("td3_lstm")
    return config, save_policy(tmp_path / "policy", config, random_params(config))


def _edit_json(path, fn):
    meta = json.loads((path / META_FILE).read_text())
    fn(meta)
    (path / META_FILE).write_text(json.dumps(meta))


@pytest.mark.parametrize("damage, message", [
    ("truncate_params", "SHA-256 does not match"),
    ("flip_params", "SHA-256 does not match"),
    ("delete_params", "actor.msgpack is missing"),
    ("delete_json", "policy.json is missing"),
    ("truncate_json", "not readable JSON"),
    ("network_disagrees", "disagrees with the stored config in \\['lstm_size'\\]"),
    ("config_and_network_changed", "does not match the network"),
    ("unknown_config_field", "cannot be rebuilt"),
    ("format_version", "unsupported policy format"),
])
def test_damaged_or_mismatched_policy_is_refused(fresh, damage, message):
    config, path = fresh
    params_file = path / PARAMS_FILE
    data = params_file.read_bytes()
    if damage == "truncate_params":
        params_file.write_bytes(data[: len(data) // 2])
    elif damage == "flip_params":
        params_file.write_bytes(data[:100] + bytes([data[100] ^ 1]) + data[101:])
    elif damage == "delete_params":
        params_file.unlink()
    elif damage == "delete_json":
        (path / META_FILE).unlink()
    elif damage == "truncate_json":
        text = (path / META_FILE).read_text()
        (path / META_FILE).write_text(text[: len(text) // 2])
    elif damage == "network_disagrees":
        _edit_json(path, lambda m: m["network"].update(lstm_size=16))
    elif damage == "config_and_network_changed":  # consistent JSON, but the parameters are of lstm 8
        def both(m):
            m["network"]["lstm_size"] = 16
            m["train_config"]["lstm_size"] = 16
        _edit_json(path, both)
    elif damage == "unknown_config_field":
        _edit_json(path, lambda m: m["train_config"].update(no_such_field=1))
    elif damage == "format_version":
        _edit_json(path, lambda m: m.update(format_version=99))
    with pytest.raises(PolicyError, match=message):
        load_policy(path)


def test_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nothing")


def test_load_policy_takes_a_seed_directory(tmp_path):
    """``uavjax.load_policy`` accepts the seed directory the command lines print
    (``DIR/<algorithm>/seed_<i>``) as well as its ``policy/`` folder and its ``policy.json``."""
    config = config_for("td3")
    seed_dir = tmp_path / "td3" / "seed_0"
    save_policy(seed_dir / "policy", config, random_params(config), metadata={"seed": 0})
    obs = observations(1)[0]
    actions = []
    for path in (seed_dir, seed_dir / "policy", seed_dir / "policy" / META_FILE, str(seed_dir)):
        policy = uavjax.load_policy(path)
        assert policy.path == seed_dir / "policy" and policy.metadata == {"seed": 0}
        actions.append(policy.act(policy.reset(obs), obs)[0])
    assert all(np.array_equal(a, actions[0]) for a in actions)
    with pytest.raises(PolicyError, match="policy.json is missing"):
        uavjax.load_policy(tmp_path / "td3")  # neither a policy nor a seed directory
