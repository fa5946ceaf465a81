"""Train one algorithm on several seeds: ``python -m experiments.train --algorithm td3_lstm_bc --seeds 4 --out DIR``.

Every :class:`~uavjax.config.TrainConfig` field is a flag (``--episodes 256 --num-envs 16``,
``--actor-hidden 64 64``, ``--env.dt 0.05``, ``--env.trajectory-params radius=3 speed=0.3``). Results,
checkpoints and the expert dataset go under ``--out`` (see :mod:`uavjax.runner`), each seed's
TensorBoard events to ``DIR/<algorithm>/tb/seed_<i>/`` after every chunk (``tensorboard --logdir
DIR``; ``--no-tensorboard``: none); an interrupted run continues from its latest checkpoint when
started again with the same flags.

Behaviour-cloning agents (``td3_bc``, ``td3_lstm_bc``) need expert data: ``--expert pd`` (the default for
them) collects it with the observation-only PD controller (:func:`uavjax.experts.build`: half the
episodes from rest, half from random starts, its actions executed with Gaussian noise of std
``--expert-noise``, each state labelled with the controller's clean action, DAgger-style), and saves
it as ``DIR/expert_pd.npz`` (reused by a later run with the same settings); ``pd_linear`` and
``pd_weak`` (:data:`uavjax.experts.CONTROLLER_EXPERTS`) are collected the same way into
``DIR/expert_<name>.npz``; ``--expert DIR/<algorithm>/seed_<i>`` collects a trained policy the same
way (``DIR/expert_policy.npz``); ``--expert FILE`` loads a dataset saved by
:func:`uavjax.experts.save`.

``--grid FIELD=V1,V2,...`` (repeatable) trains every combination of the values × every seed in one
compiled program (:mod:`uavjax.grid`; only the ``Hyperparams`` fields can be gridded: actor_lr,
critic_lr, bc_lr, gamma, tau, exploration_noise, exploration_noise_min, target_noise,
target_noise_clip, bc_weight, td3bc_alpha), each point's runs in ``DIR/<algorithm>/<run id>/seed_<i>/``,
and writes ``grid_ranking.md``/``.json`` and ``grid_eval_mae.png`` beside them
(:mod:`uavjax.grid_report`).

``--num-processes P --process-id I`` shares the run among P processes (:mod:`uavjax.processes`), on
one machine or several: each runs the same command with its own I and trains its contiguous share of
the seeds, writing the same ``seed_<i>/`` outputs a one-process run would (checkpoints per process in
``checkpoints/process_<I>_of_<P>/``); process 0 waits for every seed's outputs in ``--out`` and
prints them all. With ``--coordinator HOST:PORT`` the processes form one ``jax.distributed`` cluster
and process 0 gathers the results with a collective instead (no shared ``--out`` needed). On one
machine give each process its share of the cores with ``--devices``.

An ``--out`` that holds a run of another config (or other seeds, or other expert data) is refused,
naming the differing fields, unless ``--overwrite`` is given; ``--no-resume`` starts this same run over.

Exit status: 0 done, 1 training failed (non-finite values, a failed write such as a full disk: the
last complete checkpoint is kept, rerun the same command to resume), 2 bad arguments (a bad flag or
config value, an unusable ``--out``, a damaged expert file, a run directory of another config). Every
error is one line ``error: ...`` on stderr, without a traceback.
"""
from __future__ import annotations

from experiments.cli import FAST_COMPILE, default_xla_flags, host_devices_flag

if __name__ == "__main__":  # before jax starts its backend; XLA_FLAGS of your own win
    default_xla_flags(FAST_COMPILE, host_devices_flag())

import dataclasses
import sys
import time
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from experiments.cli import check_devices, parse_trajectory_params, run_main
from experiments.flags import EnvOptions, QuadrotorFlags, TrainOptions
from uavjax.config import TrainConfig
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import UsageError
from uavjax.validation import is_integer

EXPERT_FILE = "expert_pd.npz"
RECOVERY_OVERLAY = "recovery"


