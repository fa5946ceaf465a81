"""Learned policies on the rigid-body quadrotor against Lee's geometric controller.
``python -m experiments.studies.quadrotor [--out runs/quadrotor]``

1. Training, per vehicle condition (``--vehicles``: ``nominal``, the Crazyflie defaults;
   ``randomized``, the ``quadrotor_randomized`` spreads and force noise drawn per episode): each
   algorithm of ``--algorithms`` trained by :func:`uavjax.runner.run_training` on :func:`train_env`
   (references drawn per episode from the training distribution, random starts around them; the
   run's own evaluation is the agile figure-8, period 3 s), ``OUT/<vehicle>/<algorithm>/seed_<i>/``.
   BC agents clone Lee's controller with the re-tuned gains (``--expert``, observation mode:
   it reads nothing but the observation), collected on the same task (``OUT/<vehicle>/expert.npz``),
   and continue online with the conservative settings of :data:`BC_ONLINE` (measured in
   ``docs/quadrotor.md``); the others learn from scratch under their defaults.
2. Scores (:func:`uavjax.quadrotor_evaluation.evaluate_references`): every evaluation reference
   (``EVALUATION_REFERENCES``: hover, circle, helix, figure-8 slow/4 s/agile, ramped in from rest
   over 3 s), 10-s episodes started on the reference, for every seed's policy and for Lee with the
   firmware's and the re-tuned gains (observation mode), on the nominal vehicle (1 episode: it is
   deterministic) and the randomised one (``--eval-episodes`` draws, the same for every row).
   Position RMSE and MAE per axis and overall (the mean of the axes), crashes; errors are averaged
   over the episodes that did not crash.
3. ``OUT/quadrotor.json`` (data, arguments under ``args``), ``OUT/quadrotor.md`` (tables and the
   acceptance read-out: every seed below Lee's RMSE on the agile figure-8, nominal and randomised,
   and within 1.2x of Lee on the slow one), ``OUT/quadrotor_track.png`` (the agile figure-8 flown by
   the best policy and by Lee, and their position errors over time).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Annotated

import tyro

from experiments.studies import StudyOptions, args_dict, command_line
from uavjax.io import atomic_write, write_json

NAME = "quadrotor"
VEHICLES = ("nominal", "randomized")
AGILE, SLOW = "figure8_agile", "figure8_slow"
BC_ONLINE = dict(bc_regularisation="td3bc", td3bc_alpha=0.1, actor_lr=1e-5, actor_freeze_steps=2000,
                 exploration_noise=0.05, exploration_noise_min=0.01, target_noise=0.02,
                 target_noise_clip=0.05)
"""The BC agents' online phase: TD3+BC with a small Q weight and a slow actor, small exploration. The
preset's Q-filtered phase with its noise took the clone of Lee from 2 mm to 1-5 cm and crashes
(docs/quadrotor.md, "Learning")."""


@dataclasses.dataclass(frozen=True)
class Args:
    """The quadrotor study's arguments (the defaults are the measured study)."""

    seeds: int = 4
    """seeds per algorithm, trained side by side"""
    algorithms: tuple[str, ...] = ("td3_bc", "td3")
    """algorithms trained per vehicle condition (BC agents clone --expert)"""
    vehicles: tuple[str, ...] = VEHICLES
    """training conditions: nominal, randomized"""
    bc_episodes: int = 256
    """online episodes (10 s) per seed of the BC agents"""
    scratch_episodes: int = 1024
    """episodes per seed of the agents trained from scratch"""
    num_envs: int = 32
    """environments per seed"""
    episode_steps: int = 1000
    """steps (10 ms) per training episode"""
    bc_steps: int = 20000
    """behaviour-cloning updates"""
    warmup_steps: int = 200
    """lockstep steps collected before the first update"""
    batch_size: int = 256
    """transitions per gradient update (and per BC update)"""
    actor_hidden: tuple[int, ...] = (64, 64)
    """the actor's layer sizes"""
    critic_hidden: tuple[int, ...] = (64, 64)
    """the critics' layer sizes"""
    expert: str = "lee"
    """the cloned controller: lee (re-tuned gains) or lee_firmware"""
    expert_episodes: int = 128
    """expert episodes (half on the reference, half from random starts)"""
    expert_noise: tuple[float, ...] = (0.4,)
    """std of the expert's Gaussian execution noise (normalised motor command); several: episodes at
    each level in equal shares (uavjax.experts.build); labels stay clean. DAgger rounds execute with
    the first level. Measured (docs/quadrotor.md): 0.05 left the clone crashing on 28 of 64
    randomised agile episodes, 0.2 on 10, 0.4 on none"""
    training_families: tuple[str, ...] = ()
    """reference families drawn in training (QuadrotorConfig.training_families; empty: all four)"""
    integral_observation: bool = False
    """append the position error's integral to the observation (QuadrotorConfig.integral_observation:
    Lee's own integrator, so that the clone can act on it as Lee does); measured in docs/quadrotor.md:
    it helps the randomised vehicle's slow references and costs crashes on the agile figure-8"""
    dagger_rounds: int = 0
    """DAgger rounds of the BC agents (uavjax.experts.relabel): roll out the trained policies, the
    executed action Lee's with probability --dagger-expert-share else the policy's, label every visited
    state with Lee's action, add the episodes that did not crash to the data and train again"""
    dagger_episodes: int = 64
    """relabelled episodes per DAgger round (split over the seeds' policies)"""
    dagger_expert_share: float = 0.5
    """DAgger: probability that a step executes Lee's action instead of the policy's"""
    eval_episodes: int = 16
    """randomised-vehicle episodes per reference"""
    eval_steps: int = 1000
    """steps (10 ms) per evaluation episode"""


