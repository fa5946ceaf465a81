"""The mixture reference family and the training distribution of uavjax.envs.reference_distribution:
the mixture equals each member, draws stay in the documented training ranges (never in a held-out
interval), the validation and test evaluation references are outside the training support (and the
test ones differ from the validation ones), and the env draws a fresh reference per reset only when
asked to."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.envs import EnvConfig, UAVTrackingEnv, get_reference
from uavjax.envs import reference_distribution as rd

TIMES = jnp.linspace(0.0, 20.0, 41, dtype=jnp.float32)
REFS = rd.evaluation_references()


@jax.jit
def _mixture_at(params):
    return get_reference("mixture").fn(TIMES, **params)


def test_mixture_equals_each_member_and_round_trips():
    stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.float32(x) for x in xs]),
                           *[rd.mixture_params(fam, p) for _, fam, p in REFS])
    mixed = jax.vmap(_mixture_at)(stacked)                        # one program for every reference
    members = {fam: jax.jit(get_reference(fam).fn) for fam in rd.MIXTURE_MEMBERS}
    for i, (name, fam, params) in enumerate(REFS):
        own = members[fam](TIMES, **{k: jnp.float32(v) for k, v in params.items()})
        for got, want in zip(mixed, own):
            np.testing.assert_allclose(np.asarray(got[i]), np.asarray(want), rtol=1e-6, atol=1e-6,
                                       err_msg=name)
        assert rd.member_of(rd.mixture_params(fam, params)) == (fam, params)
    # Defaults of the mixture: the paper's spiral.
    assert rd.member_of(get_reference("mixture").defaults) == ("spiral", get_reference("spiral").defaults)
    with pytest.raises(ValueError, match="mixture member"):
        rd.mixture_params("mixture")


def test_training_draws_stay_in_the_training_ranges_and_out_of_the_held_out_intervals():
    n = 3000
    draws = jax.jit(jax.vmap(rd.sample_training_params))(jax.random.split(jax.random.PRNGKey(0), n))
    draws = {k: np.asarray(v, np.float64) for k, v in draws.items()}
    family = draws["family"].astype(int)
    counts = np.bincount(family, minlength=len(rd.MIXTURE_MEMBERS))
    p = 1 / len(rd.MIXTURE_MEMBERS)
    assert np.all(np.abs(counts / n - p) < 5 * math.sqrt(p * (1 - p) / n))
    for member, specs in rd.TRAINING_DISTRIBUTION.items():
        for name, spec in specs.items():
            values = draws[f"{member}.{name}"]
            assert all(spec.contains(float(v)) for v in values), (member, name)
            lo, hi = rd.HELD_OUT_INTERVALS[member].get(name, (math.inf, -math.inf))
            assert not np.any((values > lo) & (values < hi)), (member, name)
            if isinstance(spec, rd.Uniform) and len(spec.intervals) == 2:    # both parts visited
                (a, b), (c, d) = spec.intervals
                frac = np.mean(values <= b)
                expected = (b - a) / (b - a + d - c)
                assert abs(frac - expected) < 5 * math.sqrt(expected * (1 - expected) / n)
    assert len(np.unique(draws["random_smooth.seed"])) > n - 10


def test_validation_and_test_references_are_outside_the_training_support():
    assert len(REFS) == len(rd.MIXTURE_MEMBERS) * len(rd.EVALUATION_SETS) == 18
    for name, family, params in REFS:
        inside = rd.in_training_support(family, params)
        if not name.endswith("/default") or family in ("spiral", "figure8", "waypoints"):
            assert not inside, name
        else:
            assert inside, name                                        # circle/helix/random_smooth defaults
    with pytest.raises(ValueError, match="evaluation set"):
        rd.evaluation_references(("held_out",))


def test_every_test_reference_is_held_out_and_differs_from_its_validation_reference():
    tests = {family: params for _, family, params in rd.evaluation_references(("test",))}
    validation = {family: params for _, family, params in rd.evaluation_references(("validation",))}
    assert set(tests) == set(validation) == set(rd.MIXTURE_MEMBERS)
    for family, params in tests.items():
        assert not rd.in_training_support(family, params), family
        # Every parameter the distribution holds out is strictly inside its held-out interval ...
        for name, (lo, hi) in rd.HELD_OUT_INTERVALS[family].items():
            assert lo < params[name] < hi, (family, name)
        # ... and differs from the validation reference's (a new value, not the tuned-on one).
        for name in rd.HELD_OUT_INTERVALS[family]:
            assert params[name] != validation[family][name], (family, name)
        assert params != validation[family], family


def test_env_draws_a_reference_per_reset_only_with_the_training_distribution():
    config = EnvConfig(trajectory="mixture", reference_distribution="train",
                       initial_state="random_offset")
    env = UAVTrackingEnv(config)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 8))
    params = states.info["reference_params"]
    assert len(np.unique(np.asarray(params["helix.radius"]))) == 8
    # The target shown is the drawn reference at t = 0.
    first = jax.vmap(lambda p: get_reference("mixture").fn(jnp.float32(0.0), **p).position)(params)
    np.testing.assert_allclose(np.asarray(states.obs[:, 12:]), np.asarray(first), atol=1e-6)
    fixed = UAVTrackingEnv(config.evaluation_config())
    assert fixed.config.reference_distribution == "none" and fixed.config.initial_state == "rest"
    s = jax.jit(fixed.reset)(jax.random.PRNGKey(5))
    np.testing.assert_allclose(np.asarray(s.obs[12:]), [3.0, 0.0, 0.0], atol=1e-6)   # paper spiral
