"""Reproduce the paper's four experiments (docs/task.md §5): ``python -m experiments.sweep [--preset quick]``.

The pipeline of the paper's Section 4.3, one stage after the other, each printed as it starts:

1. train DDPG, TD3 and TD3-LSTM (:func:`uavjax.runner.run_training`, all seeds in one program,
   with a progress bar per training);
2. build the expert dataset (``DIR/expert/expert.npz``, with its metadata): ``--expert trained`` rolls
   out the best trained policy of TD3 and TD3-LSTM (by its training-task position MAE; the best seed
   of each, mixed, with ``--expert-policies best``, all seeds with ``all``), ``--expert pd`` the observation-only PD controller
   (``pd_linear``, ``pd_weak``: the weaker PDs of :data:`uavjax.experts.CONTROLLER_EXPERTS`),
   ``--expert PATH`` loads a dataset saved by :func:`uavjax.experts.save`. Collection is DAgger-style
   (executed actions carry Gaussian noise of std ``--expert-noise``, labels are the expert's clean
   actions) from rest starts and random starts, half each;
3. pre-train (behaviour cloning) and train TD3-BC and TD3-LSTM-BC from it;
4. evaluate every policy and the reference rows on Experiments 2–4
   (:func:`uavjax.suite.evaluate_condition`: ``DIR/eval/<condition>/``);
5. write ``DIR/metrics.json`` and the figures ``DIR/figures/fig01…fig11*.png``;
6. ``--studies general_tracker ablation`` (default: none for ``quick`` and ``smoke``, both for
   ``protocol``; ``--studies`` alone: none): run each named study of :mod:`experiments.studies` after
   the paper's experiments into ``DIR/<study>/`` — ``general_tracker`` (one TD3-LSTM-BC on a
   distribution of references, scored on held-out ones) and ``ablation`` (BC only and the online
   phases, TD3+BC / plain TD3 / the Q-filter, against the expert). The ``smoke`` preset runs them at tiny sizes
   (``Preset.study_sizes``), the others at the studies' own defaults;
7. render ``DIR/report.md`` once: Tables 2–7 beside the paper's figures, then one section per study,
   all from ``metrics.json`` and the studies' JSON (``DIR/<study>/<study>.json``).

Presets (``--preset``): ``quick`` (the default; every algorithm on 4 seeds in under 10 minutes on a
2-core CPU, compilation included; PD expert), ``protocol`` (the paper's protocol: 1000 episodes × 4 seeds
per algorithm, dt 0.1, 200 steps; trained-policy expert; hours) and ``smoke`` (a tiny end-to-end run for
the tests). Every flag overrides the preset: ``--algorithms td3 td3_lstm_bc --seeds 2 --episodes 300
--out runs/x --expert pd|trained|PATH``, any TrainConfig field as ``--FIELD`` (as in ``experiments.train``) and any field of
the training task as ``--env.FIELD``. ``--algorithms`` takes any name of :mod:`uavjax.algorithms`,
the paper's five and registered variants.

Resumable: every stage leaves a marker (``DIR/<algorithm>/sweep_done.json``, the expert file's
metadata, ``DIR/eval/<condition>/metrics.json``, ``DIR/metrics.json``, ``DIR/<study>/sweep_study.json``
with the study's full arguments) holding a digest of its inputs; running the same command again skips
what is done, and an interrupted training continues from the runner's latest checkpoint (the general
tracker's too). A different configuration in the same ``--out`` is refused, a study's included
(use another ``--out``, or ``--no-resume`` to redo everything there); adding a study to a finished
run only runs that study.

Exit status: 0 done, 1 a training failed, 2 bad arguments.
"""
from __future__ import annotations

from experiments.cli import FAST_COMPILE, default_xla_flags, host_devices_flag

if __name__ == "__main__":  # before jax starts its backend; XLA_FLAGS of your own win
    default_xla_flags(FAST_COMPILE, host_devices_flag())

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from experiments import studies as studies_registry
from experiments.cli import check_devices, run_main
from experiments.flags import EnvFlags, TrainFlags
from experiments.sweep_plan import PRESETS, Plan, Preset, check_out_dir, make_plan  # noqa: F401
from experiments.sweep_stages import run_sweep

STUDIES: tuple[str, ...] = tuple(studies_registry.REGISTRY)
StudyName = Literal[STUDIES]  # type: ignore[valid-type]


