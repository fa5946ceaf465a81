"""The stages of a sweep, run in the order of the paper's Section 4.3 (see :mod:`experiments.sweep`):
train the agents from scratch, build the expert, train the BC agents, evaluate Experiments 2–4,
write ``metrics.json`` and the figures, run the extra studies, render ``report.md`` once. Every
stage leaves a marker holding a digest of its inputs and is skipped when it is there."""
from __future__ import annotations

import dataclasses
import json
import time

CHECKPOINT_SECONDS = 30.0
"""A checkpoint after this many seconds of training (and the last): with a chunk of one round, one
per chunk would cost more than the training's evaluations."""
from pathlib import Path

from experiments import studies as studies_registry
from experiments.sweep_plan import (EXPERT_SOURCES, FORMAT_VERSION, Plan, check_config, jsonable,
                                    normal_train_config, same_inputs)
from uavjax import algorithms, report
from uavjax.errors import UsageError
from uavjax.io import atomic_write, file_digest, json_digest, read_json, write_json
from uavjax.report import fmt
from uavjax.suite import evaluate_condition, load_episodes


class Stages:
    """Numbered stage lines on stdout."""

    def __init__(self, total: int):
        self.total, self.n, self.t0 = total, 0, time.perf_counter()

    def start(self, text: str) -> None:
        self.n += 1
        print(f"[sweep {self.n}/{self.total} +{time.perf_counter() - self.t0:5.0f}s] {text}", flush=True)

    @staticmethod
    def info(text: str) -> None:
        print(f"    {text}", flush=True)


# -- stages ---------------------------------------------------------------------------------------
def _train_marker(plan: Plan, alg: str) -> Path:
    return plan.out / alg / "sweep_done.json"


def train_stage(plan: Plan, alg: str, expert, expert_sha: str | None, resume: bool, progress: bool,
                stages: Stages, tensorboard: bool = True) -> dict:
    from uavjax.runner import run_training

    config = plan.configs[alg]
    inputs = jsonable({"config": config.to_dict(), "seeds": list(plan.seeds), "expert_sha256": expert_sha,
                        **({"grid": plan.grid.to_json()} if plan.grid is not None else {})})
    digest = json_digest(inputs)
    marker_path = _train_marker(plan, alg)
    marker = read_json(marker_path) if resume else None
    what = (f"train {algorithms.label(alg)}: {len(plan.seeds)} seed(s) x {config.episodes} episodes "
            f"({config.rounds} rounds of {config.num_envs} envs"
            + (f", after {config.bc_steps} behaviour-cloning steps" if config.uses_bc else "") + ")")
    same = marker is not None and same_inputs(
        marker.get("inputs"), inputs, lambda d: {**d, "config": normal_train_config(d["config"])})
    if same and all(
            (plan.out / alg / f"seed_{s}" / "policy" / "policy.json").exists() for s in plan.seeds):
        stages.start(what + " — done already, skipped")
        return marker
    if plan.grid is not None:
        what += f", every point of a {len(plan.grid)}-point grid"
    stages.start(what)
    stages.info(f"config: {plan.out / alg / 'config.toml'}")
    t = time.perf_counter()
    kwargs = dict(expert=expert, resume=resume, progress=progress, overwrite=not resume, name=alg,
                  checkpoint_every=None, checkpoint_interval=CHECKPOINT_SECONDS, tensorboard=tensorboard)
    grid_info = None
    if plan.grid is None:
        result = run_training(config, list(plan.seeds), plan.out, **kwargs)
    else:
        from uavjax.grid_report import run_grid

        ranked = run_grid(config, plan.grid, list(plan.seeds), plan.out, **kwargs)
        result = ranked.training
    if not result.complete:
        raise RuntimeError(f"{alg}: training stopped after chunk {result.chunks_done}")
    import numpy as np

    if plan.grid is not None:
        result, grid_info = _adopt_best_point(plan, alg, ranked)
    maes = [m["evaluation"]["position"]["mae"]["overall"] for m in result.metrics]
    final_returns = [m["training"]["final_return_mean"] for m in result.metrics]
    marker = {"digest": digest, "inputs": inputs, "algorithm": alg, "episodes": config.episodes,
              "seeds": list(plan.seeds),
              "train_task_position_mae": maes, "final_return_mean": final_returns,
              "compile_seconds": result.compile_seconds, "run_seconds": result.run_seconds,
              "checkpoint_seconds": result.checkpoint_seconds, "wall_seconds": time.perf_counter() - t,
              "resumed_from_chunk": result.resumed_from, "expert_sha256": expert_sha,
              **({"grid": grid_info} if grid_info is not None else {})}
    write_json(marker_path, marker)
    stages.info(f"{algorithms.label(alg)}: training-task position MAE per seed "
                + ", ".join(fmt(v) for v in maes) + f" (mean {fmt(float(np.mean(maes)))}); "
                f"wall {marker['wall_seconds']:.0f} s")
    return marker


