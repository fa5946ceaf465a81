"""Does the online phase improve on its expert? (issue 7 ablation)

For each expert (the observation-only PD controller with its default deadbeat gains, and the plain
linear PD), trains TD3-LSTM-BC on 4 seeds four ways (:data:`METHODS`) — behaviour cloning only, BC
followed by plain TD3 (the paper's Algorithm 1), BC followed by the TD3+BC-regularised online phase
(this project's default), and the same with 3-step targets, 3 critic updates per lockstep step and
α = 5 — and evaluates every policy deterministically on the spiral (SPEC §4), under the paper's
action noise (σ = 0.5, 8 noise seeds) and at dt 0.05, beside the expert itself and the limit.

    python -m experiments.ablation [--algorithm td3_lstm_bc] [--seeds 4] [--episodes 1024]
    python -m experiments.ablation --algorithm td3_bc --experts pd --methods bc_only bc_td3 bc_td3bc

Writes ``OUT/ablation.json`` (the per-seed figures and, under ``args``, the arguments) and
``OUT/ablation.md`` (the Markdown table of :func:`markdown`, also printed). The size flags
(``--num-envs``, ``--bc-steps``, ``--batch-size``, ``--bc-batch-size``, ``--lstm-size``,
``--actor-hidden``, ``--critic-hidden``: TrainConfig's defaults when not given; ``--expert-episodes``,
``--noise-episodes``) exist for quick runs such as the sweep's smoke preset (``experiments.sweep
--studies ablation``).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from uavjax import algorithms, control, evaluation, experts, limit
from uavjax.config import TrainConfig
from uavjax.envs import EnvConfig, UAVTrackingEnv
from uavjax.io import atomic_write, write_json
from uavjax.trainer import make_train, window_policy

CONDITIONS = {
    "clean": {},
    "noise_0.5": {"action_noise_std": 0.5},
    "dt_0.05": {"dt": 0.05, "episode_steps": 400},
}
NOISE_EPISODES = 8


METHODS: dict[str, dict] = {
    "bc_only": {"bc_regularisation": "td3bc"},   # Phase 1 only (the online phase is not run)
    "bc_td3": {"bc_regularisation": "none"},     # Algorithm 1: BC, then plain TD3
    "bc_td3bc": {"bc_regularisation": "td3bc"},  # the default: TD3+BC-regularised online phase
    # The default with a better-fitted critic: 3-step targets, 3 updates per lockstep step, α 5.
    "bc_td3bc_nstep": {"bc_regularisation": "td3bc", "n_step": 3, "updates_per_step": 3,
                       "td3bc_alpha": 5.0},
}
"""The online phases compared: TrainConfig overrides per method."""

METHOD_DESCRIPTIONS: dict[str, str] = {
    "bc_only": "no online phase",
    "bc_td3": "{episodes} online episodes of plain TD3, the paper's Algorithm 1",
    "bc_td3bc": "{episodes} online episodes regularised by TD3+BC, this project's default",
    "bc_td3bc_nstep": "{episodes} online episodes regularised by TD3+BC with 3-step targets, 3 critic "
                      "updates per lockstep step and α = 5",
}
"""One phrase per :data:`METHODS` entry for reports (``{episodes}``: the online episodes)."""

EXPERTS: dict[str, str] = {"pd": "the observation-only PD controller with its deadbeat gains",
                           "pd_linear": "the plain linear PD"}
"""The experts a study can clone, with a phrase for reports."""


@dataclasses.dataclass(frozen=True)
class Args:
    """The ablation's arguments. The sizes (``num_envs`` … ``critic_hidden``; ``None``: TrainConfig's
    default) are for quick runs such as the sweep's smoke preset."""

    algorithm: str = "td3_lstm_bc"
    seeds: int = 4
    episodes: int | None = None
    experts: tuple[str, ...] = ("pd", "pd_linear")
    methods: tuple[str, ...] = ("bc_only", "bc_td3", "bc_td3bc", "bc_td3bc_nstep")
    out: Path = Path("runs/ablation")
    num_envs: int | None = None
    bc_steps: int | None = None
    batch_size: int | None = None
    bc_batch_size: int | None = None
    lstm_size: int | None = None
    actor_hidden: tuple[int, ...] | None = None
    critic_hidden: tuple[int, ...] | None = None
    expert_episodes: int = 64
    """Expert episodes collected, half from random starts, half from rest."""
    noise_episodes: int = NOISE_EPISODES
    """Episodes averaged under action noise."""


