"""Lee's controller on every quadrotor reference, nominal and randomised vehicle.

``python -m experiments.quadrotor_scores [--episodes 32] [--steps 1000] [--protocols ramped steady]
[--out FILE.json]``

Rows: the firmware's and the re-tuned gains (``uavjax.quadrotor_control``), each in the oracle mode
(the reference's analytic acceleration and jerk) and the observation mode (estimated from the preview
offsets); columns: position RMSE and MAE per axis and overall (the mean of the axes; docs/task.md §4), and the
crashes. Every episode lasts ``--steps`` steps of 10 ms and starts on the reference
(``initial_state="reference"``: its position, velocity, and the attitude and rates its acceleration
and jerk need). Protocols: ``ramped``, the evaluation references as defined
(``EVALUATION_REFERENCES``: the moving ones ramp in from rest over 3 s); ``steady``, the same
references without the ramp (started on the curve at full speed: steady tracking only). Nominal: the Crazyflie defaults, one episode (it is deterministic). Randomised: the
``quadrotor_randomized`` preset (mass ±10 %, inertia ±20 %, f_max ±10 % per motor, τ_m ±30 %, an
Ornstein–Uhlenbeck force of 6 mN), ``--episodes`` episodes with the same draws for every row; errors
are averaged over the episodes that did not crash. The controller always gets the nominal values.
"""
from __future__ import annotations

import argparse
import json
import os
import time

from uavjax import quadrotor_evaluation as qe
from uavjax.envs import make_env
from uavjax.envs import quadrotor_references as qref
from uavjax.quadrotor_control import FIRMWARE_GAINS, TUNED_GAINS, lee_controller

CONTROLLERS = {
    "Lee (firmware gains, oracle)": (FIRMWARE_GAINS, "oracle"),
    "Lee (firmware gains, observation)": (FIRMWARE_GAINS, "observation"),
    "Lee (tuned gains, oracle)": (TUNED_GAINS, "oracle"),
    "Lee (tuned gains, observation)": (TUNED_GAINS, "observation"),
}
CONDITIONS = {"nominal": "quadrotor", "randomized": "quadrotor_randomized"}


def scores(episodes: int = 32, steps: int = 1000, protocols=("ramped", "steady"),
           controllers=CONTROLLERS) -> dict:
    """``{"<condition> vehicle, <protocol> references": {controller: {reference: summary}}}``
    (summaries of :func:`uavjax.quadrotor_evaluation.evaluate`)."""
    out = {}
    for (condition, preset), protocol in ((c, p) for c in CONDITIONS.items() for p in protocols):
        refs = qref.evaluation_references(steady=protocol == "steady")
        env = make_env(preset, reference_distribution="train", episode_steps=steps)
        n = 1 if condition == "nominal" else episodes
        key = f"{condition} vehicle, {protocol} references"
        out[key] = {}
        for label, (gains, mode) in controllers.items():
            def policy(reference, gains=gains, mode=mode):
                return lee_controller(env, mode, gains,
                                      reference=reference if mode == "oracle" else None)
            out[key][label] = qe.evaluate_references(env, policy, refs, num_episodes=n)
    return out


def table(results: dict) -> str:
    lines = []
    for condition, by_controller in results.items():
        lines.append(f"\n{condition}\n")
        lines.append("| controller | reference | RMSE x mm | RMSE y mm | RMSE z mm | RMSE overall mm "
                     "| MAE x mm | MAE y mm | MAE z mm | MAE overall mm | crashes |")
        lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for label, by_reference in by_controller.items():
            for name, s in by_reference.items():
                r, a = s["position"]["rmse"], s["position"]["mae"]
                lines.append(f"| {label} | {name} | " + " | ".join(
                    f"{1e3 * v[k]:.2f}" for v in (r, a) for k in ("x", "y", "z", "overall"))
                    + f" | {s['crashes']}/{s['episodes']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.quadrotor_scores", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=32, help="randomised episodes per reference")
    parser.add_argument("--steps", type=int, default=1000, help="steps per episode (10 ms each)")
    parser.add_argument("--protocols", nargs="+", default=["ramped", "steady"],
                        choices=["ramped", "steady"], help="references ramped in from rest, or not")
    parser.add_argument("--out", default=None, help="also write the scores as JSON here")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    results = scores(args.episodes, args.steps, tuple(args.protocols))
    print(f"# Lee on the quadrotor references: position errors in mm, {args.steps} steps of 10 ms; "
          f"{time.perf_counter() - t0:.0f} s, load average "
          f"{os.getloadavg()[0]:.2f}")
    print(table(results))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