def train_env(args: Args, vehicle: str):
    """The training task of ``vehicle``: drawn references, random starts, the agile figure-8 as the
    run's own evaluation."""
    from uavjax.envs.quadrotor_config import RANDOMIZED_OVERRIDES, QuadrotorConfig

    if vehicle not in VEHICLES:
        from uavjax.errors import UsageError

        raise UsageError(f"--vehicles: {vehicle!r} is unknown; allowed {VEHICLES}")
    extra = RANDOMIZED_OVERRIDES if vehicle == "randomized" else {}
    return QuadrotorConfig(reference_distribution="train", initial_state="random", trajectory="figure8",
                           trajectory_params={"period": 3.0, "ramp": 3.0}, episode_steps=args.episode_steps,
                           integral_observation=args.integral_observation,
                           **({"training_families": tuple(args.training_families)} if args.training_families else {}),
                           **extra)


def train_config(args: Args, vehicle: str, algorithm: str):
    from uavjax import presets
    from uavjax.config import ALGORITHM_TRAITS

    bc = ALGORITHM_TRAITS[algorithm].behaviour_cloning
    return presets.load(algorithm, env=train_env(args, vehicle), num_envs=args.num_envs,
                       episodes=args.bc_episodes if bc else args.scratch_episodes, bc_steps=args.bc_steps,
                       warmup_steps=args.warmup_steps, batch_size=args.batch_size,
                       bc_batch_size=args.batch_size, actor_hidden=tuple(args.actor_hidden),
                       critic_hidden=tuple(args.critic_hidden), **(BC_ONLINE if bc else {}))


def describe(args: Args) -> str:
    return (f"study quadrotor: {', '.join(args.algorithms)} x {args.seeds} seeds on the "
            f"{' and '.join(args.vehicles)} quadrotor, against Lee's controller")


def _expert(args: Args, env, path: Path, log):
    from uavjax import experts

    noise = experts.noise_record(args.expert_noise)
    wanted = {"source": args.expert, "num_episodes": args.expert_episodes,
              "execution_noise_std": noise, "seed": 0, "env": env.to_dict()}
    t = time.perf_counter()
    data, reused = experts.load_or_build(path, wanted, lambda: experts.build(
        env, [experts.controller_expert(args.expert, env)], args.expert_episodes,
        execution_noise_std=noise, description=experts.QUADROTOR_EXPERTS[args.expert]))
    log(f"[quadrotor] expert: reusing {path}" if reused else
        f"[quadrotor] expert: {args.expert_episodes} episodes in {time.perf_counter() - t:.0f} s -> {path}")
    return data


def train(args: Args, out: Path, *, resume: bool, overwrite: bool, log) -> dict:
    """Every (vehicle, algorithm) run; returns ``{vehicle: {algorithm: {"dirs", "timing"}}}``."""
    from uavjax.runner import run_training

    runs: dict = {}
    for vehicle in args.vehicles:
        runs[vehicle] = {}
        for algorithm in args.algorithms:
            config = train_config(args, vehicle, algorithm)
            expert = _expert(args, config.env, out / vehicle / "expert.npz", log) if config.uses_bc else None
            log(f"[quadrotor] training {algorithm} on the {vehicle} vehicle: {args.seeds} seeds x "
                f"{config.episodes} episodes")
            t = time.perf_counter()
            result = run_training(config, args.seeds, out / vehicle, expert=expert, resume=resume,
                                  overwrite=overwrite, checkpoint_interval=60.0)
            timing = {"compile": result.compile_seconds, "run": result.run_seconds}
            rounds = args.dagger_rounds if config.uses_bc else 0
            kept = []
            for r in range(1, rounds + 1):
                t_collect = time.perf_counter()
                expert, n_kept = _dagger_data(args, config, expert, result.seed_dirs,
                                              out / vehicle / f"dagger_{r}.npz", r, log)
                kept.append(n_kept)
                timing["dagger_collect"] = timing.get("dagger_collect", 0.0) + time.perf_counter() - t_collect
                log(f"[quadrotor] DAgger round {r}: training {algorithm} again on {expert.num_episodes} episodes")
                result = run_training(config, args.seeds, out / vehicle / f"dagger_{r}", expert=expert,
                                      resume=resume, overwrite=overwrite, checkpoint_interval=60.0)
                timing["compile"] += result.compile_seconds
                timing["run"] += result.run_seconds
            runs[vehicle][algorithm] = {
                "dirs": [str(d) for d in result.seed_dirs],
                "timing": {**timing, "this_call": time.perf_counter() - t},
                **({"dagger_kept_episodes": kept} if rounds else {})}
    return runs


