"""One general tracker: a TD3-LSTM-BC policy trained on a distribution of references and starts, tested
on references it never saw. ``python -m experiments.studies.general_tracker [--out runs/general_tracker]``

1. Expert data: the observation-only PD controller (:func:`uavjax.control.pd_controller`, it needs
   nothing but the observation, so it tracks any reference) rolled out on the training distribution
   (:data:`TRAIN_ENV`: family and parameters drawn per episode by
   :mod:`uavjax.envs.reference_distribution`, held-out intervals left out), half of the episodes from
   rest, half from random starts (±1 m, ±0.5 m/s), executed with Gaussian noise (``--expert-noise``)
   and labelled with the controller's clean actions (DAgger-style). Saved as ``OUT/expert/expert.npz``.
2. Training: :func:`uavjax.runner.run_training` of ``td3_lstm_bc`` on :data:`TRAIN_ENV` (behaviour
   cloning, then the TD3+BC-regularised online phase), ``OUT/td3_lstm_bc/seed_<i>/``.
3. Evaluation (:func:`uavjax.suite.evaluate_matrix`, no disturbance, from rest, dt 0.1, 200
   steps): every family's ``test``, ``validation`` and ``default`` reference
   (:data:`uavjax.envs.reference_distribution.EVALUATION_REFERENCES`), the policy (mean ± std over
   seeds) beside the observation-only PD, the oracle PD and the optimal-control limit. The
   ``validation`` references are the ones the training settings were tuned on; the ``test`` ones were
   fixed afterwards and never tuned on (``--references`` evaluates some of them only, e.g.
   ``spiral/test spiral/default``). Acceptance: overall position MAE within ``--tolerance`` (1.5) ×
   the observation-only PD on every ``test`` reference evaluated (all outside the training support).
   Written to ``OUT/general_tracker.md`` and ``OUT/general_tracker.json`` (which holds the arguments,
   ``args``, and renders back to the ``.md`` with :func:`render`) and printed.

Resumable: the expert file is reused when its settings match, and the training resumes from the
runner's checkpoints (``--no-resume`` starts over; ``--overwrite`` replaces a training of other
settings); a finished training is only re-evaluated. ``--evaluate-only`` skips the expert and the
training altogether and evaluates the policies saved in ``OUT/td3_lstm_bc/seed_<i>/policy`` (they must
exist, one per seed, trained with the configuration the arguments describe).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import tyro

from experiments.studies import StudyOptions, args_dict, command_line
from uavjax.envs.uav_env import EnvConfig
from uavjax.errors import UsageError
from uavjax.io import atomic_write, read_json, write_json

NAME = "general_tracker"
TRAIN_ENV = EnvConfig(trajectory="mixture", reference_distribution="train", initial_state="random_offset")
"""The training task: the mixture family drawn per episode, random starts (±1 m, ±0.5 m/s)."""


@dataclasses.dataclass(frozen=True)
class Args:
    """The general tracker's arguments (the defaults are the measured study)."""

    seeds: int = 2
    """seeds, trained side by side"""
    episodes: int = 128
    """online training episodes per seed"""
    bc_steps: int = 60000
    """behaviour-cloning updates"""
    bc_batch_size: int = 256
    """behaviour-cloning batch"""
    bc_lr: float = 3e-4
    """behaviour-cloning learning rate"""
    lstm_size: int = 64
    """LSTM state size of the actor"""
    actor_hidden: tuple[int, ...] = (128, 128)
    """the actor head's layer sizes"""
    expert_episodes: int = 512
    """PD-expert episodes on the training distribution (half from rest, half from random starts)"""
    expert_noise: float = 0.5
    """std of the Gaussian execution noise of the expert episodes (m/s²); labels stay clean"""
    expert_seed: int = 0
    """key of the expert collection"""
    tolerance: float = 1.5
    """acceptance: the policy's overall position MAE at most this many times the observation-only
    PD's on every test reference"""
    references: Optional[tuple[str, ...]] = None
    """evaluation references (default: every family's test, then validation, then default reference),
    e.g. spiral/test helix/default"""


