"""Training throughput: compile time, gradient updates/s and env-steps/s of the compiled chunk.

``python -m experiments.bench train [--algorithms td3 td3_lstm] [--seeds 1 4] [--chunks 3] [--quick]
[--devices 2] [--lstm-window 8]``

Every algorithm runs at the default :class:`~uavjax.config.TrainConfig` sizes (32 envs, 200-step
episodes, batch 256, 1 update per lockstep step, 64-64 networks, LSTM 32 over the config's window,
k = 2 in the presets, ``--lstm-window`` to change it) with two changes
that only move the schedule, not the program's shapes: ``chunk_rounds`` (default 1) and a warm-up of
``ceil(batch_size / num_envs)`` steps with no actor freeze, so that in every timed chunk every
lockstep step does one critic update and every ``policy_delay``-th update also updates the actor
(DDPG: every update). The seeds run the way :mod:`uavjax.runner` runs them::

    states = jax.jit(jax.vmap(tr.init, in_axes=(0, None)))(keys, expert)
    chunk  = jax.jit(jax.vmap(tr.run_chunk, in_axes=(0, None)), donate_argnums=0)

The chunk's ``lower`` + ``compile`` is timed apart from its runs. ``main`` compiles every variant first
(each algorithm at 1 and 4 seeds; td3_lstm also with ``critic_input="actor_features"``; the BC agents'
``pretrain``), one at a time, then warms each up with one *collection-only* call, then times all of
them round-robin (``--chunks`` passes), so that every ratio compares chunks run under the same drifting
load. A collection-only call is the same compiled chunk called with chunk index -1: all its global steps
precede the warm-up's end, so every update branch is skipped (checked: its RoundLog counts no update)
and only acting, env steps, replay writes and the evaluation run. It fills the buffer before the first
timed chunk (index 1), and after each timed chunk it is timed again for the breakdown. Each cell reports
the best timed chunk (the machine is shared: the best one is the least disturbed) and, in brackets, the
median. A chunk's time includes its end-of-chunk evaluation rollout (one 200-step episode per seed).

``--devices N`` splits each seed count over N XLA CPU devices the way the runner does; the last
tables give the updates' achieved GFLOP/s (XLA's FLOP count of one update × the measured rate) beside
the f32 matmul rate measured in the same process (:mod:`experiments.bench.flops`).

BC agents also report Phase-1 behaviour cloning (``pretrain``) on a small expert dataset collected from
the observation-only PD controller (DAgger-style, execution noise 0.5).
"""
from __future__ import annotations

import dataclasses
import math
import os
import platform
import subprocess
import sys
import time
from typing import Any, Literal, Optional, Sequence

from experiments.bench.chunks import (DEFAULT_ALGORITHMS, ChunkProgram, InitialStates, PretrainProgram,
                                      bench_config, chunk_counts, expert_for)
from uavjax.config import ALGORITHM_TRAITS

# -- reporting ------------------------------------------------------------------------------------
def load_line() -> str:
    try:
        up = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001 - uptime is only informative
        up = ""
    one, five, fifteen = os.getloadavg()
    return up or f"load average: {one:.2f}, {five:.2f}, {fifteen:.2f}"


def _f(x: float, digits: int = 0) -> str:
    return f"{x:,.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---:" if i else "---" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _by(results: list[dict], seeds: int) -> dict | None:
    return next((r for r in results if r["seeds"] == seeds), None)


def _label(r: dict) -> str:
    lstm = ALGORITHM_TRAITS[r["algorithm"]].lstm_actor
    return r["algorithm"] + (f" ({r['critic_input']})" if lstm else "")


@dataclasses.dataclass(kw_only=True)
class Options:
    """Training throughput: compile time, gradient updates/s and env-steps/s of the compiled chunk."""

    algorithms: tuple[Literal[DEFAULT_ALGORITHMS], ...] = DEFAULT_ALGORITHMS  # type: ignore[valid-type]
    """algorithms timed"""
    seeds: tuple[int, ...] = (1, 4)
    """vmapped seed counts (the first is the reference of the time ratio)"""
    rounds: Optional[int] = None
    """chunk_rounds of the benchmark chunk (default 1 = 200 lockstep steps)"""
    chunks: Optional[int] = None
    """timed chunks per variant after the warm-up (default 3; --quick 2)"""
    bc_steps: Optional[int] = None
    """BC updates per timed pretrain call (default 500; --quick 200)"""
    expert_episodes: int = 16
    """PD-expert episodes of the BC agents' data"""
    critic_input: bool = True
    """also time td3_lstm with critic_input=actor_features (--no-critic-input skips it)"""
    breakdown: bool = True
    """time the collection-only chunks too: where the time goes (--no-breakdown skips them)"""
    min_pass_s: Optional[float] = None
    """after the first pass, repeat a program's chunk within a pass until about this many seconds
    (default 1.5; --quick 0: no repeats)"""
    quick: bool = False
    """fewer and shorter repetitions"""
    devices: int = 1
    """XLA CPU devices the seeds are split over, as the runner splits them (a seed count that does
    not divide runs on the largest divisor); run once per device count to compare them"""
    lstm_window: Optional[int] = None
    """window k of the LSTM agents (default: the config's, 2 in the presets; the published learner's is 8)"""
    flops: bool = True
    """count each update's FLOPs (XLA cost analysis) and time an f32 matmul: achieved GFLOP/s"""


