"""Environment throughput: the jitted env against the plain-NumPy implementation of the same step.

``python -m experiments.bench env [--batches 1 64 1024 16384] [--reps 10] [--unroll 6] [--devices 2]``

Both sides run the same closed loop: the linear feedback policy
``a_lin = -kp (p - p_ref) - kd v``, ``a_ang = -kp Θ - kd ω`` reads each step's observation, and the env
steps all ``B`` vehicles (default config: spiral, dt = 0.1, explicit Euler, no action noise).
JAX: ``jax.vmap(env.step)`` inside one jitted ``lax.scan`` that returns the full final ``State`` and the
summed reward (so nothing the env computes can be dropped); compilation is timed separately.
NumPy: :class:`experiments.numpy_env.NumpyTrackingEnv` (float32, vectorised over the batch).
Each timing is repeated ``--reps`` times; the table reports the best repetition (the machine is shared,
so the best is the least disturbed one) and, in brackets, the median, and beside them the best rate
per CPU-second of the process (what one core delivers; XLA may use both cores of an idle machine,
NumPy uses one).

XLA runs one fused loop like this on one thread, so on its own it leaves the second core idle.
``--devices N`` (default: one per core) splits the host into N XLA CPU devices
(``--xla_force_host_platform_device_count``) and the batch into N equal shards, each running the
same jitted scan under ``jax.pmap``: the "JAX, N devices" column. Batches that do not split evenly
(batch 1) run on one device only.
"""
from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import sys
import time

import numpy as np

KP, KD = 2.0, 2.5
DEFAULT_BATCHES = (1, 64, 1024, 16384)