def _adopt_best_point(plan: Plan, alg: str, ranked):
    """Copy the best grid point's seed directories to ``DIR/<alg>/seed_<i>/`` (where every later
    stage looks for the algorithm's policies); returns a result-like view of that point's metrics and
    the grid summary for the marker."""
    import shutil

    best = ranked.ranking[0]
    result = ranked.training
    for seed in plan.seeds:
        src = result.run_dir / best["run_id"] / f"seed_{seed}"
        dst = result.run_dir / f"seed_{seed}"
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst)
    metrics = [m for (run_id, _, _), m in zip(result.runs(), result.metrics) if run_id == best["run_id"]]
    info = {"points": len(plan.grid), "best_run_id": best["run_id"], "best_point": best["values"],
            "ranking": [str(p) for p in ranked.files[:2]],
            "ranked_mean_position_mae": {r["run_id"]: r["position_mae_mean"] for r in ranked.ranking}}
    Stages.info(f"{algorithms.label(alg)}: best of {len(plan.grid)} grid points {best['run_id']} "
                f"(mean position MAE {fmt(best['position_mae_mean'])}), copied to {result.run_dir}/seed_<i>")
    return dataclasses.replace(result, metrics=metrics), info


def expert_policies(plan: Plan, markers: dict[str, dict], which: str) -> list[tuple[str, int]]:
    """The ``(algorithm, seed)`` policies collected for ``--expert trained``: ``best_one``, the single
    best of every source's seeds (cloning one policy: two policies' actions on the same states average
    into a clone worse than either, 0.050-0.066 from a TD3 and a TD3-LSTM at 0.043, docs/learning.md);
    ``best``, each source's best seed; ``all``, every seed of every source."""
    scored = [(markers[alg]["train_task_position_mae"][i], alg, s)
              for alg in EXPERT_SOURCES for i, s in enumerate(plan.seeds)]
    if which == "all":
        return [(alg, s) for _, alg, s in scored]
    if which == "best_one":
        _, alg, s = min(scored)
        return [(alg, s)]
    return [(alg, s) for alg in EXPERT_SOURCES
            for _, _, s in [min(x for x in scored if x[1] == alg)]]


def expert_stage(plan: Plan, markers: dict[str, dict], resume: bool, stages: Stages):
    """The BC expert dataset (built by :func:`uavjax.experts.build`, or reused when its metadata
    matches), saved as ``DIR/expert/expert.npz``."""
    from uavjax import experts
    from uavjax.policy import load_policy

    spec = plan.expert
    path = plan.out / "expert" / "expert.npz"
    if spec["spec"] == "file":
        wanted = {"sweep_source": f"file {spec['path']}", "sweep_file_sha256": spec["sha256"]}
    else:
        controller = spec["spec"] in experts.CONTROLLER_EXPERTS
        sources = (["pd_controller(mode='observation')" if spec["spec"] == "pd" else spec["spec"]]
                   if controller else
                   [f"{alg}/seed_{s}" for alg, s in expert_policies(plan, markers, spec["policies"])])
        policy_digests = {src: file_digest(plan.out / src / "policy" / "policy.json")
                          for src in sources if spec["spec"] == "trained"}
        wanted = {"sweep_source": spec["spec"], "sweep_sources": sources,
                  "sweep_policy_digests": policy_digests, "sweep_env": plan.train_env.to_dict(),
                  "sweep_episodes": spec["episodes"], "sweep_seed": spec["seed"],
                  "sweep_execution_noise_std": spec["execution_noise_std"]}
    dataset = experts.find(path, wanted) if resume else None
    if dataset is not None:
        stages.start(f"expert dataset: {dataset.metadata.get('description', spec)} — done already, "
                     f"reusing {path}")
        return dataset
    if spec["spec"] == "file":
        stages.start(f"expert dataset: loading {spec['path']}")
        dataset = experts.load(spec["path"])
        description = (f"the dataset {spec['path']} ({dataset.num_episodes} episodes, "
                       f"metadata {json.dumps(dataset.metadata)[:200]})")
        dataset = experts.ExpertDataset(dataset.observations, dataset.actions,
                                        {**dataset.metadata, **wanted, "description": description})
        dataset, _ = experts.load_or_build(path, wanted, lambda: dataset, reuse=False)
    else:
        n, noise = spec["episodes"], spec["execution_noise_std"]
        if controller:
            who = experts.CONTROLLER_EXPERTS[spec["spec"]]
            sources_ = [experts.controller_expert(spec["spec"], plan.train_env)]
        else:
            who = "the trained policies " + ", ".join(wanted["sweep_sources"])
            sources_ = [experts.from_policy(load_policy(plan.out / src / "policy"), src)
                        for src in wanted["sweep_sources"]]
        stages.start(f"expert dataset: {experts.describe(who, n, len(sources_), noise)}")
        dataset, _ = experts.load_or_build(path, wanted, lambda: experts.build(
            plan.train_env, sources_, n, execution_noise_std=noise, seed=spec["seed"], description=who,
            metadata=wanted), reuse=False)
    stages.info(f"saved {dataset.num_episodes} episodes x {dataset.observations.shape[1]} steps to {path}")
    return dataset


