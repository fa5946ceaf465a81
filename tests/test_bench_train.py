"""Smoke tests of the benchmarks at tiny sizes: the training benchmark's core measurement
(experiments.bench.chunks), its FLOP counts, and the env benchmark's command line."""
from __future__ import annotations

import math

from experiments.bench.chunks import bench_chunks, bench_config, chunk_counts
from uavjax.envs.uav_env import EnvConfig
from uavjax import presets


def test_bench_chunks_tiny_td3_rates_positive_and_finite():
    config = bench_config("td3", chunk_rounds=1, num_envs=4, env=EnvConfig(episode_steps=10),
                          batch_size=16)
    assert config.warmup_steps == 4 and getattr(config, "actor_freeze_steps", 0) == 0
    # By hand: chunk 1 is lockstep steps g = 10 … 19, all past the 4-step warm-up: one critic update
    # each, numbered u = g - 4 = 6 … 15; the actor after u = 7, 9, 11, 13, 15 ((u + 1) % 2 == 0).
    hand = {"lockstep_steps": 10, "env_steps": 40, "critic_updates": 10, "actor_updates": 5}
    assert chunk_counts(config, 1) == hand
    (result,) = bench_chunks(config, seeds=(1,), timed_chunks=1, collect_only=True)
    # What the compiled chunk ran (its RoundLog counters), not the benchmark's own arithmetic.
    assert result["executed"] == {"critic_updates": [10], "actor_updates": [5]}
    assert result["seeds"] == 1 and result["critic_updates"] == 10
    for name in ("compile_s", "chunk_s", "collect_s", "critic_ups", "actor_ups", "env_sps",
                 "total_critic_ups", "total_env_sps"):
        assert math.isfinite(result[name]) and result[name] > 0, (name, result[name])


def test_update_flops_count_the_batch_and_the_dense_layers():
    """XLA's FLOP count of one update scales with the batch, and a critic update holds at least the
    dense layers' multiply-adds counted by hand: the twin critics' forward and two backward matmuls,
    and the target actor's and twin target critics' forward."""
    from experiments.bench.flops import update_flops
    from uavjax.config import TrainConfig

    def counts(batch):
        return update_flops(presets.load(algorithm="td3", batch_size=batch, bc_batch_size=batch, actor_hidden=(16,),
                                        critic_hidden=(16,), overlays=("published",)))

    small, large = counts(32), counts(64)
    for kind in ("critic", "actor", "bc"):
        assert 1.9 < large[kind] / small[kind] < 2.1, kind
    from uavjax.envs.dynamics import ACTION_SIZE
    from uavjax.networks import frame_features
    import jax.numpy as jnp

    f, a, b = frame_features(jnp.zeros((1, 1, 15)), 0.1).shape[-1], ACTION_SIZE, 64
    critic_forward = 2 * b * ((f + a) * 16 + 16)                  # 2 FLOPs per multiply-add
    # backward: both matmuls of the output layer, only the weight gradient of the input layer
    critic_backward = 2 * b * ((f + a) * 16 + 2 * 16)
    target_actor = 2 * b * (f * 16 + 16 * a)
    hand = 2 * (critic_forward + critic_backward) + target_actor + 2 * critic_forward
    assert hand <= large["critic"] <= 1.5 * hand
    assert large["per_critic_update"] == large["critic"] + large["actor"] / 2


def test_env_benchmark_runs_split_over_two_devices():
    """`python -m experiments.bench env --devices 2` (the default on two cores) as a user runs it: it
    must set the device count before jax starts, and both the one-device and the sharded column
    must be measured."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["XLA_FLAGS"] = "--xla_backend_optimization_level=0"
    out = subprocess.run([sys.executable, "-m", "experiments.bench", "env", "--batches", "8", "--reps", "1",
                          "--no-numpy", "--devices", "2"], cwd=Path(__file__).resolve().parents[1], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "JAX, 2 devices" in out.stdout
    row = next(line for line in out.stdout.splitlines() if line.startswith("| 8 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] != "-" and cells[2] != "-", row  # both columns measured