def _steps_for(batch: int, jax_side: bool, multiple: int = 1) -> int:
    """Scan length: enough env-steps per repetition to time reliably (≈ 2^24 for JAX, 2^21 NumPy),
    rounded up to a multiple of the unroll factor (a remainder would compile a second loop body)."""
    target = 2**24 if jax_side else 2**21
    steps = int(min(20000, max(200 if jax_side else 20, target // batch)))
    return -(-steps // multiple) * multiple


def bench_jax(batch: int, reps: int, unroll: int, devices: int = 1) -> dict:
    import jax
    import jax.numpy as jnp

    from uavjax.envs import make_env

    env = make_env("paper", episode_steps=10**9)  # no time limit inside the timed loop
    num_steps = _steps_for(batch, True, unroll)
    step = jax.vmap(env.step)

    def policy(obs):
        a_lin = -KP * (obs[:, 0:3] - obs[:, 12:15]) - KD * obs[:, 3:6]
        a_ang = -KP * obs[:, 6:9] - KD * obs[:, 9:12]
        return jnp.concatenate([a_lin, a_ang], axis=-1)

    def run(state):
        def body(carry, _):
            s, total = carry
            s = step(s, policy(s.obs))
            return (s, total + s.reward), None

        (state, total), _ = jax.lax.scan(body, (state, jnp.zeros(batch, jnp.float32)), None,
                                         length=num_steps, unroll=unroll)
        return state, total

    state0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    batch //= devices  # per-device shard; `policy` and the carry see the shard's size
    timing, out = time_rollout(run, state0, devices, reps)
    return {"steps": num_steps, **timing, "total": float(np.sum(np.asarray(out[1])))}


def time_rollout(run, state0, devices: int, reps: int) -> tuple[dict, object]:
    """Compile ``run(state)`` (over ``devices`` devices when > 1: ``state0``'s batch split evenly,
    one shard per device), run it once to warm up, then ``reps`` timed times. Returns
    ``({"compile_s", "times", "cpu"}, the last output)``; ``cpu`` is this process's CPU seconds."""
    import jax

    if devices > 1:
        state0 = jax.tree.map(lambda x: x.reshape((devices, x.shape[0] // devices) + x.shape[1:]), state0)
        program = jax.pmap(run, devices=jax.devices()[:devices])
    else:
        program = jax.jit(run)
    jax.block_until_ready(state0)
    t0 = time.perf_counter()
    compiled = program.lower(state0).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(state0))  # warm-up
    times, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(compiled(state0))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"compile_s": compile_s, "times": times, "cpu": cpu}, out


def bench_numpy(batch: int, reps: int) -> dict:
    from experiments.numpy_env import NumpyTrackingEnv

    env = NumpyTrackingEnv(batch, episode_steps=10**9, dtype=np.float32)
    num_steps = _steps_for(batch, False)
    kp, kd = np.float32(KP), np.float32(KD)

    def run():
        s, obs = env.reset()
        total = np.zeros(batch, np.float32)
        for _ in range(num_steps):
            a_lin = -kp * (obs[:, 0:3] - obs[:, 12:15]) - kd * obs[:, 3:6]
            a_ang = -kp * obs[:, 6:9] - kd * obs[:, 9:12]
            s, obs, reward, _ = env.step(s, np.concatenate([a_lin, a_ang], axis=-1))
            total += reward
        return total

    run()
    times, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        total = run()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"steps": num_steps, "times": times, "cpu": cpu, "total": float(np.sum(total))}


def steps_rate(batch: int, result: dict) -> tuple[float, float, float]:
    """Best and median wall-clock rate, and the best rate per CPU-second (all threads of the process:
    what one core delivers, less sensitive to other processes on the machine than wall time)."""
    n = batch * result["steps"]
    return (n / min(result["times"]), n / statistics.median(result["times"]),
            n / max(min(result["cpu"]), 1e-9))


@dataclasses.dataclass(kw_only=True)
class Options:
    """Environment steps per second, JAX against plain NumPy."""

    batches: tuple[int, ...] = DEFAULT_BATCHES
    """batch sizes (vehicles stepped side by side)"""
    reps: int = 10
    """timed repetitions per cell"""
    unroll: int = 6
    """lax.scan unroll factor (6 measured fastest at batch 16384, 3-8 within 12%; 1 is 1.7x slower:
    each unrolled step lets XLA skip the outputs that the next step overwrites)"""
    numpy: bool = True
    """time the NumPy baseline (--no-numpy skips it)"""
    devices: int = os.cpu_count() or 1
    """XLA CPU devices for the sharded column (default: one per core)"""


def main(argv: list[str] | None = None) -> int:
    from experiments.cli import run_main

    return run_main(Options, argv, run, prog="python -m experiments.bench env", description=__doc__)


def run(args: Options) -> int:
    from experiments.cli import default_xla_flags

    # Before anything imports jax (uavjax does): the device count is read when jax starts.
    if args.devices > 1:
        if "jax" in sys.modules:
            from uavjax.errors import UsageError

            raise UsageError("--devices > 1 must be set before jax is imported")
        default_xla_flags(f"--xla_force_host_platform_device_count={args.devices}")

    import jax

    load = os.getloadavg()
    print(f"# Environment throughput: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, jax {jax.__version__} on {jax.devices()[0].platform}, "
          f"load average at start {load[0]:.2f}")
    print(f"# best of {args.reps} repetitions (median in brackets); env-steps/s = batch x steps / s; "
          f"lax.scan unroll={args.unroll}\n")
    d = args.devices
    print(f"| batch | JAX env-steps/s | JAX, {d} devices | NumPy env-steps/s | JAX / NumPy "
          f"| JAX {d} dev. / NumPy | JAX per CPU-s | NumPy per CPU-s | JAX compile s | scan steps |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for batch in args.batches:
        j = bench_jax(batch, args.reps, args.unroll)
        j_best, j_med, j_cpu = steps_rate(batch, j)
        if d > 1 and batch % d == 0:
            sharded = bench_jax(batch, args.reps, args.unroll, devices=d)
            s_best, s_med, _ = steps_rate(batch, sharded)
            s_cell = f"{s_best:.3g} ({s_med:.3g})"
        else:
            s_best, s_cell = j_best, "-"
        if not args.numpy:
            n_cell, ratio, s_ratio, n_cpu_cell = "-", "-", "-", "-"
        else:
            n = bench_numpy(batch, args.reps)
            n_best, n_med, n_cpu = steps_rate(batch, n)
            n_cell, ratio = f"{n_best:.3g} ({n_med:.3g})", f"{j_best / n_best:.1f}x"
            s_ratio = f"{s_best / n_best:.1f}x"
            n_cpu_cell = f"{n_cpu:.3g}"
        print(f"| {batch} | {j_best:.3g} ({j_med:.3g}) | {s_cell} | {n_cell} | {ratio} | {s_ratio} "
              f"| {j_cpu:.3g} "
              f"| {n_cpu_cell} | {j['compile_s']:.2f} | {j['steps']} |", flush=True)
    print(f"\n# load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