@dataclasses.dataclass(kw_only=True)
class Options:
    """Train one algorithm of the TD3 family on several seeds (uavjax.runner.run_training)."""

    out: Path
    """output directory (results, checkpoints, expert data)"""
    algorithm: Literal["ddpg", "td3", "td3_lstm", "td3_bc", "td3_lstm_bc"] = "td3_lstm_bc"
    """the algorithm; its preset (uavjax/presets/<task>/<algorithm>.toml) gives every field not given"""
    overlay: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """an overlay of the preset (uavjax/presets/<task>/overlays/<name>.toml, e.g. 'published', the
    published TD3 learner), applied before the flags (repeatable)"""
    seeds: int = 4
    """number of seeds, trained side by side in one program"""
    first_seed: int = 0
    """seeds are first_seed … first_seed + seeds - 1"""
    task: Literal["paper", "quadrotor", "quadrotor_randomized", "quadrotor_recovery"] = "paper"
    """the task: the paper's UAV (its fields as --env.FIELD) or the rigid-body quadrotor, nominal,
    with the randomised vehicle and force noise, or recovering to hover from tumbling starts (its
    fields as --quadrotor.FIELD; docs/quadrotor.md; recovery applies the overlay 'recovery' first and
    prints each seed's success rate on 1000 fixed starts)"""
    expert: Optional[str] = None
    """expert data for td3_bc / td3_lstm_bc: a controller to collect them with (paper task: 'pd', the
    observation-only PD, the default; 'pd_linear'; 'pd_weak'; quadrotor: 'lee', Lee's controller with
    the re-tuned gains, the default; 'lee_firmware'), a trained policy's directory
    (DIR/<algorithm>/seed_<i>), or the path of a saved dataset"""
    expert_episodes: int = 64
    """episodes collected by --expert pd (half from rest, half from random starts)"""
    expert_noise: Optional[float] = None
    """--expert pd: std of the Gaussian execution noise (action units; default 0.5 m/s² on the
    paper's task, 0.05 on the quadrotor's); labels stay clean"""
    expert_seed: int = 0
    """--expert pd: key of the collection"""
    resume: bool = True
    """continue from the latest checkpoint in --out (--no-resume starts over)"""
    overwrite: bool = False
    """replace a run of another config, seeds or expert data found in --out (without it, such a
    directory is refused)"""
    progress: bool = True
    """show a progress bar"""
    tensorboard: bool = True
    """write TensorBoard event files of every seed to DIR/<algorithm>/tb/[<run id>/]seed_<i>/ after
    every chunk (watch with tensorboard --logdir DIR); --no-tensorboard writes none (the CSV logs stay)"""
    keep_checkpoints: int = 3
    """checkpoints kept (the latest ones)"""
    checkpoint_every: Optional[int] = None
    """write a checkpoint every this many chunks (chunk_rounds rounds each) instead of every
    --checkpoint-seconds; the last chunk is always saved"""
    checkpoint_seconds: float = 30.0
    """without --checkpoint-every: write a checkpoint when this many seconds of training have passed
    since the last one (a kill loses at most that much)"""
    grid: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """a hyperparameter grid axis FIELD=V1,V2,... (repeat for more fields; their combinations × the
    seeds run as one program); FIELD is one of the Hyperparams fields (actor_lr, critic_lr, bc_lr,
    gamma, tau, exploration_noise, exploration_noise_min, target_noise, target_noise_clip, bc_weight,
    td3bc_alpha)"""
    devices: Optional[int] = None
    """XLA CPU devices the seeds are split over (default: one per core; each gets an equal share of
    the seeds, so at most the largest divisor of --seeds is used)"""
    num_processes: int = 1
    """processes sharing this run (uavjax.processes): every one runs the same command with its own
    --process-id and trains its contiguous share of the seeds, on one machine or several (sharing
    --out: process 0 then waits for every seed and prints them all)"""
    process_id: int = 0
    """this process's index in [0, --num-processes)"""
    coordinator: str | None = None
    """with --num-processes: HOST:PORT of process 0 (the same in every process; process 0 listens on
    it): the processes join one jax.distributed cluster and process 0 gathers every seed's results
    through it, so --out need not be shared (without it the processes are independent)"""
    wait_for_all: bool = True
    """with --num-processes: process 0 waits for every seed's outputs in --out and prints them all
    (--no-wait-for-all where the processes do not share --out)"""
    quadrotor: QuadrotorFlags = dataclasses.field(default_factory=QuadrotorFlags)
    config: Annotated[TrainOptions, tyro.conf.arg(name="")] = dataclasses.field(default_factory=TrainOptions)


