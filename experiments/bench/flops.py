"""Arithmetic of the training updates, and the machine's f32 matmul rate to hold it against.

``update_flops(config)`` counts the floating-point operations of one critic update, one actor update
and one BC update of ``config`` as XLA's cost analysis of each compiled update reports them (one
update on one batch: no loop in the program, so nothing is counted once for many iterations, as the
analysis does for a ``scan`` body). ``matmul_peak()`` times a square f32 matmul on one device and on
every local device at once: the rate a dense kernel reaches here, the ceiling that the small
matrices of a 64-unit network (batch 256) are compared with.
"""
from __future__ import annotations

import time

import numpy as np


def _flops(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", float("nan")))


def update_flops(config) -> dict[str, float]:
    """``{"critic", "actor", "bc", "per_critic_update"}``: FLOPs of one update of each kind (batch
    ``config.batch_size``, BC ``config.bc_batch_size``) and of a critic update with its share of actor
    updates (``critic + actor / effective_policy_delay``), from XLA's cost analysis."""
    import jax
    import jax.numpy as jnp

    from uavjax.agents.td3 import Demonstrations, Transitions, make_agent
    from uavjax.envs.dynamics import ACTION_SIZE
    from uavjax.envs.uav_env import OBSERVATION_SIZE

    agent = make_agent(config)
    hp = config.hyperparams()
    state = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    k, b = config.window, config.batch_size

    def spec(*shape):
        return jax.ShapeDtypeStruct(shape, jnp.float32)

    horizon = spec(b) if config.n_step > 1 else None
    batch = Transitions(spec(b, k, OBSERVATION_SIZE), spec(b, ACTION_SIZE), spec(b),
                        spec(b, k, OBSERVATION_SIZE), spec(b), horizon)
    demos = (Demonstrations(spec(b, k, OBSERVATION_SIZE), spec(b, ACTION_SIZE))
             if config.uses_bc else None)
    bc_demos = Demonstrations(spec(config.bc_batch_size, k, OBSERVATION_SIZE),
                              spec(config.bc_batch_size, ACTION_SIZE))
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    critic = _flops(jax.jit(agent.update_critic).lower(state, batch, hp, key).compile())
    actor = _flops(jax.jit(agent.update_actor).lower(state, batch, demos, hp).compile())
    bc = _flops(jax.jit(agent.update_bc).lower(state, bc_demos, hp).compile())
    return {"critic": critic, "actor": actor, "bc": bc,
            "per_critic_update": critic + actor / config.effective_policy_delay}


def matmul_peak(n: int = 1024, reps: int = 20) -> dict[str, float]:
    """Best-of-``reps`` f32 GFLOP/s of an ``n × n`` matmul: ``one_device`` on the first device, and
    ``all_devices`` with one such matmul per local device side by side (a batch sharded over them)."""
    import jax
    import jax.numpy as jnp

    def best(fn, *args) -> float:
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - t0)
        return min(times)

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    one = 2 * n**3 / best(jax.jit(lambda x: x @ x), a) / 1e9
    devices = jax.local_devices()
    out = {"n": n, "one_device": one, "devices": len(devices)}
    if len(devices) > 1:
        mesh = jax.sharding.Mesh(np.array(devices), ("d",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
        stack = jax.device_put(jnp.stack([a] * len(devices)), sharding)
        f = jax.jit(lambda x: jnp.einsum("bij,bjk->bik", x, x), out_shardings=sharding)
        out["all_devices"] = len(devices) * 2 * n**3 / best(f, stack) / 1e9
    else:
        out["all_devices"] = one
    return out


__all__ = ["matmul_peak", "update_flops"]
