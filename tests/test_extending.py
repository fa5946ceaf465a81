"""The examples of docs/extending.md, run as written: a new trajectory family, a new disturbance and a
new algorithm variant, each one registered function or class, checked against hand computations."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax import algorithms, control, suite
from uavjax.envs import EnvConfig, UAVTrackingEnv
from uavjax.envs.references import REFERENCES

STEPS = 20


# -- a trajectory family ------------------------------------------------------------------------------
@pytest.fixture
def line_family():
    from uavjax.envs import register_reference
    from uavjax.envs.references import Reference, stack

    @register_reference("line", speed=1.0, height=1.0)
    def line(t, speed, height):
        """A straight line along x at constant speed: p = (speed·t, 0, height)."""
        zero = jnp.zeros_like(t)
        return Reference(position=stack(speed * t, zero, height + zero),
                         velocity=stack(speed + zero, zero, zero),
                         acceleration=stack(zero, zero, zero))

    yield line
    REFERENCES.pop("line")


def test_a_new_trajectory_family_is_a_task_like_any_other(line_family):
    from uavjax.limit import optimal_control_limit

    config = EnvConfig(trajectory="line", trajectory_params={"speed": 2.0}, episode_steps=STEPS)
    env = UAVTrackingEnv(config)
    state = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_allclose(state.obs[12:15], [0.0, 0.0, 1.0])          # p_ref(0)
    for t in range(1, 4):
        state = env.step(state, jnp.zeros(6))
        np.testing.assert_allclose(state.info["target_position"], [2.0 * t * config.dt, 0.0, 1.0], rtol=1e-6)
        np.testing.assert_allclose(state.info["target_velocity"], [2.0, 0.0, 0.0])
    # The oracle PD knows the reference, the limit is computed for it: the PD reaches the limit's
    # order of error (both from rest, the start-up dominating) and never beats it.
    pd = control.evaluate_policy(config, *control.pd_controller(config, "oracle"))
    lim = optimal_control_limit(config, objective="l1").metrics["position"]["mae"]["overall"]
    assert lim <= pd["position"]["mae"]["overall"] <= 1.2 * lim


# -- a disturbance ----------------------------------------------------------------------------------
@pytest.fixture
def saturation():
    from uavjax.envs import ActionWrapper
    from uavjax.suite import Disturbance, register_disturbance

    class Saturation(ActionWrapper):
        """Actuators that saturate at ±limit before the environment's own ±5 clip."""

        limit = 2.0

        def action(self, state, action):
            return jnp.clip(action, -self.limit, self.limit)

    register_disturbance(Disturbance("saturation_2", "saturation ±2", {}, wrap=Saturation))
    yield Saturation
    suite.DISTURBANCES.pop("saturation_2")


def test_a_new_disturbance_is_one_wrapper_and_one_entry(saturation, tmp_path):
    config = EnvConfig(episode_steps=STEPS)
    env = saturation(UAVTrackingEnv(config))
    state = env.step(env.reset(jax.random.PRNGKey(0)), jnp.full(6, 4.0))
    # By hand: explicit Euler from rest, the action 4 executed as 2: v1 = 2·dt, p1 = 0 (old v).
    np.testing.assert_allclose(state.pipeline_state.velocity, [0.2, 0.2, 0.2], rtol=1e-6)
    np.testing.assert_allclose(state.pipeline_state.position, [0.0, 0.0, 0.0])
    assert env.config == config  # everything but the step passes through
    # The suite runs it as a matrix column (no policies here: the controller and limit rows).
    result = suite.evaluate_matrix({}, config, reference_names=["spiral/default"],
                                   disturbance_names=["none", "saturation_2"], pd_modes=("oracle",),
                                   log=lambda s: None)
    cells = result["cells"]["pd_oracle"]["spiral/default"]
    free, saturated = cells["none"]["position_mae"]["mean"], cells["saturation_2"]["position_mae"]["mean"]
    direct = control.evaluate_policy(config, *control.pd_controller(config, "oracle"))
    assert free == pytest.approx(direct["position"]["mae"]["overall"], rel=1e-5)
    assert saturated > free  # the start-up from rest needs more than 2 m/s²
    assert cells["saturation_2"]["position_mae"]["per_seed"] == [saturated]


# -- an algorithm variant ---------------------------------------------------------------------------
@pytest.fixture
def td3_nstep():
    entry = algorithms.register_algorithm("td3_nstep", base="td3", label="TD3 (3-step)",
                                          overrides={"n_step": 3}, description="TD3 with 3-step TD targets")
    yield entry
    algorithms.unregister_algorithm("td3_nstep")


def test_a_new_algorithm_variant_is_one_registry_entry(td3_nstep, tmp_path):
    from experiments.sweep import Options, make_plan
    from uavjax.agents.td3 import make_agent
    from uavjax.policy import save_policy

    plan = make_plan(Options(preset="smoke", algorithms=("td3_nstep", "td3")))
    assert plan.algorithms == ("td3", "td3_nstep") and plan.trained == ("td3", "td3_nstep")
    config = plan.configs["td3_nstep"]
    assert config.algorithm == "td3" and config.n_step == 3
    assert config.replace(n_step=1) == plan.configs["td3"]           # otherwise the preset's TD3
    with pytest.raises(ValueError, match="unknown algorithm 'nope'"):
        make_plan(Options(preset="smoke", algorithms=("nope",)))
    # A saved policy of the variant is found, labelled and evaluated by the suite.
    small = config.replace(env=EnvConfig(episode_steps=STEPS))
    actor = make_agent(small).init(jax.random.PRNGKey(0)).actor
    save_policy(tmp_path / "td3_nstep" / "seed_0" / "policy", small, actor)
    cond = suite.condition(small.env)
    result, _ = suite.evaluate_condition(tmp_path, cond, log=lambda s: None)
    assert list(result["rows"]) == ["td3_nstep", "pd_observation", "pd_oracle", "limit"]
    assert result["rows"]["td3_nstep"]["label"] == "TD3 (3-step)"
    # The registry refuses what would not train.
    with pytest.raises(ValueError, match="already registered"):
        algorithms.register_algorithm("td3_nstep", base="td3", label="x")
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        algorithms.register_algorithm("td3_bad", base="td3", label="x", overrides={"nstep": 3})
    with pytest.raises(ValueError, match="TrainConfig.n_step = 0 is invalid"):
        algorithms.register_algorithm("td3_bad", base="td3", label="x", overrides={"n_step": 0})
    assert "td3_bad" not in algorithms.REGISTRY
