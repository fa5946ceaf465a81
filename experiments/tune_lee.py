"""Re-tune Lee's controller on the quadrotor task's own cost.

``python -m experiments.tune_lee [--episodes 64] [--steps 500] [--maxiter 800] [--out FILE]``

Objective: the task's cost (``-reward``, ``QuadrotorConfig``'s weights, ``termination_penalty`` on a
crash and nothing after it), summed over an episode and averaged over a fixed set of training
episodes: ``--episodes`` draws of the training distribution of references (``reference_distribution
="train"``, random starts) for each of two vehicles' conditions, nominal (``quadrotor``) and randomised
(``quadrotor_randomized``), ``--steps`` steps each; the same keys for every candidate (seed 0), so the
objective is a deterministic function of the gains. The controller is the oracle mode (the episode's
reference given to it) and sees only nominal parameters.

Search: Nelder–Mead (scipy) over ten numbers, the logarithms of factors on the firmware's gains,
grouped as the law's structure suggests: position loop ``kp``, ``kv`` (horizontal, vertical), attitude
loop ``kr``, ``kw`` (roll/pitch, yaw), and the two integrals ``kip`` (all axes; from 0.5 1/s³, the
firmware has none) and ``kir`` (all axes). The program is compiled once (gains are traced). Prints the
firmware's and the tuned objective and gains; ``--out`` writes them as JSON. The result is committed as
``uavjax.quadrotor_control.TUNED_GAINS``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from uavjax.envs import make_env
from uavjax.quadrotor_control import FIRMWARE_GAINS, LeeGains, lee_controller

XY_Z = np.array([1.0, 1.0, 0.0])     # masks: horizontal axes / vertical axis
INITIAL_KIP = 0.5


def gains_from(theta: jax.Array) -> LeeGains:
    """Gains from the ten log-factors (see the module docstring)."""
    f = jnp.exp(theta)
    split = lambda a, b: a * XY_Z + b * (1 - XY_Z)  # noqa: E731
    return LeeGains(kp=FIRMWARE_GAINS.kp * split(f[0], f[1]), kv=FIRMWARE_GAINS.kv * split(f[2], f[3]),
                    kr=FIRMWARE_GAINS.kr * split(f[4], f[5]), kw=FIRMWARE_GAINS.kw * split(f[6], f[7]),
                    kip=INITIAL_KIP * f[8] * jnp.ones(3), kir=FIRMWARE_GAINS.kir * f[9])


def make_objective(episodes: int, steps: int, seed: int = 0):
    """``objective(gains) -> mean episode cost`` over both conditions, compiled once."""
    envs = [make_env(name, reference_distribution="train", initial_state="random", episode_steps=steps)
            for name in ("quadrotor", "quadrotor_randomized")]
    keys = jax.random.split(jax.random.key(seed), episodes)

    def episode_cost(env, gains, key):
        state = env.reset(key)
        init, apply = lee_controller(env, "oracle", gains, reference=state.info["reference"])

        def body(c, _):
            state, carry, alive = c
            action, carry = apply(carry, state.obs)
            state = env.step(state, action)
            cost = jnp.where(alive, -state.reward, 0.0)
            return (state, carry, alive * (1.0 - state.done)), cost

        _, costs = jax.lax.scan(body, (state, init(state.obs), jnp.float32(1.0)), None, length=steps)
        return jnp.sum(costs)

    @jax.jit
    def objective(gains):
        per_env = [jnp.mean(jax.vmap(lambda k, env=env: episode_cost(env, gains, k))(keys))
                   for env in envs]
        return jnp.mean(jnp.stack(per_env)), jnp.stack(per_env)

    return objective


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.tune_lee", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=64, help="episodes per condition")
    parser.add_argument("--steps", type=int, default=500, help="steps per episode (dt 0.01 s)")
    parser.add_argument("--maxiter", type=int, default=800, help="Nelder–Mead iterations")
    parser.add_argument("--out", default=None, help="write the result as JSON here")
    args = parser.parse_args(argv)
    from scipy.optimize import minimize

    objective = make_objective(args.episodes, args.steps)
    t0 = time.perf_counter()
    firmware, per = objective(FIRMWARE_GAINS)
    print(f"compiled and ran in {time.perf_counter() - t0:.1f} s; firmware gains: cost "
          f"{float(firmware):.4f} (nominal {float(per[0]):.4f}, randomised {float(per[1]):.4f})",
          flush=True)
    theta0 = np.zeros(10)
    history = []

    def f(theta):
        value = float(objective(gains_from(jnp.asarray(theta, jnp.float32)))[0])
        history.append(value)
        if len(history) % 50 == 0:
            print(f"  {len(history)} evaluations, best {min(history):.4f}", flush=True)
        return value if np.isfinite(value) else 1e9

    result = minimize(f, theta0, method="Nelder-Mead",
                      options={"maxiter": args.maxiter, "xatol": 1e-3, "fatol": 1e-5,
                               "initial_simplex": np.vstack([theta0, theta0 + 0.4 * np.eye(10)])})
    tuned = gains_from(jnp.asarray(result.x, jnp.float32))
    best, per = objective(tuned)
    out = {"objective": "mean episode cost, training references, random starts, nominal and "
                        "randomised vehicles",
           "episodes_per_condition": args.episodes, "steps": args.steps,
           "evaluations": len(history), "firmware_cost": float(firmware),
           "tuned_cost": float(best), "tuned_cost_nominal": float(per[0]),
           "tuned_cost_randomized": float(per[1]), "log_factors": [float(x) for x in result.x],
           "gains": tuned.as_dict(), "seconds": time.perf_counter() - t0,
           "load_average": os.getloadavg()[0]}
    print(json.dumps(out, indent=1))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
