"""Training on the quadrotor task: the task registry, configs, networks, terminations, the trainer's
restarts, experts from Lee's controller, saved policies and the command line.

Tiny sizes throughout (16-unit networks, 20-step episodes); numbers are checked against independent
computations (numpy division, the TD target by hand, Lee's law applied to the stored observation).
"""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavjax
from uavjax import evaluation, experts, replay
from uavjax.agents.td3 import Transitions, make_agent
from uavjax.config import TrainConfig
from uavjax.envs import EnvConfig, QuadrotorConfig
from uavjax.envs import quadrotor as quad
from uavjax.envs.tasks import TASKS, task_of
from uavjax.errors import ConfigError
from uavjax.networks import input_features, window_inputs
from uavjax.quadrotor_control import TUNED_GAINS, lee_controller
from uavjax.runner import run_training
from uavjax.trainer import make_train
from uavjax import presets

STEPS = 20
ENV = QuadrotorConfig(episode_steps=STEPS, reference_distribution="train", initial_state="random")
TINY = dict(window=1, episodes=8, num_envs=4, batch_size=16, buffer_steps=40, warmup_steps=4,
            actor_freeze_steps=0, actor_hidden=(16,), critic_hidden=(16,), lstm_size=8, bc_steps=5,
            bc_batch_size=8, chunk_rounds=1, actor_lr_ramp_steps=0)


def test_task_registry():
    assert task_of(EnvConfig()) is TASKS["paper"] and task_of(ENV) is TASKS["quadrotor"]
    with pytest.raises(ConfigError, match="env config"):
        task_of(object())
    q = TASKS["quadrotor"]
    assert (q.action_size, q.action_bound, q.observation_size(ENV)) == (4, 1.0, 34)
    assert q.observation_size(ENV.replace(privileged_observation=True)) == 34 + quad.PRIVILEGED_SIZE
    assert q.actor_observation_size(ENV.replace(privileged_observation=True)) == 34


def test_config_round_trip_and_task_defaults():
    c = presets.load(algorithm="td3", env=ENV, **TINY)
    assert c.task == "quadrotor" and c.gamma == 0.99 and c.exploration_noise == 0.2
    d = json.loads(json.dumps(c.to_dict()))
    assert d["task"] == "quadrotor" and TrainConfig.from_dict(d) == c
    paper = presets.load(algorithm="td3")
    assert "task" not in paper.to_dict() and paper.gamma == 0.95 and paper.exploration_noise == 1.0
    with pytest.raises(ConfigError, match="exploring_start_velocity"):
        presets.load(algorithm="td3", env=ENV, exploring_start_velocity=1.0, **TINY)
    with pytest.raises(ConfigError, match="TrainConfig.env"):
        TrainConfig(algorithm="td3", env={"dt": 0.01})


def test_quadrotor_config_dict_round_trip():
    c = QuadrotorConfig(trajectory="circle", trajectory_params={"radius": 0.7}, inertia=(1e-5, 2e-5, 3e-5),
                        preview_steps=(3, 6), mass_spread=0.1)
    assert QuadrotorConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ConfigError, match="unknown QuadrotorConfig field"):
        QuadrotorConfig.from_dict({"wind": 1.0})
    e = c.evaluation_config()
    assert (e.reference_distribution, e.initial_state, e.mass_spread) == ("none", "reference", 0.0)


def test_input_features_divide_by_the_task_scale():
    scale = quad.observation_scale(ENV)
    assert len(scale) == 34 and scale[:3] == (0.1,) * 3 and scale[-3:] == (2 * 0.3,) * 3
    rng = np.random.default_rng(0)
    window = rng.normal(size=(5, 2, 34 + 16)).astype(np.float32)
    got = np.asarray(input_features(jnp.asarray(window), 0.01, scale))
    np.testing.assert_allclose(got, window[..., :34] / np.asarray(scale), rtol=1e-6)
    flat = np.asarray(window_inputs(jnp.asarray(window), 0.01, scale))  # the critic's: + extras
    want = np.concatenate([window[..., :34] / np.asarray(scale), window[..., 34:]], -1).reshape(5, -1)
    np.testing.assert_allclose(flat, want, rtol=1e-6)


