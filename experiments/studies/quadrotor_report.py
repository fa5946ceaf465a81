"""The quadrotor study's report: Markdown tables from its JSON, and the track figure."""
from __future__ import annotations

from pathlib import Path

REFERENCES = ("hover", "circle", "helix", "figure8_slow", "figure8", "figure8_agile")


def _mm(x: float) -> str:
    return f"{1e3 * x:.2f}"


def _cell(summaries: list[dict]) -> str:
    """Mean over seeds (worst seed) of the overall RMSE, mm, and the crashes."""
    values = [s["position"]["rmse"]["overall"] for s in summaries]
    crashes = sum(s["crashes"] for s in summaries)
    episodes = sum(s["episodes"] for s in summaries)
    finite = [v for v in values if v == v]
    if not finite:
        return f"**{crashes}/{episodes} crashed**"
    if len(values) == 1:
        text = _mm(finite[0])
    else:
        text = f"{_mm(sum(finite) / len(finite))} ({_mm(max(finite))})"
    return text + (f" **{crashes}/{episodes} crashed**" if crashes else "")


def tables(data: dict) -> str:
    lines = []
    for condition, rows in data["scores"].items():
        n = data["args"]["eval_episodes"] if condition == "randomized" else 1
        lines += [f"\n**{condition.capitalize()} vehicle** ({n} episode{'s' if n > 1 else ''} per "
                  "reference): position RMSE overall, mm; trained rows: mean over seeds (worst seed)\n",
                  "| controller | " + " | ".join(REFERENCES) + " |",
                  "|---|" + "---:|" * len(REFERENCES)]
        for row, by_ref in rows.items():
            lines.append(f"| {row} | " + " | ".join(_cell(by_ref[r]) for r in REFERENCES) + " |")
    lines += ["\nAgile figure-8 (period 3 s) per axis, mm, mean over seeds — RMSE x / y / z, MAE x / y / z:\n",
              "| vehicle | controller | RMSE x | RMSE y | RMSE z | MAE x | MAE y | MAE z |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    for condition, rows in data["scores"].items():
        for row, by_ref in rows.items():
            ok = [s for s in by_ref["figure8_agile"] if s["position"]["rmse"]["overall"] == s["position"]["rmse"]["overall"]]
            if not ok:
                continue
            mean = lambda kind, axis: sum(s["position"][kind][axis] for s in ok) / len(ok)  # noqa: E731
            lines.append(f"| {condition} | {row} | " + " | ".join(
                _mm(mean(kind, axis)) for kind in ("rmse", "mae") for axis in "xyz") + " |")
    return "\n".join(lines) + "\n"


def settings(data: dict) -> str:
    args = data["args"]
    parts = []
    for vehicle, by_alg in data["runs"].items():
        for algorithm, run in by_alg.items():
            t = run["timing"]
            parts.append(f"{algorithm} on the {vehicle} vehicle: compile {t['compile']:.0f} s, run "
                         f"{t['run']:.0f} s ({len(run['dirs'])} seeds side by side)")
    return (f"Training: references drawn per episode from the training distribution, random starts, "
            f"{args['num_envs']} envs per seed, 10-ms steps, {args['episode_steps']}-step episodes; BC "
            f"agents clone `{args['expert']}` ({args['expert_episodes']} expert episodes{_noise(args)}, "
            f"{args['bc_steps']} BC updates) and continue for {args['bc_episodes']} episodes with TD3+BC (α 0.1, actor lr "
            f"1e-5); from-scratch agents train {args['scratch_episodes']} episodes under their defaults. "
            + ("Observation with the position error's integral. " if args["integral_observation"] else "")
            + "Times: " + "; ".join(parts) + ". Scores: 10-s episodes on the evaluation references "
            "(ramped in from rest over 3 s), started on the reference; errors averaged over the episodes "
            "that did not crash.")


def _noise(args: dict) -> str:
    """The expert's execution noise as the report states it (absent from records older than it)."""
    if "expert_noise" not in args:
        return ""
    levels = args["expert_noise"] if isinstance(args["expert_noise"], (list, tuple)) else [args["expert_noise"]]
    return " executed with noise σ " + " / ".join(f"{x:g}" for x in levels)


def verdicts(data: dict) -> str:
    lines = []
    for lee, by_row in data["acceptance"].items():
        for row, checks in by_row.items():
            failed = [k for k, ok in checks.items() if not ok]
            lines.append(f"- {row} against {lee}: " + ("every check met (" + ", ".join(checks) + ")"
                                                       if not failed else "NOT met: " + ", ".join(failed)))
    return "Acceptance, every seed (a crash fails its check):\n\n" + "\n".join(lines) + "\n"


def render(data: dict) -> str:
    return settings(data) + "\n" + tables(data) + "\n" + verdicts(data)


def figure(args, runs: dict, path: Path) -> None:
    """The agile figure-8 (nominal vehicle) flown by the first trained row's seed 0 and by Lee with
    the re-tuned gains: the x-y track and the position error over time."""
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import uavjax
    from uavjax import quadrotor_evaluation as qe
    from uavjax.envs import QuadrotorEnv
    from uavjax.quadrotor_control import TUNED_GAINS, lee_controller

    vehicle, by_alg = next(iter(runs.items()))
    algorithm, run = next(iter(by_alg.items()))
    policy = uavjax.load_policy(run["dirs"][0])
    env = QuadrotorEnv(policy.env_config.evaluation_config().with_reference("figure8_agile")
                       .replace(episode_steps=args.eval_steps))
    flights = {f"{algorithm} ({vehicle}-trained, seed 0)": policy.functional(),
               "Lee (re-tuned gains, observation)": lee_controller(env, "observation", TUNED_GAINS)}
    fig, (ax_track, ax_err) = plt.subplots(1, 2, figsize=(11, 4.2))
    for i, (label, (init, apply)) in enumerate(flights.items()):
        ep = jax.device_get(jax.jit(lambda k, init=init, apply=apply: qe.rollout(env, init, apply, k))(
            jax.random.PRNGKey(0)))
        p, ref = np.asarray(ep.position), np.asarray(ep.target_position)
        if i == 0:
            ax_track.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
        ax_track.plot(p[:, 0], p[:, 1], lw=1, label=label)
        t = np.arange(1, len(p) + 1) * env.config.dt
        ax_err.semilogy(t, 1e3 * np.linalg.norm(p - ref, axis=1) + 1e-3, lw=1, label=label)
    ax_track.set(xlabel="x (m)", ylabel="y (m)", title="agile figure-8 (period 3 s), nominal vehicle")
    ax_track.axis("equal")
    ax_track.legend(fontsize=8)
    ax_err.set(xlabel="t (s)", ylabel="|position error| (mm)", title="position error")
    ax_err.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