SIZE_FIELDS = ("num_envs", "bc_steps", "batch_size", "bc_batch_size", "lstm_size", "actor_hidden",
               "critic_hidden")


def train_config(args: Args) -> TrainConfig:
    """The TrainConfig every method starts from (its ``bc_regularisation`` set per method)."""
    sizes = {k: getattr(args, k) for k in SIZE_FIELDS if getattr(args, k) is not None}
    return TrainConfig(algorithm=args.algorithm, episodes=args.episodes, **sizes)


def args_dict(args: Args) -> dict:
    """The arguments that define the study (all but ``out``), JSON-ready; ``episodes`` resolved to
    the number the run uses (so that a change of TrainConfig's default shows as a different study)."""
    d = {k: v for k, v in dataclasses.asdict(args).items() if k != "out"}
    if d["episodes"] is None:
        d["episodes"] = train_config(args).episodes
    return json.loads(json.dumps(d))


def args_from_dict(d: dict) -> Args:
    """The inverse of :func:`args_dict` (``out`` left at its default)."""
    d = dict(d)
    for k in ("experts", "methods", "actor_hidden", "critic_hidden"):
        if d.get(k) is not None:
            d[k] = tuple(d[k])
    return Args(**d)


def expert_policy(name: str, env_config: EnvConfig):
    return experts.pd_expert(env_config, control.linear_pd_gains(env_config.dt) if name == "pd_linear"
                             else None)[1:]


def policy_mae(init, apply, condition: str, noise_episodes: int = NOISE_EPISODES) -> jax.Array:
    """Overall position MAE (mean over the condition's episodes) of a functional policy."""
    env = UAVTrackingEnv(EnvConfig(**CONDITIONS[condition]))
    n = noise_episodes if "noise" in condition else 1
    keys = jax.random.split(jax.random.PRNGKey(1234), n)
    episodes = jax.vmap(lambda k: evaluation.rollout(env, init, apply, k))(keys)
    return jnp.mean(evaluation.episode_metrics(episodes)["position"]["mae"]["overall"])


def actor_metrics(trainer, actor_params, noise_episodes: int = NOISE_EPISODES) -> dict[str, list[float]]:
    """Per-seed overall position MAE of vmapped actor parameters under every condition."""
    def mae(params, condition):
        return policy_mae(*window_policy(trainer.agent, params, CONDITIONS[condition].get("dt")),
                          condition, noise_episodes)

    return {c: np.asarray(jax.jit(jax.vmap(lambda p, c=c: mae(p, c)))(actor_params)).tolist()
            for c in CONDITIONS}


def collect_expert(name: str, config: TrainConfig, episodes: int = 64) -> experts.ExpertDataset:
    """The expert ``name``'s dataset on the training task (:func:`uavjax.experts.build`)."""
    gains = control.linear_pd_gains(config.env.dt) if name == "pd_linear" else None
    return experts.build(config.env, [experts.pd_expert(config.env, gains, name)], episodes,
                         metadata={"source": name})


def main(args: Args) -> None:
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        raise SystemExit(f"--methods: unknown {unknown}; known: {list(METHODS)}")
    unknown = [e for e in args.experts if e not in EXPERTS]
    if unknown:
        raise SystemExit(f"--experts: unknown {unknown}; known: {list(EXPERTS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    for expert_name in args.experts:
        base = train_config(args)
        ne = args.noise_episodes
        # A classical controller is told the dt it runs at (the learned policies are not).
        results[expert_name] = {"expert": {
            c: float(jax.jit(lambda c=c: policy_mae(
                *expert_policy(expert_name, EnvConfig(**CONDITIONS[c])), c, ne))())
            for c in CONDITIONS}}
        # The same controller with the training dt's gains, as it was cloned (Experiment 4's reading:
        # the dt 0.1 controller run at dt 0.05).
        # The controller reads only dt, the integrator and the reference of its config, so where a
        # condition keeps the training dt it is the controller above: its figure is reused.
        results[expert_name]["expert_as_cloned"] = {
            c: (results[expert_name]["expert"][c] if EnvConfig(**CONDITIONS[c]).dt == EnvConfig().dt
                else float(jax.jit(lambda c=c: policy_mae(
                    *expert_policy(expert_name, EnvConfig()), c, ne))()))
            for c in CONDITIONS}
        print(f"== expert {expert_name}: {results[expert_name]['expert']}, as cloned: "
              f"{results[expert_name]['expert_as_cloned']}", flush=True)
        dataset = collect_expert(expert_name, base, args.expert_episodes)
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(args.seeds))
        for method in args.methods:
            t0 = time.time()
            config = base.replace(**METHODS[method])
            trainer = make_train(config)
            state = jax.jit(jax.vmap(trainer.init, in_axes=(0, None)))(keys, dataset)
            state, _ = jax.jit(jax.vmap(trainer.pretrain))(state)
            if method != "bc_only":
                chunk = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)), donate_argnums=0)
                for i in range(config.num_chunks):
                    state, _ = chunk(state, i)
            results[expert_name][method] = actor_metrics(trainer, state.agent.actor, ne)
            results[expert_name][method]["seconds"] = time.time() - t0
            print(f"   {method}: {results[expert_name][method]}", flush=True)
    lim = limit.optimal_control_limit(EnvConfig())
    results["limit_clean"] = float(lim.metrics["position"]["mae"]["overall"])
    results["args"] = args_dict(args)
    results["train_config"] = json.loads(json.dumps(train_config(args).to_dict(), default=str))
    write_json(args.out / "ablation.json", results)
    table = markdown(results, args)
    atomic_write(args.out / "ablation.md", table + "\n")
    print(table)