def _training_summary(plan: Plan, markers: dict[str, dict]) -> dict:
    import numpy as np

    out = {}
    for alg in plan.algorithms:
        m = markers[alg]
        r, e = np.asarray(m["final_return_mean"]), np.asarray(m["train_task_position_mae"])
        ddof = 1 if len(r) > 1 else 0
        out[alg] = {"episodes": m["episodes"], "seeds": m["seeds"],
                    "final_return_mean": float(r.mean()), "final_return_std": float(r.std(ddof=ddof)),
                    "final_return_per_seed": m["final_return_mean"],
                    "train_task_position_mae_mean": float(e.mean()),
                    "train_task_position_mae_std": float(e.std(ddof=ddof)),
                    "train_task_position_mae_per_seed": m["train_task_position_mae"],
                    "compile_seconds": m["compile_seconds"], "run_seconds": m["run_seconds"],
                    "wall_seconds": m["wall_seconds"],
                    "config": plan.configs[alg].to_dict()}
    return out


def metrics_stage(plan: Plan, markers: dict, expert_meta: dict | None, cond_results: dict,
                  resume: bool, figures: bool, stages: Stages) -> dict:
    """``DIR/metrics.json`` (every figure of the paper's experiments) and the figures 1–11, unless
    they are there from the same inputs; returns the metrics as read back from disk."""
    digest = json_digest({"config": plan.config_dict(),
                      "training": {a: markers[a]["digest"] for a in plan.algorithms},
                      "expert": (expert_meta or {}).get("sha256"),
                      "conditions": {k: v["inputs_digest"] for k, v in cond_results.items()},
                      "figures": figures})
    metrics_path = plan.out / "metrics.json"
    old = read_json(metrics_path) if resume else None
    figure_paths = [plan.out / "figures" / name for name in report.FIGURES] if figures else []
    if old and old.get("inputs_digest") == digest and all(p.exists() for p in figure_paths):
        stages.start(f"metrics.json and figures — done already ({metrics_path})")
        return old
    stages.start("metrics.json and figures 1–11")
    metrics = {
        "format_version": FORMAT_VERSION,
        "inputs_digest": digest,
        "run": {"name": plan.name, "preset": plan.preset, "command": plan.command,
                "algorithms": list(plan.algorithms), "seeds": list(plan.seeds),
                "integrator": plan.train_env.integrator, "train_env": plan.train_env.to_dict(),
                "notes": plan.notes},
        "training": _training_summary(plan, markers),
        "expert": {"description": (expert_meta or {}).get("description", "none (no BC agent)"),
                   **({"metadata": expert_meta} if expert_meta else {})},
        "conditions": cond_results,
        "exp4": plan.conditions[2].name,
        "paper": report.load_paper_tables(),
        "statistics": "mean and sample standard deviation (ddof 1) over the training seeds; under "
                      "action noise each seed's figure is the mean over the noise episodes",
        "rounding": "4 decimals, Python format(value, '.4f')",
    }
    write_json(metrics_path, metrics)
    loaded = json.loads(metrics_path.read_text())
    if figures:
        episodes = {name: load_episodes(plan.out / "eval" / name) for name in cond_results}
        report.sweep_figures(plan.out, loaded, episodes)
    stages.info(f"wrote {metrics_path}" + (f" and {len(figure_paths)} figures in {plan.out / 'figures'}"
                                           if figures else ""))
    return loaded


def _study_marker(plan: Plan, name: str) -> Path:
    return plan.out / name / "sweep_study.json"


def _check_studies(plan: Plan, resume: bool) -> None:
    """Refuse a study whose directory holds one run with other arguments (before anything runs)."""
    if not resume:
        return
    for name, args in plan.studies.items():
        path = _study_marker(plan, name)
        old = read_json(path)
        if old is None:
            continue
        old_args = old.get("args") if isinstance(old.get("args"), dict) else {}
        if jsonable(old_args) != jsonable(args):
            keys = sorted(k for k in set(old_args) | set(args) if old_args.get(k) != args.get(k))
            raise UsageError(f"{path} holds another configuration of the {name} study (differs in "
                             f"{keys}): use another --out, or --no-resume to redo everything in this "
                             "directory")


