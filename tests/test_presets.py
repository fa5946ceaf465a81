"""The presets as data: every file complete, the values written out here (not read from the files),
the order preset < overlay < fields, and clear errors."""
import dataclasses
import tomllib

import pytest

from uavjax import presets
from uavjax.config import ALGORITHM_TRAITS, ALGORITHMS, TrainConfig
from uavjax.envs.quadrotor_config import QuadrotorConfig
from uavjax.envs.tasks import TASKS
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import ConfigError

FIELDS = {f.name for f in dataclasses.fields(TrainConfig)} - {"env"}


@pytest.mark.parametrize("task", sorted(TASKS))
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_every_preset_file_holds_every_field_and_round_trips(task, algorithm):
    with open(presets.PRESET_DIR / task / f"{algorithm}.toml", "rb") as f:
        data = tomllib.load(f)
    assert set(data) == FIELDS and data["algorithm"] == algorithm
    config = presets.load(algorithm, task)
    assert config.task == task and config.env == TASKS[task].config_type()
    assert TrainConfig.from_dict(config.to_dict()) == config


def test_the_dataclass_defaults_are_td3_on_the_paper_task():
    assert TrainConfig() == presets.load("td3") == presets.load("td3", "paper", env=EnvConfig())


def test_paper_task_presets_written_out():
    c = {a: presets.load(a) for a in ALGORITHMS}
    assert {a: c[a].episodes for a in ALGORITHMS} == {
        "ddpg": 6400, "td3": 6400, "td3_lstm": 4800, "td3_bc": 4800, "td3_lstm_bc": 11200}
    assert {a: c[a].window for a in ALGORITHMS} == {
        "ddpg": 1, "td3": 1, "td3_lstm": 2, "td3_bc": 1, "td3_lstm_bc": 2}
    assert {a: c[a].actor_init_damping for a in ALGORITHMS} == {
        "ddpg": 0.3, "td3": 0.3, "td3_lstm": 0.3, "td3_bc": 0.0, "td3_lstm_bc": 0.0}
    assert {a: c[a].bc_regularisation for a in ALGORITHMS} == {
        "ddpg": "none", "td3": "none", "td3_lstm": "none", "td3_bc": "qfilter", "td3_lstm_bc": "qfilter"}
    assert {a: c[a].policy_delay for a in ALGORITHMS} == {
        "ddpg": 2, "td3": 2, "td3_lstm": 2, "td3_bc": 2, "td3_lstm_bc": 3}
    assert {a: c[a].critic_history for a in ALGORITHMS} == {
        "ddpg": "full", "td3": "full", "td3_lstm": "target", "td3_bc": "full", "td3_lstm_bc": "full"}
    for config in c.values():
        assert (config.actor_lr, config.tau, config.exploration_noise, config.exploration_noise_min,
                config.target_noise, config.target_noise_clip, config.gamma) == (
            1e-4, 0.1, 1.0, 0.1, 0.1, 0.25, 0.95)
        assert (config.target_update, config.critic_value_scale, config.actor_freeze_steps,
                config.actor_lr_ramp_steps, config.actor_lr_final_fraction,
                config.exploring_start_velocity) == ("every_update", 0.01, 1000, 6000, 0.1, 2.0)


def test_quadrotor_presets_written_out():
    for a in ALGORITHMS:
        c = presets.load(a, "quadrotor")
        assert (c.episodes, c.gamma, c.tau, c.exploration_noise, c.exploration_noise_min,
                c.target_noise, c.target_noise_clip, c.exploring_start_velocity, c.actor_init_damping,
                c.critic_history, c.policy_delay) == (3072, 0.99, 0.05, 0.2, 0.02, 0.05, 0.1, 0.0, 0.0,
                                                      "full", 2)
        assert c.window == (2 if ALGORITHM_TRAITS[a].lstm_actor else 1)