def markdown(results: dict, args: Args) -> str:
    fmt = lambda v: f"{np.mean(v):.4f} ± {np.std(v):.4f}" if isinstance(v, list) else f"{v:.4f}"  # noqa: E731
    lines = ["| expert | method | clean | σ = 0.5 | dt 0.05 | worst seed (clean) | seeds better than their BC start (clean) |",
             "|---|---|---|---|---|---|---|"]
    for expert_name in args.experts:
        r = results[expert_name]
        lines.append(f"| {expert_name} | expert itself (gains for each condition's dt) | "
                     + " | ".join(fmt(r["expert"][c]) for c in CONDITIONS) + " | | |")
        lines.append(f"| {expert_name} | expert as cloned (dt 0.1 gains) | "
                     + " | ".join(fmt(r["expert_as_cloned"][c]) for c in CONDITIONS) + " | | |")
        for method in args.methods:
            m = r[method]
            # Same seeds, same dataset, same Phase 1: bc_only holds each seed's BC starting point.
            better = (f"{sum(e < b for e, b in zip(m['clean'], r['bc_only']['clean']))}/{len(m['clean'])}"
                      if method != "bc_only" and "bc_only" in r else "")
            lines.append(f"| {expert_name} | {method} | " + " | ".join(fmt(m[c]) for c in CONDITIONS)
                         + f" | {max(m['clean']):.4f} | {better} |")
    lines.append(f"| — | optimal-control limit | {results['limit_clean']:.4f} | | | | |")
    return "\n".join(lines)



def section(data: dict) -> str:
    """The report section of the ablation study, from its ``ablation.json``."""
    args = args_from_dict(data["args"]) if "args" in data else Args()
    config = data.get("train_config", {})
    episodes = config.get("episodes", args.episodes)
    noise_episodes = data.get("args", {}).get("noise_episodes", NOISE_EPISODES)
    return "\n".join([
        "## Extra study: does the online phase improve on its expert? (issue 7 ablation)",
        "",
        f"For each expert ({'; '.join(f'`{e}`, {EXPERTS.get(e, e)}' for e in args.experts)}), "
        f"{args.expert_episodes} DAgger-style expert episodes (half from random starts, half from rest) "
        f"are cloned into {algorithms.label(args.algorithm)} on {args.seeds} seed(s) "
        f"({config.get('bc_steps', '?')} behaviour-cloning updates), then trained as "
        + ", ".join(f"`{m}` ({METHOD_DESCRIPTIONS.get(m, m).format(episodes=episodes)})" for m in args.methods)
        + ". Every policy is scored deterministically on the spiral (dt 0.1, 200 steps), under "
        f"the paper's action noise σ = 0.5 (mean over {noise_episodes} noise episodes) and at dt 0.05 "
        "(400 steps), beside the expert (with the gains for each condition's dt, and as cloned, with "
        "the dt 0.1 gains) and the optimal-control limit. Overall position MAE (m), mean ± standard "
        "deviation over seeds (ddof 0); the last columns give the worst seed and how many seeds ended "
        "better than their own BC start (same seed, dataset and pre-training). Rendered from "
        "`ablation/ablation.json`.",
        "",
        markdown(data, args),
        "",
    ])


if __name__ == "__main__":
    main(tyro.cli(Args))