def main(argv: list[str] | None = None) -> int:
    from experiments.cli import FAST_COMPILE, default_xla_flags, host_devices_flag, run_main

    argv = sys.argv[1:] if argv is None else list(argv)
    # Before jax starts: the device count (default 1 here, the benchmark's reference) and the
    # training commands' compile flag, so that the programs timed are the ones they run.
    devices = host_devices_flag(argv) if any(a.startswith("--devices") for a in argv) else \
        "--xla_force_host_platform_device_count=1"
    default_xla_flags(FAST_COMPILE, devices)

    return run_main(Options, argv, run, prog="python -m experiments.bench train", description=__doc__)


def run(args: Options) -> int:
    if args.min_pass_s is None:
        args.min_pass_s = 0.0 if args.quick else 1.5
    rounds = args.rounds or 1
    timed = args.chunks or (2 if args.quick else 3)
    bc_steps = args.bc_steps or (200 if args.quick else 500)
    seeds = list(dict.fromkeys(args.seeds))
    ref = seeds[0]

    import jax

    start = time.perf_counter()
    cfg0 = bench_config("td3", rounds)
    print(f"# Training throughput: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    print(f"\nDefault sizes: {cfg0.num_envs} envs × {cfg0.env.episode_steps}-step episodes, batch "
          f"{cfg0.batch_size}, {cfg0.updates_per_step} update/step, actor {cfg0.actor_hidden}, critic "
          f"{cfg0.critic_hidden}, LSTM {cfg0.lstm_size} over k = "
          f"{args.lstm_window or bench_config('td3_lstm').window}, "
          f"policy_delay {cfg0.policy_delay} (DDPG 1). Chunk = {cfg0.rounds_per_chunk} round(s) = "
          f"{cfg0.rounds_per_chunk * cfg0.env.episode_steps} lockstep steps; updates from step {cfg0.warmup_steps}, no actor "
          f"freeze; warm-up = one collection-only chunk, then {timed} round-robin passes over all "
          f"variants (a chunk shorter than {args.min_pass_s:g} s repeats within a pass after the first); "
          f"best [median] chunk.")
    from experiments.cli import check_devices

    check_devices(args.devices)
    print(f"\nDevices: {jax.local_device_count()} XLA {jax.devices()[0].platform} device(s); each "
          "seed count is split over the largest number of them that divides it.")
    print(f"\nLoad at start: `{load_line()}`")

    # Compile everything first (one program at a time, so each compile time is its own), then warm
    # every program up, then time all of them round-robin: every ratio below compares chunks that
    # ran minutes apart at most, under the same drifting machine load.
    from uavjax.trainer import make_train

    groups: dict[str, list[ChunkProgram]] = {}
    configs: dict[str, Any] = {}
    init_compile: dict[str, float] = {}
    pretrains: list[PretrainProgram] = []
    experts_cache: dict[bool, Any] = {}
    for algorithm in args.algorithms:
        lstm = {"window": args.lstm_window} if args.lstm_window and ALGORITHM_TRAITS[algorithm].lstm_actor else {}
        config = bench_config(algorithm, rounds, bc_steps=bc_steps, **lstm)
        if config.uses_bc not in experts_cache:
            experts_cache[config.uses_bc] = expert_for(config, args.expert_episodes)
        expert = experts_cache[config.uses_bc]
        variants = {algorithm: config}
        if algorithm == "td3_lstm" and args.critic_input:
            variants["td3_lstm/actor_features"] = config.replace(critic_input="actor_features")
        for name, cfg in variants.items():
            configs[name] = cfg
            trainer = make_train(cfg)
            init = InitialStates(trainer, expert)
            init_compile[name] = init.compile_s
            groups[name] = [ChunkProgram(cfg, s, trainer, init) for s in seeds]
            if cfg.uses_bc:
                pretrains += [PretrainProgram(cfg, s, trainer, init) for s in seeds]
        print(f"<!-- compiled {algorithm} at {time.perf_counter() - start:.0f} s; "
              f"load `{load_line()}` -->", flush=True)
    programs = [p for g in groups.values() for p in g]
    for p in programs:
        p.step(timed=False, collect_only=True)
        p.next_chunk = 1
    for p in pretrains:
        p.step(timed=False)
    timing_load = [os.getloadavg()[0]]
    t_timing = time.perf_counter()
    for i in range(timed):
        for p in programs:
            # After the first pass, short chunks repeat until about --min-pass-s of timing per pass:
            # more samples where they are cheap, so the best-of is less at the mercy of one preemption.
            reps = 1 if i == 0 else max(1, min(8, math.ceil(args.min_pass_s / min(p.times))))
            for _ in range(reps):
                p.step(timed=True)
                if args.breakdown:
                    p.step(timed=True, collect_only=True)
        for p in pretrains:
            reps = 1 if i == 0 else max(1, min(8, math.ceil(args.min_pass_s / min(p.times))))
            for _ in range(reps):
                p.step(timed=True)
        timing_load.append(os.getloadavg()[0])
    timing_s = time.perf_counter() - t_timing
    chunk_results = {name: [p.result() for p in g] for name, g in groups.items()}
    pretrain_results = [p.result() for p in pretrains]
    print(f"<!-- timed {timed} round-robin passes in {timing_s:.0f} s; 1-min load average sampled "
          f"after each pass: {', '.join(f'{x:.2f}' for x in timing_load)} -->", flush=True)

    # -- tables --
    print("\n## Compile time and chunk time\n")
    header = ["algorithm", "init compile (s)"] + \
             [f"chunk compile, {s} seed{'s' * (s > 1)} (s)" for s in seeds] + \
             [f"chunk, {s} seed{'s' * (s > 1)} (s)" for s in seeds] + \
             [f"time ratio {s}:{ref} seeds" for s in seeds[1:]]
    rows = []
    for name, rs in chunk_results.items():
        row = [_label(rs[0]), _f(init_compile[name], 1)]
        row += [_f(_by(rs, s)["compile_s"], 1) for s in seeds]
        row += [f"{_f(_by(rs, s)['chunk_s'], 2)} [{_f(_by(rs, s)['chunk_s_median'], 2)}]" for s in seeds]
        row += [f"{_by(rs, s)['chunk_s'] / _by(rs, ref)['chunk_s']:.2f}" for s in seeds[1:]]
        rows.append(row)
    print(_table(header, rows))

    print("\n## Update and env-step rates (critic updates; the actor updates every policy_delay-th)\n")
    header = ["algorithm", "seeds", "devices", "critic upd/s per seed", "critic upd/s total",
              "actor upd/s per seed", "env-steps/s per seed", "env-steps/s total"]
    rows = []
    for name, rs in chunk_results.items():
        for r in rs:
            rows.append([_label(r), str(r["seeds"]), str(r["devices"]),
                         f"{_f(r['critic_ups'])} [{_f(r['critic_ups_median'])}]",
                         _f(r["total_critic_ups"]), _f(r["actor_ups"]),
                         f"{_f(r['env_sps'])} [{_f(r['env_sps_median'])}]", _f(r["total_env_sps"])])
    print(_table(header, rows))
    c, d = chunk_counts(cfg0, 1), chunk_counts(bench_config("ddpg", rounds), 1)
    print(f"\nPer seed and timed chunk: {c['lockstep_steps']} lockstep steps = {c['env_steps']:,} "
          f"env-steps, {c['critic_updates']} critic updates, {c['actor_updates']} actor updates (DDPG "
          f"{d['actor_updates']}). Rates are from the best chunk [median chunk]; a chunk includes one "
          f"{cfg0.env.episode_steps}-step evaluation episode per seed.")

    if "td3" in chunk_results:
        # What one critic update (with its share of actor updates and acting) costs against td3's,
        # both from this run's interleaved chunks.
        print("\n## Time per critic update relative to td3 (same run, same seed count)\n")
        rows = []
        for name, rs in chunk_results.items():
            for r in rs:
                ref_r = _by(chunk_results["td3"], r["seeds"])
                if ref_r is not None:
                    rows.append([_label(r), str(r["seeds"]),
                                 f"{ref_r['critic_ups'] / r['critic_ups']:.2f}",
                                 f"{ref_r['critic_ups_median'] / r['critic_ups_median']:.2f}"])
        print(_table(["algorithm", "seeds", "best chunks", "median chunks"], rows))

    if "td3_lstm/actor_features" in chunk_results:
        print("\n## td3_lstm: critic_input own vs actor_features (same interleaved run)\n")
        own, feat = chunk_results["td3_lstm"], chunk_results["td3_lstm/actor_features"]
        rows = []
        for s in seeds:
            o, f = _by(own, s), _by(feat, s)
            rows.append([str(s), _f(o["critic_ups"]), _f(f["critic_ups"]), _f(o["compile_s"], 1),
                         _f(f["compile_s"], 1), f"{f['chunk_s'] / o['chunk_s']:.2f}"])
        print(_table(["seeds", "own: critic upd/s per seed", "actor_features: critic upd/s per seed",
                      "own: compile (s)", "actor_features: compile (s)",
                      "time ratio actor_features:own"], rows))

    if args.breakdown:
        print("\n## Where the time goes: the same compiled chunk run with every update skipped "
              "(chunk index -1: collection + evaluation only)\n")
        rows = []
        for name, rs in chunk_results.items():
            for r in rs:
                share = 1.0 - r["collect_s"] / r["chunk_s"]
                rows.append([_label(r), str(r["seeds"]), _f(r["chunk_s"], 2), _f(r["collect_s"], 3),
                             f"{100 * share:.0f}%", _f(r["env_steps"] * r["seeds"] / r["collect_s"])])
        print(_table(["algorithm", "seeds", "full chunk (s)", "collection only (s)",
                      "share of the updates", "collection-only env-steps/s total"], rows))

    if pretrain_results:
        print(f"\n## BC pre-training (Phase 1): {bc_steps} actor updates per call, batch "
              f"{cfg0.bc_batch_size}, expert = {args.expert_episodes} PD-controller episodes\n")
        rows = [[r["algorithm"], str(r["seeds"]), _f(r["compile_s"], 1),
                 f"{_f(r['bc_ups'])} [{_f(r['bc_ups_median'])}]", _f(r["total_bc_ups"])]
                for r in pretrain_results]
        print(_table(["algorithm", "seeds", "compile (s)", "BC upd/s per seed", "BC upd/s total"], rows))

    if args.flops:
        _flops_tables(chunk_results, pretrain_results, configs)

    bad = [n for n, rs in chunk_results.items() for r in rs if r["nonfinite"]]
    if bad:
        print(f"\nNote: non-finite values flagged in the last chunk of {bad} (rates are still valid).")
    print("\n<!-- raw timed chunk seconds, in order:")
    for name, rs in chunk_results.items():
        for r in rs:
            print(f"  {name} x{r['seeds']}: " + " ".join(f"{t:.3f}" for t in r["times"]))
    for r in pretrain_results:
        print(f"  pretrain {r['algorithm']} x{r['seeds']}: " + " ".join(f"{t:.3f}" for t in r["times"]))
    print("-->")
    print(f"\nLoad at end: `{load_line()}`; total {time.perf_counter() - start:.0f} s.")
    return 0