def _dagger_data(args: Args, config, dataset, seed_dirs, path: Path, round_: int, log):
    """The data of DAgger round ``round_``: ``dataset`` plus relabelled episodes of the policies in
    ``seed_dirs`` that did not crash (``uavjax.experts.relabel``), saved at ``path`` (reused while the
    policies and settings are the same). Returns the aggregate and the number of episodes added."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import uavjax
    from uavjax import experts
    from uavjax.envs import QuadrotorEnv

    policies = [uavjax.load_policy(d) for d in seed_dirs]
    wanted = {"source": f"DAgger round {round_} of {args.expert}", "base_episodes": dataset.num_episodes,
              "policies_sha256": [p.params_sha256 for p in policies], "episodes": args.dagger_episodes,
              "expert_share": args.dagger_expert_share, "execution_noise_std": args.expert_noise[0]}
    found = experts.find(path, wanted)
    if found is not None:
        log(f"[quadrotor] DAgger round {round_}: reusing {path}")
        return found, found.num_episodes - dataset.num_episodes
    env = QuadrotorEnv(config.env)
    expert = experts.controller_expert(args.expert, config.env)
    obs, actions = [np.asarray(dataset.observations)], [np.asarray(dataset.actions)]
    crashed_total = 0
    for i, policy in enumerate(policies):
        n = args.dagger_episodes // len(policies) + (i < args.dagger_episodes % len(policies))
        part, crashed = experts.relabel(env, expert, experts.from_policy(policy), jax.random.PRNGKey(
            10_000 * round_ + i), n, args.dagger_expert_share, args.expert_noise[0])
        obs.append(np.asarray(part.observations)[~crashed])
        actions.append(np.asarray(part.actions)[~crashed])
        crashed_total += int(crashed.sum())
    added = sum(len(o) for o in obs[1:])
    log(f"[quadrotor] DAgger round {round_}: {added} relabelled episodes kept, {crashed_total} crashed "
        "(dropped)")
    merged = experts.ExpertDataset(jnp.asarray(np.concatenate(obs)), jnp.asarray(np.concatenate(actions)),
                                   {**dataset.metadata, **wanted})
    experts.save(merged, path)
    return experts.load(path), added


def score(args: Args, runs: dict, log) -> dict:
    """``{condition: {row: {reference: [summary per seed]}}}`` for the trained policies and Lee."""
    dirs = {f"{algorithm} ({vehicle}-trained)": run["dirs"]
            for vehicle, by_alg in runs.items() for algorithm, run in by_alg.items()}
    return score_policies(dirs, args.eval_steps, args.eval_episodes, log)


LEE_ROWS: dict[str, tuple[str, str]] = {
    "Lee (firmware gains, oracle)": ("firmware", "oracle"),
    "Lee (firmware gains, observation)": ("firmware", "observation"),
    "Lee (re-tuned gains, oracle)": ("re-tuned", "oracle"),
    "Lee (re-tuned gains, observation)": ("re-tuned", "observation"),
}
"""Lee's rows, ``label: (gains, mode)``: the oracle reads the reference's exact acceleration and jerk
(as the firmware reads its setpoint), the observation mode estimates them from the preview."""


def score_policies(dirs: dict, eval_steps: int = 1000, eval_episodes: int = 16, log=print) -> dict:
    """Lee with both gain sets and the saved policies ``{row label: [policy or seed dir, ...]}`` on
    every evaluation reference, nominal (1 episode) and randomised vehicle (``eval_episodes``, the
    same draws for every row): ``{condition: {row: {reference: [summary per policy]}}}``. The task's
    observation options (previews, integral) are those the policies were trained with."""
    import uavjax
    from uavjax import quadrotor_evaluation as qe
    from uavjax.envs import QuadrotorConfig, QuadrotorEnv
    from uavjax.envs import quadrotor_references as qref
    from uavjax.envs.quadrotor_config import RANDOMIZED_OVERRIDES
    from uavjax.quadrotor_control import FIRMWARE_GAINS, TUNED_GAINS, lee_controller

    refs = qref.evaluation_references()
    gains = {"firmware": FIRMWARE_GAINS, "re-tuned": TUNED_GAINS}
    rows = {}
    for label, (name, mode) in LEE_ROWS.items():
        rows[label] = [lambda env, g=gains[name], m=mode: (
            lambda r: lee_controller(env, m, g, reference=r if m == "oracle" else None))]
    bases = set()
    for label, paths in dirs.items():
        policies = [uavjax.load_policy(d) for d in paths]
        bases |= {p.env_config.nominal().replace(trajectory="figure8", trajectory_params=(),
                                                 reference_distribution="train", initial_state="reference",
                                                 episode_steps=eval_steps) for p in policies}
        rows[label] = [(lambda env, p=p: (lambda r: p.functional())) for p in policies]
    if len(bases) > 1:
        raise ValueError("the policies were trained with different observations or step sizes; score "
                         "them apart")
    base = bases.pop() if bases else QuadrotorConfig(reference_distribution="train", episode_steps=eval_steps)
    out = {}
    for condition, over, n in (("nominal", {}, 1), ("randomized", RANDOMIZED_OVERRIDES, eval_episodes)):
        env = QuadrotorEnv(base.replace(**over))
        out[condition] = {}
        for row, makers in rows.items():
            t = time.perf_counter()
            per_seed = [qe.evaluate_references(env, make(env), refs, num_episodes=n) for make in makers]
            out[condition][row] = {name: [s[name] for s in per_seed] for name in refs}
            log(f"[quadrotor] scored {row} on the {condition} vehicle in {time.perf_counter() - t:.0f} s")
    return out


def acceptance(scores: dict, lee: str = "Lee (re-tuned gains, observation)") -> dict:
    """Per trained row: whether every seed's overall RMSE is below ``lee``'s on the agile figure-8
    (nominal and randomised, no crash) and within 1.2x of it on the slow one."""
    out = {}
    rmse = lambda s: s["position"]["rmse"]["overall"] if not s["crashes"] else float("inf")  # noqa: E731
    for row in scores["nominal"]:
        if row.startswith("Lee"):
            continue
        checks = {}
        for condition in scores:
            ref_agile, ref_slow = (rmse(scores[condition][lee][r][0]) for r in (AGILE, SLOW))
            agile = [rmse(s) for s in scores[condition][row][AGILE]]
            slow = [rmse(s) for s in scores[condition][row][SLOW]]
            checks[f"{condition}: agile < Lee"] = all(a < ref_agile for a in agile)
            checks[f"{condition}: slow <= 1.2 x Lee"] = all(s <= 1.2 * ref_slow for s in slow)
        out[row] = checks
    return out


def run(args: Args, out: Path, *, resume: bool = True, overwrite: bool = False, log=print) -> dict:
    """Train, score and report into ``out`` (see the module docstring); returns the JSON data."""
    out = Path(out)
    runs = train(args, out, resume=resume, overwrite=overwrite, log=log)
    scores = score(args, runs, log)
    data = json.loads(json.dumps({
        "args": args_dict(args), "runs": runs, "scores": scores,
        "acceptance": {lee: acceptance(scores, lee) for lee in LEE_ROWS},
        "configs": {v: {a: train_config(args, v, a).to_dict() for a in args.algorithms} for v in args.vehicles},
    }, default=str))
    from experiments.studies.quadrotor_report import figure, render

    out.mkdir(parents=True, exist_ok=True)
    figure(args, runs, out / "quadrotor_track.png")
    atomic_write(out / "quadrotor.md", render(data))
    write_json(out / "quadrotor.json", data)
    return data


def section(data: dict) -> str:
    from experiments.studies.quadrotor_report import render

    return "## Extra study: the rigid-body quadrotor against Lee's controller\n\n" + render(data)


@dataclasses.dataclass(kw_only=True)
class Options(StudyOptions):
    """Train TD3-family policies on the quadrotor and score them against Lee's controller."""

    out: Path = Path("runs/quadrotor")
    """output directory (expert data, training, results)"""
    args: Annotated[Args, tyro.conf.arg(name="")] = dataclasses.field(default_factory=Args)


def main(argv: list[str] | None = None) -> int:
    from experiments.studies.quadrotor_report import render

    return command_line(Options, argv, prog="python -m experiments.studies.quadrotor", description=__doc__,
                        run=run, render=render)


if __name__ == "__main__":
    sys.exit(main())