def build_config(options: Options) -> TrainConfig:
    """The validated :class:`TrainConfig` of the parsed flags (``ConfigError``/``ValueError`` if invalid)."""
    from experiments.cli import given

    from uavjax import presets

    fields = {k: v for k, v in dataclasses.asdict(options.config).items() if v is not None}
    env = fields.pop("env")
    quad = given(options.quadrotor, "--quadrotor.")
    overlays = (RECOVERY_OVERLAY, *options.overlay) if options.task == "quadrotor_recovery" \
        else options.overlay
    load = lambda env: presets.load(options.algorithm, env=env, overlays=overlays, **fields)  # noqa: E731
    if options.task == "paper":
        if quad:
            raise UsageError(f"--quadrotor.{sorted(quad)[0].replace('_', '-')} needs --task quadrotor "
                             "(or quadrotor_randomized, quadrotor_recovery)")
        env["trajectory_params"] = parse_trajectory_params(env["trajectory_params"])
        return load(EnvConfig(**env))
    changed = sorted(k for k, v in env.items() if v != getattr(EnvOptions(), k))
    if changed:
        raise UsageError(f"--env.{changed[0].replace('_', '-')} sets the paper's task; with --task "
                         f"{options.task} give --quadrotor.FIELD flags")
    from uavjax.envs.quadrotor import QUADROTOR_PRESETS

    return load(QUADROTOR_PRESETS[options.task].replace(**quad))


def make_controller_expert(name: str, config: TrainConfig, out: Path, episodes: int, noise: float,
                           seed: int):
    """``out/expert_<name>.npz``: the controller ``name`` (:data:`uavjax.experts.CONTROLLER_EXPERTS`)
    on the training task (:func:`uavjax.experts.build`), reused if the same settings made it."""
    from uavjax import experts

    from uavjax.envs.tasks import task_of

    task = task_of(config.env)
    noise = task.expert_noise if noise is None else noise
    path = out / (EXPERT_FILE if name == "pd" else f"expert_{name}.npz")
    source = "pd_controller(mode='observation')" if name == "pd" else name
    wanted = {"source": source, "seed": seed, "num_episodes": episodes,
              "execution_noise_std": noise, "env": task.without_action_noise(config.env).to_dict()}
    dataset, _ = experts.load_or_build(path, wanted, lambda: experts.build(
        config.env, [experts.controller_expert(name, config.env)], episodes, execution_noise_std=noise,
        seed=seed, description=experts.experts_for(config.env)[name]))
    return dataset, path


def make_policy_expert(policy_path: Path, config: TrainConfig, out: Path, episodes: int, noise: float,
                       seed: int):
    """``out/expert_policy.npz``: the trained policy at ``policy_path`` (a ``DIR/<algorithm>/seed_<i>``
    of this command, or its ``policy/``) collected on the training task exactly as a controller
    expert is; reused while the policy's parameters and the settings are the same."""
    from uavjax import experts
    from uavjax.envs.tasks import task_of
    from uavjax.policy import PolicyError, load_policy

    try:
        policy = load_policy(policy_path)
    except PolicyError as e:
        raise UsageError(f"--expert {policy_path}: {e}") from None
    task = task_of(config.env)
    if policy.config.task != task.name:
        raise UsageError(f"--expert {policy_path}: a policy of the {policy.config.task} task cannot "
                         f"collect data on the {task.name} task")
    noise = task.expert_noise if noise is None else noise
    path = out / "expert_policy.npz"
    wanted = {"source": f"policy {policy.config.algorithm}", "policy_sha256": policy.params_sha256,
              "seed": seed, "num_episodes": episodes, "execution_noise_std": noise,
              "env": task.without_action_noise(config.env).to_dict()}
    dataset, _ = experts.load_or_build(path, wanted, lambda: experts.build(
        config.env, [experts.from_policy(policy, f"{policy.config.algorithm} policy")], episodes,
        execution_noise_std=noise, seed=seed,
        description=f"the trained {policy.config.algorithm} policy {policy_path}"))
    return dataset, path