def test_td_target_does_not_bootstrap_past_a_termination():
    config = presets.load(algorithm="td3", env=ENV, **TINY)
    agent = make_agent(config)
    state = agent.init(jax.random.PRNGKey(0))
    hp = config.hyperparams().replace(target_noise=jnp.float32(0.0))
    rng = np.random.default_rng(1)
    obs = jnp.asarray(rng.normal(size=(3, 1, 34)), jnp.float32)
    batch = Transitions(obs_window=obs, action=jnp.zeros((3, 4)), reward=jnp.asarray([-1.0, -2.0, -3.0]),
                        next_obs_window=obs, done=jnp.asarray([1.0, 1.0, 0.0]),
                        terminal=jnp.asarray([1.0, 0.0, 0.0]))
    y = np.asarray(agent.td_target(state, batch, hp, jax.random.PRNGKey(1)))
    # By hand: y = r + γ (1 - terminal) min_i Q'_i(s', π'(s')), in Q units (value transform undone).
    from uavjax.agents.td3 import squash, unsquash
    a = agent.act(state.actor_target, obs)
    z = np.asarray(agent.q_values(state.critic_target, agent.critic_inputs(state.actor, obs), a)).min(0)
    q_next = np.asarray(unsquash(jnp.asarray(z), agent.value_scale))
    want = np.asarray([-1.0, -2.0, -3.0]) + 0.99 * np.asarray([0.0, 1.0, 1.0]) * q_next
    np.testing.assert_allclose(np.asarray(unsquash(jnp.asarray(y), agent.value_scale)), want, rtol=1e-4,
                               atol=1e-6)
    assert np.isclose(np.asarray(squash(jnp.asarray(-1.0), agent.value_scale)), y[0])


def test_replay_keeps_terminations_through_n_step_samples():
    state = replay.init(8, 1, 2, 1)
    for t in range(4):  # one episode of 4 steps ending in a termination
        state = replay.add(state, jnp.full((1, 2), t, jnp.float32), jnp.zeros((1, 1)), jnp.ones(1),
                           jnp.full((1, 2), t + 1, jnp.float32), jnp.asarray([float(t == 3)]),
                           jnp.asarray([t]), terminal=jnp.asarray([float(t == 3)]))
    one = replay.sample(state, jax.random.PRNGKey(0), 64, 1)
    np.testing.assert_array_equal(np.asarray(one.terminal), np.asarray(one.obs_window[:, 0, 0] == 3, np.float32))
    three = replay.sample(state, jax.random.PRNGKey(0), 64, 1, n_step=3, gamma=0.5)
    reaches_end = np.asarray(three.obs_window[:, 0, 0]) + np.asarray(three.horizon) - 1 == 3
    np.testing.assert_array_equal(np.asarray(three.terminal), reaches_end.astype(np.float32))
    assert np.all(np.asarray(replay.sample(replay.add(replay.init(4, 1, 2, 1), *(
        jnp.zeros((1, 2)), jnp.zeros((1, 1)), jnp.ones(1), jnp.zeros((1, 2)), jnp.ones(1),
        jnp.zeros(1, jnp.int32))), jax.random.PRNGKey(0), 4, 1).terminal) == 0.0)  # not given: 0


@pytest.fixture(scope="module")
def crashing_run():
    """A td3 chunk on a task where every episode crashes within a few steps (error bound 5 mm)."""
    config = presets.load(algorithm="td3", env=ENV.replace(max_position_error=0.005, initial_position_range=0.003),
                         **TINY)
    trainer = make_train(config)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), experts.placeholder(34, 4))
    state, (rounds, ev) = jax.jit(trainer.run_chunk)(state, jnp.int32(0))
    return config, jax.tree.map(np.asarray, state), jax.tree.map(np.asarray, rounds), ev


def test_trainer_restarts_terminated_envs_within_a_round(crashing_run):
    config, state, rounds, ev = crashing_run
    buf = state.replay
    n = int(buf.size)
    assert n == STEPS and np.all(np.isfinite(buf.obs[:n])) and np.all(rounds.nonfinite == 0.0)
    terminal, done, step = buf.terminal[:n], buf.done[:n], buf.step[:n]
    assert terminal.sum() > 4  # several crashes per env in 20 steps
    assert np.all(done[terminal > 0] == 1.0)
    # After a termination the env's next stored step starts a new episode: step index 0.
    rows, envs = np.nonzero(terminal[:-1] > 0)
    np.testing.assert_array_equal(step[rows + 1, envs], 0)
    # Elsewhere inside the round the step index counts on.
    cont = (done[:-1] == 0)
    np.testing.assert_array_equal(step[1:][cont], step[:-1][cont] + 1)
    # The evaluation holds the crashed state: finite, and the return counts the penalty once.
    assert np.isfinite(float(ev.position_mae)) and float(ev.return_) > -2 * config.env.termination_penalty