@dataclasses.dataclass(kw_only=True)
class Options:
    """Reproduce the paper's Tables 2–7 and Figures 1–11 (train, build the expert, evaluate, report)."""

    preset: Literal["quick", "protocol", "smoke"] = "quick"
    """quick: 5 algorithms x 4 seeds in < 10 min on 2 cores, PD expert; protocol: the paper's
    protocol, 1000 episodes x 4 seeds, trained-policy expert (hours); smoke: tiny, for tests"""
    out: Optional[Path] = None
    """run directory (default runs/<preset>)"""
    algorithms: Optional[tuple[str, ...]] = None
    """algorithms to train and report: names of uavjax.algorithms (default: the paper's five)"""
    seeds: Optional[int] = None
    """seeds per algorithm (0 … n-1)"""
    episodes: Optional[int] = None
    """training episodes per seed for every algorithm (rounded up to a multiple of num_envs);
    default: the preset's per-algorithm numbers"""
    expert: Optional[str] = None
    """BC expert: 'pd' (observation-only PD controller), 'pd_linear', 'pd_weak' (weaker PDs that
    leave room), 'trained' (the trained TD3 and TD3-LSTM policies; trains them if needed) or the
    path of a saved dataset (default: the preset's: quick/smoke pd, protocol trained)"""
    expert_policies: Literal["best_one", "best", "all"] = "best_one"
    """--expert trained: the one best policy of TD3 and TD3-LSTM (by training-task position MAE), the
    best seed of each (their actions mixed in one dataset) or all their seeds"""
    expert_episodes: Optional[int] = None
    """expert episodes collected (half from rest, half from random starts)"""
    expert_noise: Optional[float] = None
    """std of the Gaussian execution noise of the expert rollouts (m/s²); labels stay clean"""
    expert_seed: int = 0
    """key of the expert collection"""
    noise_seeds: Optional[int] = None
    """Experiment 3: noise episodes averaged per policy (keys 0 … n-1)"""
    disturbance: float = 0.5
    """Experiment 3: action noise σ"""
    studies: Optional[tuple[StudyName, ...]] = None
    """extra studies run after the paper's experiments, each into DIR/<study>/ and as its own section
    of report.md (experiments.studies); '--studies' alone runs none (default: the preset's:
    quick/smoke none, protocol both; smoke runs them at tiny sizes, the others at the studies' own)"""
    generalisation_dt: float = 0.05
    """Experiment 4: step length, s"""
    resume: bool = True
    """skip finished stages and continue interrupted trainings (--no-resume redoes all)"""
    progress: bool = True
    """progress bars"""
    tensorboard: bool = True
    """the trainings write TensorBoard event files to DIR/<algorithm>/tb/[<run id>/]seed_<i>/ (watch
    with tensorboard --logdir DIR); --no-tensorboard writes none (the CSV logs stay)"""
    devices: Optional[int] = None
    """XLA CPU devices each training's seeds are split over (default: one per core)"""
    figures: bool = True
    """write the PNG figures"""
    grid: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """a hyperparameter grid axis FIELD=V1,V2,... (repeatable; a Hyperparams field): every algorithm
    trains all combinations x the seeds in one program (DIR/<algorithm>/<run id>/, with
    grid_ranking.md); the best point by mean training-task position MAE is copied to
    DIR/<algorithm>/seed_<i>/ and is what the experiments and the report use"""
    overlay: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """an overlay of every algorithm's preset (uavjax/presets/paper/overlays/<name>.toml, e.g.
    'published'), applied before the sweep preset's and the TrainConfig flags (repeatable)"""
    train: Annotated[TrainFlags, tyro.conf.arg(name="")] = dataclasses.field(default_factory=TrainFlags)
    """TrainConfig fields for every algorithm"""
    env: EnvFlags = dataclasses.field(default_factory=EnvFlags)
    """fields of the training task (EnvConfig)"""


def sweep(options: Options, argv: list[str]) -> int:
    from uavjax.checkpoint import ConfigMismatchError

    check_devices(options.devices)
    plan = make_plan(options, argv)
    check_out_dir(plan.out)
    try:
        run_sweep(plan, resume=options.resume, progress=options.progress, figures=options.figures,
                  tensorboard=options.tensorboard)
    except ConfigMismatchError as e:
        raise type(e)(f"{e} (use another --out, or --no-resume)", e.fields) from e
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    return run_main(Options, argv, lambda options: sweep(options, argv), prog="python -m experiments.sweep",
                    description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