def prepare(options: Options):
    """``(config, seeds, expert, grid, process)`` of the flags, checked before anything is compiled:
    the config, the grid (every point's config), the counts, this process's share of a run over
    several, ``--out`` (writable, not holding another run) and the expert data (collected here)."""
    from uavjax.grid import Grid
    from uavjax.runner import check_output_dir, check_run_dir

    config = build_config(options)
    grid = Grid.parse(options.grid) if options.grid else None
    if grid is not None:
        grid.configs(config)  # a bad point fails here, naming its field
    for name in ("seeds", "expert_episodes", "keep_checkpoints", "checkpoint_every"):
        if name == "checkpoint_every" and options.checkpoint_every is None:
            continue
        if not is_integer(getattr(options, name), 1):
            raise UsageError(f"--{name.replace('_', '-')} = {getattr(options, name)} is invalid: "
                             "allowed an integer >= 1")
    if not is_integer(options.first_seed, 0):
        raise UsageError(f"--first-seed = {options.first_seed} is invalid: allowed an integer >= 0")
    check_devices(options.devices)
    if not options.checkpoint_seconds >= 0:
        raise UsageError(f"--checkpoint-seconds = {options.checkpoint_seconds} is invalid: allowed a "
                         "number >= 0")
    if options.expert_noise is not None and not options.expert_noise >= 0:
        raise UsageError(f"--expert-noise = {options.expert_noise} is invalid: allowed a number >= 0")
    process = _process_share(options)
    check_output_dir(options.out)
    seeds = list(range(options.first_seed, options.first_seed + options.seeds))
    if not options.overwrite:  # before the expert data are collected into --out
        check_run_dir(options.out, config, seeds, grid=grid, process=process)
    expert = None
    if config.uses_bc:
        from uavjax import experts

        controllers = experts.experts_for(config.env)
        spec = options.expert or next(iter(controllers))
        sizes = (config, options.out, options.expert_episodes, options.expert_noise, options.expert_seed)
        if spec in controllers:
            expert, path = make_controller_expert(spec, *sizes)
            print(f"expert: {expert.num_episodes} episodes of {spec} in {path}", file=sys.stderr)
        elif Path(spec).is_dir():
            expert, path = make_policy_expert(Path(spec), *sizes)
            print(f"expert: {expert.num_episodes} episodes of the policy {spec} in {path}", file=sys.stderr)
        elif Path(spec).is_file():
            expert = experts.load(spec)
        else:
            raise UsageError(f"--expert {spec!r}: not a controller, directory or file (allowed: "
                             f"{', '.join(controllers)}, a policy directory "
                             "DIR/<algorithm>/seed_<i>, or a dataset saved by uavjax.experts.save)")
    elif options.expert is not None:
        print(f"note: --expert is ignored: {config.algorithm} does not clone an expert", file=sys.stderr)
    return config, seeds, expert, grid, process


