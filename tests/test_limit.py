"""The optimal-control limit (uavjax.limit): closed-form cases and the docs/task.md §6 figures."""
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.envs import EnvConfig, UAVState
from uavjax.envs import dynamics
from uavjax.limit import optimal_control_limit, position_map, simulate_axes

# A target standing still at (D, 0, 0): a circle of radius 0 centred there.
STILL = dict(trajectory="circle", trajectory_params=dict(radius=0.0, rate=0.0, center_x=12.0,
                                                        height=0.0))

@pytest.mark.parametrize("integrator", ["explicit", "semi_implicit"])
def test_position_map_matches_the_dynamics(integrator):
    """p = c + M a agrees with plain recursion and with uavjax.envs.dynamics.step."""
    rng = np.random.default_rng(0)
    n, dt = 12, 0.1
    action = rng.uniform(-5, 5, (n, 3))
    p0, v0 = rng.normal(size=3), rng.normal(size=3)
    free = p0 + np.arange(1, n + 1)[:, None] * dt * v0
    linear = free + position_map(n, dt, integrator) @ action
    recursion, _ = simulate_axes(action, dt, p0, v0, integrator)
    np.testing.assert_allclose(linear, recursion, atol=1e-12)
    state = UAVState(jnp.asarray(p0, jnp.float32), jnp.asarray(v0, jnp.float32),
                     jnp.zeros(3), jnp.zeros(3))
    positions = []
    for a in action:
        state = dynamics.step(state, jnp.concatenate([jnp.asarray(a, jnp.float32), jnp.zeros(3)]),
                              dt, integrator)
        positions.append(np.asarray(state.position))
    np.testing.assert_allclose(linear, np.array(positions), atol=1e-5)

def test_followable_reference_has_zero_limit():
    """From rest at the origin, explicit Euler follows any target sequence with r_0 = r_1 = 0 whose
    second differences stay within ±5: the default waypoints moved to start at the origin qualify
    (max |Δ²r|/dt² ≤ 5.774·2/9 m/s²)."""
    cfg = EnvConfig(trajectory="waypoints", trajectory_params=dict(z0=0.0), episode_steps=150)
    for objective in ("l1", "l2"):
        res = optimal_control_limit(cfg, objective)
        assert res.metrics["position"]["mae"]["overall"] < 1e-6
        assert res.metrics["position"]["rmse"]["overall"] < 1e-6

def test_constant_offset_bang_bang_by_hand():
    """dt = 1, target still at x = 12, start at rest at 0, |a| ≤ 5 (p_{k+1} = p_k + v_k):
    p_1 = 0 and p_2 = a_0 ≤ 5 are forced (errors 12 and ≥ 7). With p_3 = 12 - δ the velocity is
    7 - δ and p_4 ≥ 14 - 2δ, after which the vehicle can stop on the target; so
    Σ|e| = 19 + δ + max(0, 2 - 2δ), minimal at δ = 1: 20; Σe² = 193 + δ² + (2 - 2δ)², minimal
    at δ = 0.8: 193.8. y and z need nothing."""
    cfg = EnvConfig(dt=1.0, episode_steps=10, **STILL)
    l1 = optimal_control_limit(cfg, "l1")
    np.testing.assert_allclose(l1.objective_value, [20.0, 0.0, 0.0], atol=1e-7)
    assert l1.metrics["position"]["mae"]["x"] == pytest.approx(2.0, abs=1e-8)
    assert l1.metrics["position"]["mae"]["overall"] == pytest.approx(2.0 / 3.0, abs=1e-8)
    np.testing.assert_allclose(l1.position[:3, 0], [0.0, 5.0, 11.0], atol=1e-7)
    l2 = optimal_control_limit(cfg, "l2")
    np.testing.assert_allclose(l2.objective_value[0], 193.8, atol=1e-6)
    assert l2.metrics["position"]["rmse"]["x"] == pytest.approx(np.sqrt(193.8 / 10), abs=1e-7)
    np.testing.assert_allclose(l2.position[:4, 0], [0.0, 5.0, 11.2, 12.4], atol=1e-5)
    # The trajectories are those of the returned actions, within the bounds.
    for res in (l1, l2):
        assert np.all(np.abs(res.action) <= 5.0)
        p, v = simulate_axes(res.action, 1.0, 0.0, 0.0)
        np.testing.assert_allclose(res.position, p, atol=1e-9)
        np.testing.assert_allclose(res.velocity, v, atol=1e-9)