def test_published_overlay_is_the_published_learner():
    c = presets.load("td3", overlays=("published",))
    assert (c.actor_lr, c.tau, c.exploration_noise, c.exploration_noise_min, c.target_noise,
            c.target_noise_clip, c.actor_freeze_steps, c.chunk_rounds, c.actor_init_damping) == (
        1e-4, 0.005, 0.5, 0.5, 0.2, 0.5, 400, 16, 0.0)
    assert (c.target_update, c.critic_value_scale, c.actor_init_scale, c.actor_lr_ramp_steps,
            c.actor_lr_final_fraction, c.exploring_start_velocity) == ("with_actor", 0.0, 0.01, 0, 1.0, 0.0)
    assert not c.per_env_noise and c.training_env() == c.env
    bc = presets.load("td3_lstm_bc", overlays="published")
    assert (bc.window, bc.bc_regularisation, bc.policy_delay, bc.tau) == (8, "td3bc", 2, 0.005)
    assert presets.load("td3_lstm", overlays="published").critic_history == "full"
    q = presets.load("td3", "quadrotor", overlays="published")
    assert (q.exploration_noise, q.exploration_noise_min, q.target_noise, q.target_noise_clip, q.gamma) == (
        0.1, 0.1, 0.04, 0.1, 0.99)


def test_fields_beat_overlays_beat_the_preset():
    c = presets.load("td3_lstm_bc", overlays=("published",), window=5, episodes=64, num_envs=32)
    assert (c.window, c.episodes, c.tau, c.bc_regularisation) == (5, 64, 0.005, "td3bc")
    assert presets.load("td3", env=QuadrotorConfig(episode_steps=50)).gamma == 0.99


@pytest.mark.parametrize("call, message", [
    (lambda: presets.load("sac"), "preset algorithm = 'sac' is invalid: allowed one of"),
    (lambda: presets.load("td3", "boat"), "preset task = 'boat' is invalid"),
    (lambda: presets.load("td3", overlays=("fast",)), "overlay = 'fast' is invalid for the paper task: "
                                                      "allowed one of ('published',)"),
    (lambda: presets.load("td3", "paper", env=QuadrotorConfig()), "invalid for the paper preset"),
    (lambda: presets.load("td3", tau=2.0), "TrainConfig.tau = 2.0 is invalid"),
    (lambda: presets.load("td3", bogus=1), "bogus"),
])
def test_bad_preset_requests_are_named(call, message):
    with pytest.raises((ConfigError, TypeError)) as e:
        call()
    assert message in str(e.value)


def test_an_overlay_with_another_table_is_refused(tmp_path, monkeypatch):
    (tmp_path / "paper" / "overlays").mkdir(parents=True)
    (tmp_path / "paper" / "overlays" / "odd.toml").write_text('[all]\ntau = 0.2\n[sac]\ntau = 0.3\n')
    monkeypatch.setattr(presets, "PRESET_DIR", tmp_path)
    with pytest.raises(ConfigError, match="only the tables"):
        presets.overlay_fields("odd", "td3")


def test_algorithm_switches_are_registry_entries():
    assert {a: (t.lstm_actor, t.behaviour_cloning, t.num_critics) for a, t in ALGORITHM_TRAITS.items()} == {
        "ddpg": (False, False, 1), "td3": (False, False, 2), "td3_lstm": (True, False, 2),
        "td3_bc": (False, True, 2), "td3_lstm_bc": (True, True, 2)}
    assert TrainConfig(algorithm="ddpg", policy_delay=3).effective_policy_delay == 1
    assert float(TrainConfig(algorithm="ddpg").hyperparams().target_noise) == 0.0


def test_configs_saved_by_earlier_versions_load():
    d = presets.load("td3_bc").to_dict()
    d.update(recipe="paper", bc_regularisation="paper")
    del d["actor_init_damping"], d["critic_history"]
    c = TrainConfig.from_dict(d)
    assert (c.bc_regularisation, c.actor_init_damping, c.critic_history) == ("weighted", 0.0, "full")