def train(options: Options) -> int:
    from uavjax.grid_report import run_grid
    from uavjax.runner import run_training

    started = time.time()
    if options.coordinator is not None:
        _join_cluster(options)
    try:
        config, seeds, expert, grid, process = prepare(options)
    except OSError as e:  # an unusable --out (or a full disk) before anything ran: a bad argument
        raise UsageError(str(e)) from e
    from uavjax import presets
    from uavjax.runner import CONFIG_FILE

    print(f"# {options.out / config.algorithm / CONFIG_FILE}\n{presets.to_toml(config)}", file=sys.stderr)
    kwargs = dict(expert=expert, resume=options.resume, progress=options.progress, process=process,
                  keep_checkpoints=options.keep_checkpoints, checkpoint_every=options.checkpoint_every,
                  checkpoint_interval=(options.checkpoint_seconds if options.checkpoint_every is None
                                       else None), overwrite=options.overwrite,
                  tensorboard=options.tensorboard)
    if grid is None:
        result = run_training(config, seeds, options.out, **kwargs)
    else:
        ranked = run_grid(config, grid, seeds, options.out, **kwargs)
        result = ranked.training
    for (run_id, _, seed), m, seed_dir in zip(result.runs(), result.metrics, result.seed_dirs):
        mae = m["evaluation"]["position"]["mae"]["overall"]
        start = m["training"].get("bc_start_eval")
        since = f", from {start['position_mae']:.4f} after cloning" if start else ""
        who = f"seed {seed}" if run_id is None else f"{run_id} seed {seed}"
        print(f"{who}: position MAE {mae:.4f} (overall, training task{since})  {seed_dir}")
    if options.task == "quadrotor_recovery":
        print_recovery_scores(config, result)
    if grid is not None and ranked.ranking:
        best = ranked.ranking[0]
        print(f"best of {len(grid)} grid points: {best['run_id']} (mean position MAE "
              f"{best['position_mae_mean']:.4f}, worst seed {best['position_mae_worst']:.4f}); "
              f"ranking in {ranked.files[0]}")
    print(f"compile {result.compile_seconds:.1f} s, run {result.run_seconds:.1f} s, "
          f"checkpoints {result.checkpoint_seconds:.1f} s")
    every = None
    if options.coordinator is not None:  # every process takes part in the collective
        from uavjax.processes import gather_outputs

        every = gather_outputs(result.metrics)
    elif process is not None and process.index == 0 and options.wait_for_all:
        from uavjax.processes import wait_for_outputs

        print(f"waiting for the other {process.count - 1} process(es) to write their seeds in "
              f"{result.run_dir} ...", file=sys.stderr)
        every = wait_for_outputs(result.run_dir, seeds, since=started)
    if every is not None and process.index == 0:
        print(f"all {process.count} processes: " + ", ".join(
            f"seed {m['seed']} {m['evaluation']['position']['mae']['overall']:.4f}" for m in every))
    return 0


def print_recovery_scores(config: TrainConfig, result) -> None:
    """Each seed's success on 1000 fixed recovery starts (``uavjax.quadrotor_recovery``, seed 0)."""
    from uavjax.envs.quadrotor import QuadrotorEnv
    from uavjax.policy import load_policy
    from uavjax.quadrotor_recovery import recovery_score

    env = QuadrotorEnv(config.env)
    for (run_id, _, seed), seed_dir in zip(result.runs(), result.seed_dirs):
        score = recovery_score(env, *load_policy(seed_dir).functional())
        who = f"seed {seed}" if run_id is None else f"{run_id} seed {seed}"
        print(f"{who}: recovery success {score['success_rate']:.3f} on {score['episodes']} starts, "
              f"{score['crashes']} crashes, median time to success "
              f"{score['time_to_success']['median']:.2f} s, median final distance "
              f"{score['final_distance_median']:.3f} m")


def _join_cluster(options: Options) -> None:
    """``--coordinator``: join the run's jax.distributed cluster before jax starts its backends."""
    from uavjax.processes import join_cluster

    process = _process_share(options)
    if process is None:
        raise UsageError("--coordinator needs --num-processes > 1 (the processes of one cluster)")
    try:
        join_cluster(options.coordinator, process)
    except ValueError as e:
        raise UsageError(str(e).replace("coordinator =", "--coordinator =")) from e


def _process_share(options: Options):
    """``--num-processes``/``--process-id`` as a :class:`~uavjax.processes.ProcessShare` (``None``
    for one process), checked against ``--seeds`` and ``--grid``."""
    from uavjax.processes import ProcessShare

    if options.num_processes == 1 and options.process_id == 0:
        return None
    try:
        process = ProcessShare(options.process_id, options.num_processes)
    except ValueError as e:
        raise UsageError(str(e).replace("ProcessShare.count", "--num-processes")
                         .replace("ProcessShare.index", "--process-id").replace("count =", "--num-processes =")) from e
    if options.grid:
        raise UsageError("--grid with --num-processes > 1 is not supported (each process would rank "
                         "only its own seeds): run a grid in one process")
    if options.seeds < options.num_processes:
        raise UsageError(f"--seeds = {options.seeds} cannot be shared by --num-processes = "
                         f"{options.num_processes}: every process needs at least one seed")
    return process


def main(argv: list[str] | None = None) -> int:
    return run_main(Options, argv, train, prog="python -m experiments.train", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