def test_rollout_holds_the_state_after_done():
    env = quad.QuadrotorEnv(ENV.replace(max_position_error=0.01, initial_state="reference",
                                        reference_distribution="none"))
    init = lambda obs: ()  # noqa: E731
    apply = lambda c, obs: (jnp.full(4, -1.0), c)  # noqa: E731  (motors off: falls, crashes)
    ep = jax.jit(lambda k: evaluation.rollout(env, init, apply, k, hold_after_done=True))(jax.random.PRNGKey(0))
    pos, reward = np.asarray(ep.position), np.asarray(ep.reward)
    crash = int(np.argmax(reward < -env.config.termination_penalty / 2))
    assert 0 < crash < STEPS - 1
    np.testing.assert_array_equal(pos[crash + 1:], np.broadcast_to(pos[crash], pos[crash + 1:].shape))
    assert np.all(reward[crash + 1:] == 0.0)


def test_lee_expert_dataset_and_bc_run(tmp_path):
    data = experts.build(ENV, [experts.controller_expert("lee", ENV)], 4, seed=3)
    assert data.observations.shape == (4, STEPS, 34) and data.actions.shape == (4, STEPS, 4)
    assert data.metadata["execution_noise_std"] == 0.4
    assert set(data.metadata["starts"]) == {"reference", "random"}
    # The label of each episode's first step is Lee's action on the stored observation.
    init, apply = lee_controller(ENV, "observation", TUNED_GAINS)
    for m in range(4):
        obs0 = data.observations[m, 0]
        np.testing.assert_allclose(np.asarray(apply(init(obs0), obs0)[0]), np.asarray(data.actions[m, 0]),
                                   rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="unknown for the quadrotor task"):
        experts.controller_expert("pd", ENV)
    config = presets.load(algorithm="td3_lstm_bc", env=ENV, **{**TINY, "window": 2})
    result = run_training(config, [0], tmp_path / "run", expert=data, progress=False)
    policy = uavjax.load_policy(result.seed_dirs[0])
    assert policy.config.task == "quadrotor" and policy.window == 2
    env = quad.QuadrotorEnv(ENV)
    obs = np.asarray(env.reset(jax.random.PRNGKey(0)).obs)
    action, carry = policy.act(policy.reset(obs), obs)
    assert action.shape == (4,) and carry.shape == (2, 34) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match=r"\(34,\)"):
        policy.act(policy.reset(obs), np.zeros(15, np.float32))
    paper = presets.load(algorithm="td3_bc", env=EnvConfig(episode_steps=STEPS), **TINY)
    with pytest.raises(ValueError, match="another task"):
        run_training(paper, [0], tmp_path / "other", expert=data, progress=False)


def test_cli_task_flags(tmp_path, capsys):
    from experiments.train import main

    assert main(["--out", str(tmp_path / "a"), "--task", "quadrotor", "--env.dt", "0.05"]) == 2
    assert "--env.dt sets the paper's task" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "b"), "--quadrotor.mass", "0.03"]) == 2
    assert "--quadrotor.mass needs --task quadrotor" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "c"), "--task", "quadrotor", "--algorithm", "td3_bc",
                 "--expert", "pd"]) == 2
    assert "lee, lee_firmware" in capsys.readouterr().err