def _flops_tables(chunk_results: dict, pretrain_results: list, configs: dict) -> None:
    """Achieved GFLOP/s of the updates beside the measured f32 matmul rate of this process."""
    from experiments.bench.flops import matmul_peak, update_flops

    peak = matmul_peak()
    counts = {name: update_flops(cfg) for name, cfg in configs.items()}
    print(f"\n## Arithmetic: achieved GFLOP/s of the updates\n\nf32 matmul {peak['n']}×{peak['n']}, "
          f"best of 20: {peak['one_device']:.1f} GFLOP/s on one device, {peak['all_devices']:.1f} on "
          f"all {peak['devices']} side by side. FLOPs per update from XLA's cost analysis of one "
          "compiled update (critic update + its share of actor updates); achieved = that × critic "
          "updates/s of all seeds (the best chunk, acting and env steps left out: a few % of the "
          "FLOPs).\n")
    rows = []
    for name, rs in chunk_results.items():
        c = counts[name]
        for r in rs:
            achieved = c["per_critic_update"] * r["total_critic_ups"] / 1e9
            ceiling = peak["all_devices"] if r["devices"] > 1 else peak["one_device"]
            rows.append([_label(r), str(r["seeds"]), str(r["devices"]), _f(c["critic"] / 1e6, 1),
                         _f(c["actor"] / 1e6, 1), _f(achieved, 1), f"{100 * achieved / ceiling:.0f}%"])
    print(_table(["algorithm", "seeds", "devices", "critic update (MFLOP)", "actor update (MFLOP)",
                  "achieved GFLOP/s", "of the matmul rate"], rows))
    if pretrain_results:
        rows = []
        for r in pretrain_results:
            name = r["algorithm"]
            bc = counts[name]["bc"]
            achieved = bc * r["total_bc_ups"] / 1e9
            ceiling = peak["all_devices"] if r["devices"] > 1 else peak["one_device"]
            rows.append([name, str(r["seeds"]), str(r["devices"]), _f(bc / 1e6, 1), _f(achieved, 1),
                         f"{100 * achieved / ceiling:.0f}%"])
        print()
        print(_table(["BC", "seeds", "devices", "BC update (MFLOP)", "achieved GFLOP/s",
                      "of the matmul rate"], rows))


if __name__ == "__main__":
    sys.exit(main())