def test_start_state_is_used():
    """Starting on the still target at rest: nothing to do."""
    cfg = EnvConfig(dt=0.1, episode_steps=20, **STILL)
    res = optimal_control_limit(cfg, "l1", initial_position=(12.0, 0.0, 0.0))
    assert res.metrics["position"]["mae"]["overall"] < 1e-9
    # Starting 1 m short but already moving at 10 m/s towards it overshoots for sure.
    res = optimal_control_limit(cfg, "l1", initial_position=(11.0, 0, 0), initial_velocity=(10.0, 0, 0))
    assert res.position[0, 0] == pytest.approx(12.0)        # p_1 = p_0 + dt·v_0
    assert res.metrics["position"]["mae"]["x"] > 0.1

def _l1_limit_in_positions(n=200, dt=0.1):
    """Per-axis min (1/N) Σ_t |p_t - r_t| on the spiral, posed in the post-step positions p_1 … p_N
    (not the actions): from rest at the origin under explicit Euler p_1 = 0 and every second
    difference p_{t+1} - 2p_t + p_{t-1} = dt²·a_{t-1} lies in ±5 dt² (p_0 = 0); an LP in (p, e)."""
    from scipy import optimize

    t = np.arange(1, n + 1) * dt
    r = np.stack([3 * np.cos(0.3 * t), 3 * np.sin(0.3 * t), 0.3 * t], -1)
    second = np.zeros((n - 1, n))
    for i in range(1, n):
        second[i - 1, i], second[i - 1, i - 1] = 1.0, -2.0
        if i >= 2:
            second[i - 1, i - 2] = 1.0
    zeros, eye = np.zeros((n - 1, n)), np.eye(n)
    a_ub = np.block([[second, zeros], [-second, zeros], [eye, -eye], [-eye, -eye]])
    bounds = [(0.0, 0.0)] + [(None, None)] * (n - 1) + [(0.0, None)] * n
    mae = []
    for axis in range(3):
        b_ub = np.concatenate([np.full(2 * (n - 1), 5 * dt * dt), r[:, axis], -r[:, axis]])
        res = optimize.linprog(np.r_[np.zeros(n), np.ones(n)], A_ub=a_ub, b_ub=b_ub, bounds=bounds,
                               method="highs")
        assert res.status == 0
        mae.append(res.fun / n)
    return dict(zip(("x", "y", "z"), mae), overall=float(np.mean(mae)))


def test_spiral_figures_of_spec_section_6():
    l1 = optimal_control_limit(EnvConfig(), "l1").metrics["position"]
    independent = _l1_limit_in_positions()
    for axis, value in independent.items():
        assert l1["mae"][axis] == pytest.approx(value, abs=1e-7), axis
    for axis, value in (("overall", 0.0387), ("x", 0.1138), ("y", 0.0020), ("z", 0.0002)):
        assert l1["mae"][axis] == pytest.approx(value, abs=5e-4), axis
    l2 = optimal_control_limit(EnvConfig(), "l2").metrics["position"]
    assert l2["rmse"]["overall"] == pytest.approx(0.1757, abs=5e-4)
    assert l2["rmse"]["x"] == pytest.approx(0.5102, abs=5e-4)      # docs/task.md §1, explicit from rest
    # Each objective's optimum beats the other's solution on its own measure.
    assert l1["mae"]["overall"] <= l2["mae"]["overall"] + 1e-9
    assert l2["rmse"]["overall"] <= l1["rmse"]["overall"] + 1e-9

def test_semi_implicit_x_rmse_limit_of_spec_section_1():
    res = optimal_control_limit(EnvConfig(integrator="semi_implicit"), "l2")
    assert res.metrics["position"]["rmse"]["x"] == pytest.approx(0.4665, abs=5e-4)

def test_bad_objective():
    with pytest.raises(ValueError, match="objective"):
        optimal_control_limit(EnvConfig(), "l3")