def test_integral_observation_is_the_sum_of_observed_errors():
    cfg = ENV.replace(integral_observation=True, episode_steps=60, mass_spread=0.1)
    env = quad.QuadrotorEnv(cfg)
    layout = quad.observation_layout(cfg)
    assert env.observation_size == 37 and layout["position_error_integral"] == slice(34, 37)
    assert quad.observation_scale(cfg)[-3:] == (0.01,) * 3
    init, apply = lee_controller(env, "observation", TUNED_GAINS)

    def body(c, _):
        state, carry = c
        u, carry = apply(carry, state.obs)
        return (env.step(state, u), carry), (state.obs, carry.position_integral)

    state = env.reset(jax.random.PRNGKey(4))
    _, (obs, lee_integral) = jax.jit(lambda s: jax.lax.scan(body, (s, init(s.obs)), None, length=60))(state)
    obs = np.asarray(obs, np.float64)
    # By hand: I_t = dt · Σ_{s<t} e_p(s), from the observed errors themselves (I_0 = 0).
    want = np.concatenate([np.zeros((1, 3)), cfg.dt * np.cumsum(obs[:-1, 0:3], axis=0)])
    np.testing.assert_allclose(obs[:, 34:37], want, rtol=1e-4, atol=1e-7)
    # ... which is the integral Lee keeps in its own state (after the step's update: I_{t+1}).
    np.testing.assert_allclose(np.asarray(lee_integral)[:-1], obs[1:, 34:37], rtol=1e-5, atol=1e-8)


def test_quadrotor_study_verdicts_and_report():
    from experiments.studies import quadrotor as study
    from experiments.studies.quadrotor_report import render

    def s(rmse, crashes=0):
        return {"position": {"rmse": {"overall": rmse, "x": rmse, "y": rmse, "z": rmse},
                             "mae": {"overall": rmse, "x": rmse, "y": rmse, "z": rmse}},
                "crashes": crashes, "episodes": 1}

    refs = ("hover", "circle", "helix", "figure8_slow", "figure8", "figure8_agile")
    lee = {r: [s(0.010)] for r in refs}
    good = {**{r: [s(0.005), s(0.006)] for r in refs}, "figure8_slow": [s(0.0119), s(0.012)]}
    bad = {**good, "figure8_agile": [s(0.005), s(0.004, crashes=1)]}
    scores = {c: {**{label: lee for label in study.LEE_ROWS}, "good": good, "bad": bad}
              for c in ("nominal", "randomized")}
    verdict = study.acceptance(scores)
    assert all(verdict["good"].values())  # 0.012 <= 1.2 x 0.010 on the slow one
    assert not verdict["bad"]["nominal: agile < Lee"] and verdict["bad"]["nominal: slow <= 1.2 x Lee"]
    args = study.Args(seeds=2)
    data = {"args": study.args_dict(args), "scores": scores, "acceptance": {"Lee (re-tuned gains, observation)": verdict},
            "runs": {"nominal": {"td3_bc": {"dirs": ["a", "b"], "timing": {"compile": 1, "run": 2}}}}}
    text = render(data)
    assert "| good | 5.50 (6.00) |" in text and "**1/2 crashed**" in text
    assert "- bad against Lee (re-tuned gains, observation): NOT met: nominal: agile < Lee" in text
    assert study.train_config(args, "randomized", "td3_bc").env.mass_spread == 0.1
    with pytest.raises(ValueError, match="vehicles"):
        study.train_env(args, "heavy")


def test_training_families_restrict_the_drawn_references():
    from uavjax.envs import quadrotor_references as qref

    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    eight = jax.vmap(lambda k: qref.sample_training(k, ("figure8",)))(keys)
    # The lemniscate (a sin wt, (a/2) sin 2wt, 0): y at twice x's rate, no z motion.
    np.testing.assert_allclose(np.asarray(eight.rate[:, 1]), 2 * np.asarray(eight.rate[:, 0]), rtol=1e-6)
    assert np.all(np.asarray(eight.amplitude[:, 2]) == 0) and np.all(np.asarray(eight.amplitude[:, 0]) > 0)
    hover = jax.vmap(lambda k: qref.sample_training(k, ("hover",)))(keys)
    assert np.all(np.asarray(hover.amplitude) == 0)
    both = jax.vmap(lambda k: qref.sample_training(k, ("hover", "figure8")))(keys)
    moving = np.asarray(both.amplitude[:, 0]) > 0
    assert 16 < moving.sum() < 48  # about half of 64 each
    env = quad.QuadrotorEnv(ENV.replace(training_families=("figure8",)))
    ref = jax.vmap(env.reset)(keys[:8]).info["reference"]
    np.testing.assert_allclose(np.asarray(ref.rate[:, 1]), 2 * np.asarray(ref.rate[:, 0]), rtol=1e-6)
    with pytest.raises(ConfigError, match="training_families"):
        ENV.replace(training_families=("spiral",))
    with pytest.raises(ConfigError, match="training_families"):
        ENV.replace(training_families=())