def train_config(args: Args):
    """The study's :class:`~uavjax.config.TrainConfig`."""
    from uavjax import presets

    # The published learner (TD3+BC online phase, window 8): what this study was measured with;
    # the preset's Q-filtered phase has not been measured on the distribution.
    return presets.load("td3_lstm_bc", env=TRAIN_ENV, overlays=("published",), episodes=args.episodes,
                       bc_steps=args.bc_steps, bc_batch_size=args.bc_batch_size, bc_lr=args.bc_lr,
                       lstm_size=args.lstm_size, actor_hidden=tuple(args.actor_hidden),
                       chunk_rounds=max(1, min(4, args.episodes // 32)))


def reference_names(args: Args) -> list[str]:
    """The evaluated references (:class:`UsageError` for an unknown one)."""
    from uavjax import suite

    names = [n for n, _, _ in suite.references()]
    if args.references is None:
        return [n for kind in ("test", "validation", "default") for n in names if n.endswith("/" + kind)]
    unknown = [n for n in args.references if n not in names]
    if unknown:
        raise UsageError(f"--references: unknown {unknown}; known: {names}")
    return list(args.references)


def describe(args: Args) -> str:
    return (f"study general_tracker: TD3-LSTM-BC on the reference distribution, {args.seeds} seed(s) x "
            f"{args.episodes} episodes after {args.bc_steps} BC updates on {args.expert_episodes} "
            "PD-expert episodes")


def collect_expert(out: Path, episodes: int, noise: float, seed: int, log=print):
    """The PD expert dataset on :data:`TRAIN_ENV` (:func:`uavjax.experts.build`; reused from
    ``out/expert/expert.npz`` if it was collected with the same settings)."""
    from uavjax import experts

    path = out / "expert" / "expert.npz"
    wanted = {"source": "pd_controller(mode='observation')", "reference_distribution": "train",
              "episodes": episodes, "execution_noise_std": noise, "seed": seed,
              "env": TRAIN_ENV.to_dict()}
    t = time.perf_counter()
    dataset, reused = experts.load_or_build(path, wanted, lambda: experts.build(
        TRAIN_ENV, [experts.pd_expert(TRAIN_ENV)], episodes, execution_noise_std=noise, seed=seed,
        description="the observation-only PD controller on the training distribution"))
    log(f"[general] expert: reusing {path}" if reused else
        f"[general] expert: {episodes} episodes in {time.perf_counter() - t:.1f} s -> {path}")
    return dataset


def _training_time(out: Path, result) -> dict:
    """Compile and run seconds of the training, kept in ``OUT/training_time.json`` (a later call that
    only re-evaluates a finished run keeps the original figures; a resumed one adds its own)."""
    path = out / "training_time.json"
    old = read_json(path)
    if result.run_seconds == 0 and result.compile_seconds == 0 and old is not None:
        return old
    timing = {"compile": result.compile_seconds, "run": result.run_seconds}
    if old is not None and result.resumed_from is not None:
        timing = {k: timing[k] + old.get(k, 0.0) for k in timing}
    write_json(path, timing, indent=None)
    return timing


ACCEPTANCE_SET = "test"
"""The evaluation set the acceptance is judged on (never used to choose a training setting)."""


def acceptance(result: dict, row: str = "td3_lstm_bc", tolerance: float = 1.5) -> list[dict]:
    """Per reference of a matrix result: the policy's and the PD rows' overall position MAE, the ratio
    to the observation-only PD, its evaluation set (``default``, ``validation``, ``test``: the part of
    the name after ``/``), whether it is held out (outside the training support) and passes."""
    from uavjax.envs.reference_distribution import in_training_support

    lines = []
    for ref in result["references"]:
        name = ref["name"]
        get = lambda r: result["cells"][r][name]["none"]["position_mae"]  # noqa: E731
        policy, pd = get(row), get("pd_observation")["mean"]
        ratio = policy["mean"] / pd
        lines.append({"reference": name, "family": ref["family"], "params": ref["params"],
                      "set": name.rsplit("/", 1)[-1],
                      "held_out": not in_training_support(ref["family"], ref["params"]),
                      "policy_mean": policy["mean"], "policy_std": policy["std"],
                      "policy_per_seed": policy["per_seed"], "pd_observation": pd,
                      "pd_oracle": get("pd_oracle")["mean"] if "pd_oracle" in result["cells"] else None,
                      "limit": get("limit")["mean"] if "limit" in result["cells"] else None,
                      "ratio": ratio, "passes": ratio <= tolerance})
    return lines


def table(lines: list[dict], tolerance: float = 1.5, seeds: int = 1) -> str:
    """The Markdown table of :func:`acceptance`."""
    out = [f"| reference | held out | general tracker (TD3-LSTM-BC{', mean ± std over ' + str(seeds) + ' seeds' if seeds > 1 else ''}) "
           f"| PD (obs.) | ratio | ≤ {tolerance:g}× | PD (oracle) | limit |",
           "|---|:---:|---:|---:|---:|:---:|---:|---:|"]
    for line in lines:
        pol = (f"{line['policy_mean']:.5f} ± {line['policy_std']:.5f}" if seeds > 1
               else f"{line['policy_mean']:.5f}")
        opt = lambda v: "—" if v is None else f"{v:.5f}"  # noqa: E731
        out.append(f"| {line['reference']} | {'yes' if line['held_out'] else 'no'} | {pol} | "
                   f"{line['pd_observation']:.5f} | {line['ratio']:.2f} | "
                   f"{'yes' if line['passes'] else '**no**'} | {opt(line['pd_oracle'])} | "
                   f"{opt(line['limit'])} |")
    return "\n".join(out) + "\n"


def _saved_policies_problem(dirs: list[Path], config, seeds: int) -> str | None:
    """Why the saved policies ``dirs`` are not ``seeds`` policies trained with ``config`` (``None``:
    they are)."""
    from uavjax.config import TrainConfig

    found = [d.parent.name for d in dirs]
    wanted = [f"seed_{i}" for i in range(seeds)]
    if found != wanted:
        return f"expected saved policies {wanted}, found {found}"
    for d in dirs:
        saved = TrainConfig.from_dict(json.loads((d / "policy.json").read_text())["train_config"])
        if saved != config:
            diff = {k: (v, getattr(config, k)) for k, v in dataclasses.asdict(saved).items()
                    if v != dataclasses.asdict(config)[k]}
            return f"{d} was trained with another configuration (saved, asked): {diff}"
    return None


def run(args: Args, out: Path, *, resume: bool = True, overwrite: bool = False, evaluate_only: bool = False,
        log=print) -> dict:
    """Expert, training and evaluation into ``out`` (see the module docstring); returns the data of
    ``out/general_tracker.json``. ``evaluate_only``: evaluate the saved policies, no expert and no
    training (a :class:`UsageError` if they are not the ones these arguments describe)."""
    from uavjax import suite

    out = Path(out)
    names = reference_names(args)
    config = train_config(args)
    if evaluate_only:
        policies = suite.discover_policies(out, ["td3_lstm_bc"])
        problem = _saved_policies_problem(policies.get("td3_lstm_bc", []), config, args.seeds)
        timing = read_json(out / "training_time.json")
        if problem is None and timing is None:
            problem = f"{out / 'training_time.json'} is missing"
        if problem is not None:
            raise UsageError(f"--evaluate-only: {problem}")
        seeds = list(range(args.seeds))
        this_call = "not retrained: evaluation only"
    else:
        from uavjax.runner import run_training

        expert = collect_expert(out, args.expert_episodes, args.expert_noise, args.expert_seed, log)
        t = time.perf_counter()
        result = run_training(config, args.seeds, out, expert=expert, resume=resume, overwrite=overwrite,
                              checkpoint_every=None, checkpoint_interval=30.0)
        if not result.complete:
            raise RuntimeError("the general tracker's training did not complete")
        timing = _training_time(out, result)
        seeds = list(result.seeds)
        this_call = f"this call {time.perf_counter() - t:.0f} s"
        policies = suite.discover_policies(out, ["td3_lstm_bc"])
    res = suite.evaluate_matrix(policies, TRAIN_ENV, reference_names=names, disturbance_names=["none"],
                                log=log)
    lines = acceptance(res, tolerance=args.tolerance)
    judged = [line for line in lines if line["set"] == ACCEPTANCE_SET]
    ok = bool(judged) and all(line["passes"] and line["held_out"] for line in judged)
    data = json.loads(json.dumps(
        {"config": config.to_dict(), "args": args_dict(args), "seeds": seeds, "timing_seconds": timing,
         "this_call": this_call, "acceptance_set": ACCEPTANCE_SET, "lines": lines, "accepted": ok,
         "matrix": res}, default=str))
    atomic_write(out / "general_tracker.md", render(data))
    write_json(out / "general_tracker.json", data)
    return data


def summary(data: dict) -> str:
    """The settings paragraph of :func:`render` (what was trained, how long it took, how it is scored)."""
    args, timing = data["args"], data["timing_seconds"]
    return (f"General tracker: TD3-LSTM-BC (LSTM {args['lstm_size']}, head {tuple(args['actor_hidden'])}), "
            f"{args['seeds']} seed(s), {args['bc_steps']} BC updates (batch "
            f"{args['bc_batch_size']}, lr {args['bc_lr']:g}) on {args['expert_episodes']} PD-expert episodes "
            f"of the training distribution, then {args['episodes']} online episodes per seed. Training: "
            f"compile {timing['compile']:.0f} s, run {timing['run']:.0f} s ({data['this_call']}). Evaluation "
            "from rest, dt 0.1, 200 steps, no disturbance; overall position MAE (m, 5 decimals: the "
            "random_smooth figures are below a millimetre). The training settings were tuned on the "
            "validation references; the test references were never tuned on.")


def results(data: dict) -> str:
    """The table and the acceptance line of :func:`render`."""
    lines, tolerance = data["lines"], data["args"]["tolerance"]
    seeds = len(lines[0]["policy_per_seed"]) if lines else 1
    judged = [line for line in lines if line["set"] == data["acceptance_set"]]
    return (table(lines, tolerance, seeds)
            + f"\nAcceptance (≤ {tolerance:g}× the observation-only PD on every {data['acceptance_set']} "
            "reference): "
            + ("met" if data["accepted"] else "NOT met: " + ", ".join(
                f"{line['reference']} {line['ratio']:.2f}×" for line in judged if not line["passes"]))
            + "\n")


def render(data: dict) -> str:
    """``general_tracker.md`` from the ``general_tracker.json`` dict (as written or loaded)."""
    return summary(data) + "\n\n" + results(data)


def section(data: dict) -> str:
    """The report section of the general-tracker study, from its ``general_tracker.json``."""
    return "\n".join([
        "## Extra study: a general tracker",
        "",
        "One TD3-LSTM-BC policy trained on a distribution of references and random starts (the "
        "`mixture` family, held-out parameter intervals left out) instead of the paper's single "
        "spiral, then scored on references it never saw: each family's `test` reference (fixed "
        "before any evaluation, never tuned on; the acceptance is judged there), its `validation` "
        "one (the training settings were tuned on these) and its default. The ratio is the policy's "
        "overall position MAE over the observation-only PD controller's (its expert), accepted at ≤ "
        f"{data['args']['tolerance']:g}×; the oracle PD and the optimal-control limit are beside it. "
        "Rendered from `general_tracker/general_tracker.json` (the study's arguments are under "
        "`args` there). "
        + summary(data),
        "",
        results(data),
    ])


@dataclasses.dataclass(kw_only=True)
class Options(StudyOptions):
    """Train one general tracker and score it on held-out references."""

    out: Path = Path("runs/general_tracker")
    """output directory (expert data, training, results)"""
    evaluate_only: bool = False
    """no expert collection and no training: evaluate the saved policies of OUT/td3_lstm_bc/seed_<i>/policy
    (checked against this configuration)"""
    args: Annotated[Args, tyro.conf.arg(name="")] = dataclasses.field(default_factory=Args)


def main(argv: list[str] | None = None) -> int:
    return command_line(Options, argv, prog="python -m experiments.studies.general_tracker",
                        description=__doc__, run=run, render=render, passed=("evaluate_only",))


if __name__ == "__main__":
    sys.exit(main())
