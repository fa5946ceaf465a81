"""Quadrotor environment throughput: the jitted env against the plain-NumPy step of the same model.

``python -m experiments.bench quadrotor [--batches 1024 16384] [--reps 5] [--substeps 1] [--unroll 4]
[--devices 2] [--vector-width auto] [--config nominal randomized] [--accuracy]``

Both sides run the same closed loop on the default task (figure-8, period 4 s, dt 0.01 s, RK4 with
``--substeps``): a fixed linear hover-and-track law reads each step's observation (position and
velocity error, tilt from the rotation matrix, body rates) and commands the four motors through the
mixer, and the env steps all ``B`` vehicles. It does not track well (it has no feedforward) but keeps
every vehicle flying, so both sides compute the same thing; there is no reset inside the timed loop.

* JAX: ``jax.vmap(env.step)`` inside one jitted ``lax.scan`` returning the whole final ``State`` and the
  summed reward (nothing can be dropped); compilation is timed apart. ``--devices N`` splits the host
  into N XLA CPU devices and the batch into N shards under ``jax.pmap`` (the "N devices" column).
  ``--vector-width``: XLA's CPU vector width (``--xla_cpu_prefer_vector_width``); ``auto`` takes 512
  bits where the CPU has AVX-512 (measured 1.4–2x faster here than XLA's default of 256).
* NumPy: :class:`experiments.numpy_quadrotor.NumpyQuadrotor` (float32, one array operation per term
  over the whole batch), nominal vehicle only.

``--accuracy`` first prints how far the closed loop of Lee's controller (tuned gains) on the agile
figure-8 (period 3 s, ramped, 10 s) drifts from a 32-substep reference solution with 1, 2 and 4 RK4
substeps per 10 ms step: the error of the chosen integration, in the quantity the task scores.

``--config randomized`` times the JAX env with the ``quadrotor_randomized`` preset and the training
distribution of references (per-episode parameters read from the state, the noise force drawn every
step); its NumPy column stays the nominal step. Best of ``--reps`` (median in brackets); "per CPU-s"
divides by the process's CPU time (what one core delivers).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from experiments.bench.env import steps_rate, time_rollout

KP, KV, KA, KW = 4.0, 3.0, 100.0, 20.0   # 1/s², 1/s (position), 1/s², 1/s (attitude)
A_MAX = 4.0                              # m/s², the law's largest commanded acceleration


def _law(obs, xp, config, mixer):
    """Linearised cascade (small angles: roll ≈ R₂₁, pitch ≈ R₀₂, yaw ≈ R₁₀) → motor commands."""
    g, m = config.gravity, config.mass
    jx, jy, jz = config.inertia
    # The commanded acceleration is clipped so that the tilt stays small (where the law is valid).
    ax = xp.clip(-KP * obs[:, 0] - KV * obs[:, 3], -A_MAX, A_MAX)
    ay = xp.clip(-KP * obs[:, 1] - KV * obs[:, 4], -A_MAX, A_MAX)
    az = xp.clip(-KP * obs[:, 2] - KV * obs[:, 5], -A_MAX, A_MAX)
    roll, pitch, yaw = obs[:, 13], obs[:, 8], obs[:, 9]
    wrench = xp.stack([m * (g + az),
                       jx * (-KA * (roll + ay / g) - KW * obs[:, 15]),
                       jy * (-KA * (pitch - ax / g) - KW * obs[:, 16]),
                       jz * (-KA * yaw - KW * obs[:, 17])], axis=-1)
    return 2.0 * (wrench @ mixer.T) / config.max_thrust - 1.0


def _steps_for(batch: int, jax_side: bool, multiple: int) -> int:
    target = 2**22 if jax_side else 2**19
    steps = int(min(5000, max(50 if jax_side else 10, target // batch)))
    return -(-steps // multiple) * multiple


def bench_jax(batch, reps, unroll, substeps, config_name, devices=1):
    import jax
    import jax.numpy as jnp

    from uavjax.envs import make_env
    from uavjax.envs import quadrotor_dynamics as qd

    overrides = dict(episode_steps=10**9, substeps=substeps, max_position_error=1e3)
    if config_name == "randomized":
        env = make_env("quadrotor_randomized", reference_distribution="train", **overrides)
    else:
        env = make_env("quadrotor", **overrides)
    mixer = jnp.asarray(qd.mixer_matrix(env.config.arm, env.config.torque_ratio), jnp.float32)
    num_steps = _steps_for(batch, True, unroll)
    step = jax.vmap(env.step)

    def run(state):
        def body(carry, _):
            s, total = carry
            s = step(s, _law(s.obs, jnp, env.config, mixer))
            return (s, total + s.reward), None

        n = state.reward.shape[0]
        return jax.lax.scan(body, (state, jnp.zeros(n, jnp.float32)), None, length=num_steps,
                            unroll=unroll)

    state0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    timing, out = time_rollout(run, state0, devices, reps)
    final_error = float(np.median(np.asarray(out[0][0].metrics["position_error"])))
    return {"steps": num_steps, **timing, "median_final_error": final_error}


def bench_numpy(batch, reps, substeps):
    from experiments import numpy_quadrotor as npq
    from uavjax.envs import make_env
    from uavjax.envs import quadrotor_dynamics as qd

    config = make_env("quadrotor").config
    twin = npq.NumpyQuadrotor(batch, npq.figure8(period=4.0), dt=config.dt, substeps=substeps,
                              max_position_error=1e3, episode_steps=10**9, dtype=np.float32)
    mixer = qd.mixer_matrix(config.arm, config.torque_ratio).astype(np.float32)
    hover = np.zeros(17, np.float32)
    hover[2], hover[6], hover[13:17] = 1.0, 1.0, config.mass * config.gravity / 4
    start = np.tile(hover, (batch, 1))
    num_steps = _steps_for(batch, False, 1)

    def run():
        x, t, last_u, obs = twin.start(start)
        total = np.zeros(batch, np.float32)
        for _ in range(num_steps):
            x, t, last_u, obs, reward, _, _ = twin.step(x, t, last_u, _law(obs, np, config, mixer))
            total += reward
        return total

    run()
    times, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"steps": num_steps, "times": times, "cpu": cpu}


def substep_accuracy(substeps=(1, 2, 4), reference_substeps=32) -> list[tuple[int, float, float]]:
    """``[(n, max |p_n - p_ref| m, max |ω_n - ω_ref| rad/s)]`` over the closed loop (see --accuracy)."""
    import jax
    import numpy as np_

    from uavjax import quadrotor_evaluation as qe
    from uavjax.envs import make_env
    from uavjax.envs import quadrotor_references as qref
    from uavjax.quadrotor_control import TUNED_GAINS, lee_controller

    family, params = qref.EVALUATION_REFERENCES["figure8_agile"]

    def run(n):
        env = make_env("quadrotor", trajectory=family, trajectory_params=params, substeps=n)
        init, apply = lee_controller(env, "oracle", TUNED_GAINS)
        episode = jax.jit(lambda k: qe.rollout(env, init, apply, k))(jax.random.key(0))
        return np_.asarray(episode.position, np_.float64), np_.asarray(episode.velocity, np_.float64)

    p_ref, v_ref = run(reference_substeps)
    out = []
    for n in substeps:
        p, v = run(n)
        out.append((n, float(np_.max(np_.linalg.norm(p - p_ref, axis=-1))),
                    float(np_.max(np_.linalg.norm(v - v_ref, axis=-1)))))
    return out


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as fh:
            return "avx512f" in fh.read()
    except OSError:
        return False


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench quadrotor", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", type=int, nargs="+", default=[1024, 16384])
    parser.add_argument("--reps", type=int, default=5, help="timed repetitions per cell")
    parser.add_argument("--unroll", type=int, default=4,
                        help="lax.scan unroll factor (per CPU-s at batch 16384, one core: 1.2e7 at 1, "
                             "1.5e7 at 2, 1.8e7 at 3-4; compile 3 s at 1, 7 s at 4)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 steps per 10 ms policy step")
    parser.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                        help="XLA CPU devices for the sharded column (default: one per core)")
    parser.add_argument("--vector-width", default="auto", choices=["auto", "default", "256", "512"],
                        help="XLA CPU vector width; auto: 512 with AVX-512, else XLA's default")
    parser.add_argument("--config", nargs="+", default=["nominal"], choices=["nominal", "randomized"])
    parser.add_argument("--no-numpy", action="store_true", help="skip the NumPy baseline")
    parser.add_argument("--accuracy", action="store_true",
                        help="first print the closed-loop error of 1, 2, 4 substeps against 32")
    args = parser.parse_args(argv)
    if "jax" in sys.modules:
        raise SystemExit("the benchmark sets XLA flags: run it before jax is imported")
    width = {"auto": "512" if _has_avx512() else None, "default": None}.get(args.vector_width,
                                                                           args.vector_width)
    flags = os.environ.get("XLA_FLAGS", "")
    if args.devices > 1 and "xla_force_host_platform_device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={args.devices}"
    if width and "xla_cpu_prefer_vector_width" not in flags:
        flags += f" --xla_cpu_prefer_vector_width={width}"
    os.environ["XLA_FLAGS"] = flags.strip()

    import jax

    print(f"# Quadrotor env throughput: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, jax {jax.__version__}, XLA_FLAGS='{os.environ['XLA_FLAGS']}', "
          f"RK4 substeps {args.substeps}, load average at start {os.getloadavg()[0]:.2f}")
    if args.accuracy:
        print("\n| RK4 substeps per 10 ms | max position error vs 32 substeps, m "
              "| max velocity error, m/s |\n|---:|---:|---:|")
        for n, dp, dv in substep_accuracy():
            print(f"| {n} | {dp:.2e} | {dv:.2e} |", flush=True)
        print()
    print(f"# best of {args.reps} (median in brackets); env-steps/s = batch x steps / s; "
          f"lax.scan unroll={args.unroll}\n")
    d = args.devices
    print(f"| config | batch | JAX env-steps/s | JAX, {d} devices | NumPy env-steps/s | JAX / NumPy (1 / {d} dev.) "
          f"| JAX per CPU-s | NumPy per CPU-s | JAX compile s | scan steps | median final error m |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for config_name in args.config:
        for batch in args.batches:
            j = bench_jax(batch, args.reps, args.unroll, args.substeps, config_name)
            j_best, j_med, j_cpu = steps_rate(batch, j)
            s_cell, s_best = "-", j_best
            if d > 1 and batch % d == 0:
                s = bench_jax(batch, args.reps, args.unroll, args.substeps, config_name, devices=d)
                s_best, s_med, _ = steps_rate(batch, s)
                s_cell = f"{s_best:.3g} ({s_med:.3g})"
            n_cell = ratio = n_cpu = "-"
            if not args.no_numpy:
                n = bench_numpy(batch, args.reps, args.substeps)
                n_best, n_med, n_c = steps_rate(batch, n)
                n_cell, n_cpu = f"{n_best:.3g} ({n_med:.3g})", f"{n_c:.3g}"
                ratio = f"{j_best / n_best:.0f}x / {s_best / n_best:.0f}x"
            print(f"| {config_name} | {batch} | {j_best:.3g} ({j_med:.3g}) | {s_cell} | {n_cell} | {ratio} "
                  f"| {j_cpu:.3g} | {n_cpu} | {j['compile_s']:.1f} | {j['steps']} "
                  f"| {j['median_final_error']:.3f} |", flush=True)
    print(f"\n# load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