def test_privileged_policy_acts_on_the_actor_part_alone(tmp_path):
    from uavjax.policy import Policy

    cfg = ENV.replace(privileged_observation=True)
    config = presets.load(algorithm="td3", env=cfg, **TINY)
    agent = make_agent(config)
    params = agent.init(jax.random.PRNGKey(2)).actor
    params = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(3), x.shape), params)
    policy = Policy(config, params)
    assert (policy.agent.observation_size, policy.actor_observation_size) == (50, 34)
    obs = np.asarray(quad.QuadrotorEnv(cfg).reset(jax.random.PRNGKey(0)).obs)
    full, _ = policy.act(policy.reset(obs), obs)
    part, _ = policy.act(policy.reset(obs[:34]), obs[:34])
    np.testing.assert_array_equal(full, part)  # the critic's extras never reach the actor
    assert np.any(full != 0)
    with pytest.raises(ValueError, match="or the actor's part, 34"):
        policy.act(policy.reset(obs), obs[:20])


def test_dagger_relabels_the_students_states_with_lee():
    env = quad.QuadrotorEnv(ENV.replace(episode_steps=30))
    lee = experts.controller_expert("lee", env.config)
    motors_off = ("off", lambda obs: (), lambda c, obs: (jnp.full(4, -1.0), c))
    hover = ("hover", lambda obs: (), lambda c, obs: (jnp.full(4, quad.hover_command(env.config)), c))
    data, crashed = experts.relabel(env, lee, hover, jax.random.PRNGKey(0), 3, expert_share=0.0)
    assert data.observations.shape == (3, 30, 34) and not crashed.any()
    # By hand: Lee run over the stored observations (its integrators follow the student's states).
    init, apply = lee[1], lee[2]
    for m in range(3):
        carry = init(data.observations[m, 0])
        for t in range(30):
            label, carry = apply(carry, data.observations[m, t])
            # float32, eager here against fused in the compiled collection: a few 1e-6 apart
            np.testing.assert_allclose(np.asarray(label), np.asarray(data.actions[m, t]), rtol=1e-4, atol=2e-5)
    # The student's commands were executed: the next observation's last action is the hover command.
    np.testing.assert_allclose(np.asarray(data.observations[:, 1:, 18:22]), quad.hover_command(env.config),
                               rtol=1e-6)
    # Lee executing (share 1) keeps its own last action in the observation.
    lee_run, _ = experts.relabel(env, lee, hover, jax.random.PRNGKey(0), 1, expert_share=1.0)
    np.testing.assert_allclose(np.asarray(lee_run.observations[0, 1:, 18:22]),
                               np.clip(np.asarray(lee_run.actions[0, :-1]), -1, 1), rtol=1e-5, atol=1e-6)
    # A student that crashes is flagged, and its rows after the crash repeat the crash state.
    fall = quad.QuadrotorEnv(ENV.replace(episode_steps=30, max_position_error=0.005))
    bad, crashed = experts.relabel(fall, experts.controller_expert("lee", fall.config), motors_off,
                                   jax.random.PRNGKey(1), 2, expert_share=0.0)
    assert crashed.all()
    assert np.all(np.asarray(bad.observations[:, -1]) == np.asarray(bad.observations[:, -2]))


def test_the_saved_evaluation_holds_a_crashed_vehicle_as_the_chunk_evaluations_do(tmp_path):
    # A 2 cm error bound: the untrained actor's evaluation episode ends early, after which both the
    # chunk evaluation and metrics.json hold the state (a free-falling vehicle would add metres).
    env = ENV.replace(max_position_error=0.02, episode_steps=60)
    config = presets.load(algorithm="td3", env=env, **{**TINY, "actor_init_scale": 0.5})
    result = run_training(config, [0], tmp_path, progress=False)
    final = result.metrics[0]["evaluation"]["position"]["mae"]["overall"]
    assert final == pytest.approx(result.logs["eval"]["position_mae"][0][-1], rel=1e-5)
    assert final < 0.1