def study_stage(plan: Plan, name: str, resume: bool, stages: Stages) -> dict:
    """Run study ``name`` into ``DIR/<name>/`` (skipped when its marker says it ran with these
    arguments and its output is the one it wrote); returns its loaded result JSON."""
    module = studies_registry.get(name)
    args = plan.studies[name]
    out = plan.out / name
    output = out / studies_registry.output_file(name)
    marker_path = _study_marker(plan, name)
    digest = json_digest({"study": name, "args": args})
    marker = read_json(marker_path) if resume else None
    parsed = studies_registry.args_from_dict(module.Args, args)
    what = module.describe(parsed)
    if (marker is not None and marker.get("done") and marker.get("digest") == digest
            and output.exists() and marker.get("output_sha256") == file_digest(output)):
        stages.start(what + " — done already, skipped")
        return json.loads(output.read_text())
    stages.start(what)
    started = {"study": name, "digest": digest, "args": args, "done": False}
    write_json(marker_path, started)
    t = time.perf_counter()
    module.run(parsed, out, resume=resume, overwrite=not resume, log=Stages.info)
    if not output.exists():
        raise RuntimeError(f"study {name} wrote no {output}")
    write_json(marker_path, {**started, "done": True, "output": output.name,
                             "output_sha256": file_digest(output),
                             "wall_seconds": time.perf_counter() - t})
    stages.info(f"{name}: wrote {output} in {time.perf_counter() - t:.0f} s")
    return json.loads(output.read_text())


def report_stage(plan: Plan, metrics: dict, results: dict[str, dict], stages: Stages) -> None:
    """``DIR/report.md``, rendered once from ``metrics.json`` and the studies' JSON: the paper's
    report, then one section per study of this plan. Written only when it differs, so a rerun
    touches nothing."""
    path = plan.out / "report.md"
    text = report.render_report(metrics, studies_registry.sections(results))
    if path.exists() and path.read_text() == text:
        stages.start(f"report.md — done already ({path})")
        return
    stages.start("report.md" + (f" with the sections of {', '.join(results)}" if results else ""))
    atomic_write(path, text)
    stages.info(f"wrote {path}")


def run_sweep(plan: Plan, *, resume: bool = True, progress: bool = True, figures: bool = True,
              tensorboard: bool = True) -> dict:
    """Run every stage of ``plan`` (skipping finished ones); returns the loaded ``metrics.json``.
    ``tensorboard``: the trainings write TensorBoard events (:mod:`uavjax.tensorboard_events`)."""
    from uavjax.checkpoint import expert_digest

    t0 = time.perf_counter()
    bc = [a for a in plan.trained if algorithms.get(a).clones_expert]
    first = [a for a in plan.trained if a not in bc]
    stages = Stages(len(plan.trained) + (1 if bc else 0) + len(plan.conditions) + 2 + len(plan.studies))
    print(f"sweep '{plan.name}' (preset {plan.preset}) in {plan.out}: "
          + ", ".join(f"{algorithms.label(a)} {plan.configs[a].episodes} ep" for a in plan.trained)
          + f", {len(plan.seeds)} seed(s)"
          + (f"; then the studies {', '.join(plan.studies)}" if plan.studies else ""), flush=True)
    for note in plan.notes:
        print(f"note: {note}", flush=True)
    check_config(plan, resume)
    _check_studies(plan, resume)
    markers: dict[str, dict] = {}
    for alg in first:
        markers[alg] = train_stage(plan, alg, None, None, resume, progress, stages, tensorboard)
    expert_meta = None
    if bc:
        dataset = expert_stage(plan, markers, resume, stages)
        sha = expert_digest(dataset)
        expert_meta = {**dataset.metadata, "sha256": sha, "num_episodes": dataset.num_episodes,
                       "path": str(plan.out / "expert" / "expert.npz")}
        for alg in bc:
            markers[alg] = train_stage(plan, alg, dataset, sha, resume, progress, stages, tensorboard)
    cond_results = {}
    for cond in plan.conditions:
        stages.start(f"evaluate: {cond.label}")
        result, _ = evaluate_condition(plan.out, cond, plan.algorithms, force=not resume,
                                       log=Stages.info)
        cond_results[cond.name] = result
    metrics = metrics_stage(plan, markers, expert_meta, cond_results, resume, figures, stages)
    studies = {name: study_stage(plan, name, resume, stages) for name in plan.studies}
    report_stage(plan, metrics, studies, stages)
    print(report.summary_table(metrics), flush=True)
    print(f"sweep '{plan.name}' done in {time.perf_counter() - t0:.0f} s: {plan.out / 'report.md'}",
          flush=True)
    return metrics



__all__ = ["Stages", "expert_stage", "metrics_stage", "report_stage", "run_sweep", "study_stage", "train_stage"]
