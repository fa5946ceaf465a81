"""uavjax.experts.build / load_or_build: the one expert builder (block split, start mix, key scheme)
and the one metadata match, checked against a hand-written collection and by counting."""
from __future__ import annotations

import jax
import numpy as np
import pytest

from uavjax import experts
from uavjax.envs import EnvConfig, UAVTrackingEnv

ENV = EnvConfig(episode_steps=12)


def test_blocks_split_evenly_over_experts_and_starts():
    assert experts.episode_counts(7, 1) == [4, 3]
    assert experts.episode_counts(7, 2) == [2, 2, 2, 1]  # (expert 1: rest, random), (expert 2: ...)
    assert experts.describe("X", 7, 2, 0.5).startswith("X: 7 episodes (4 from rest, 3 from random starts)")


def test_build_is_collect_per_block_with_keys_1000_seed_plus_block():
    pd = experts.pd_expert(ENV)
    data = experts.build(ENV.replace(action_noise_std=0.3), [pd], 5, execution_noise_std=0.5, seed=2,
                         metadata={"source": "test"})
    # Hand-written: 3 episodes from rest with key 2000, 2 from random starts with key 2001, the env's
    # own action noise off.
    rest = experts.collect(UAVTrackingEnv(ENV), pd[1], pd[2], jax.random.PRNGKey(2000), 3, 0.5)
    rand = experts.collect(UAVTrackingEnv(ENV.replace(initial_state="random_offset")), pd[1], pd[2],
                           jax.random.PRNGKey(2001), 2, 0.5)
    np.testing.assert_array_equal(data.observations, np.concatenate([rest.observations, rand.observations]))
    np.testing.assert_array_equal(data.actions, np.concatenate([rest.actions, rand.actions]))
    assert data.metadata["starts"] == {"rest": 3, "random_offset": 2}
    assert data.metadata["source"] == "test" and data.metadata["env"] == ENV.to_dict()
    assert data.metadata["description"].startswith("PD (observation-only): 5 episodes (3 from rest")


def test_noise_levels_are_blocks_in_equal_shares_levels_outside_starts():
    pd = experts.pd_expert(ENV)
    data = experts.build(ENV, [pd], 6, execution_noise_std=(0.0, 0.8), seed=1)
    # Hand-written: blocks (level 0: rest, random), (level 0.8: rest, random), keys 1000..1003.
    parts = [experts.collect(UAVTrackingEnv(ENV.replace(initial_state=start)), pd[1], pd[2],
                             jax.random.PRNGKey(1000 + i), n, level)
             for i, (level, start, n) in enumerate([(0.0, "rest", 2), (0.0, "random_offset", 2),
                                                     (0.8, "rest", 1), (0.8, "random_offset", 1)])]
    np.testing.assert_array_equal(data.observations, np.concatenate([p.observations for p in parts]))
    np.testing.assert_array_equal(data.actions, np.concatenate([p.actions for p in parts]))
    assert data.metadata["execution_noise_std"] == [0.0, 0.8]
    assert data.metadata["starts"] == {"rest": 3, "random_offset": 3}
    assert "σ in (0, 0.8) m/s², in equal shares" in data.metadata["description"]
    # Noise-free blocks fly the expert's own path: the two from rest are the same episode; the
    # noisy one from rest leaves it.
    np.testing.assert_array_equal(data.observations[0], data.observations[1])
    assert np.abs(data.observations[4] - data.observations[0]).max() > 1e-3
    # One level is the scalar form, keys and all.
    one = experts.build(ENV, [pd], 4, execution_noise_std=[0.5], seed=1)
    np.testing.assert_array_equal(one.observations,
                                  experts.build(ENV, [pd], 4, execution_noise_std=0.5, seed=1).observations)
    assert one.metadata["execution_noise_std"] == 0.5


@pytest.mark.parametrize("bad", [(), -0.1, float("nan"), (0.1, -1.0), "x"])
def test_bad_noise_levels_are_refused_with_the_allowed_values(bad):
    with pytest.raises(ValueError, match="execution_noise_std .* allowed a number >= 0"):
        experts.build(ENV, [experts.pd_expert(ENV)], 2, execution_noise_std=bad)


def test_load_or_build_reuses_only_a_matching_intact_file(tmp_path):
    path = tmp_path / "e" / "expert.npz"
    calls = []

    def make():
        calls.append(1)
        return experts.build(ENV, [experts.pd_expert(ENV)], 2)

    wanted = {"seed": 0, "env": ENV.to_dict()}
    first, reused = experts.load_or_build(path, wanted, make)
    assert not reused and len(calls) == 1 and path.exists() and first.metadata["seed"] == 0
    again, reused = experts.load_or_build(path, wanted, make)
    assert reused and len(calls) == 1
    np.testing.assert_array_equal(again.observations, first.observations)
    # An env dict written before a field existed still matches (compared as configs) ...
    old_env = {k: v for k, v in ENV.to_dict().items() if k != "action_gain_range"}
    assert experts.metadata_matches({"env": old_env, "seed": 0}, wanted)
    # ... other settings or a damaged file do not.
    assert not experts.metadata_matches({"env": ENV.to_dict(), "seed": 1}, wanted)
    assert not experts.metadata_matches({"env": ENV.to_dict()}, wanted)
    _, reused = experts.load_or_build(path, {**wanted, "seed": 1}, make)
    assert not reused and len(calls) == 2
    path.write_bytes(path.read_bytes()[:100])
    assert experts.find(path, {"seed": 1}) is None
    with pytest.raises(ValueError):
        experts.load(path)
