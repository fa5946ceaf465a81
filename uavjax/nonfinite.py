"""The non-finite stop: between chunks the logs and the train state are checked, and the first NaN/inf
stops the run with :class:`NonFiniteError` before anything of that chunk is written."""
from __future__ import annotations

from typing import Sequence

import jax
import numpy as np

from uavjax.trainer import EvalLog, RoundLog, TrainState

ROUND_FIELDS = RoundLog._fields
EVAL_FIELDS = EvalLog._fields


class NonFiniteError(RuntimeError):
    """Training produced a NaN or an infinity (``seed``, ``round``, ``quantities``, ``last_good_step``)."""

    def __init__(self, message: str, *, seed: int, round: int | None, quantities: Sequence[str],
                 last_good_step: int | None):
        super().__init__(message)
        self.seed, self.round, self.quantities = seed, round, tuple(quantities)
        self.last_good_step = last_good_step


_GROUPS = (("agent.actor", "actor parameters"), ("agent.critic", "critic parameters"),
           ("agent.actor_target", "target actor parameters"),
           ("agent.critic_target", "target critic parameters"),
           ("agent.actor_opt", "actor optimiser state"), ("agent.critic_opt", "critic optimiser state"),
           ("replay", "replay buffer"))


def _nonfinite_groups(host_state: TrainState, seed_index: int) -> list[str]:
    bad = []
    for attr, name in _GROUPS:
        sub = host_state
        for part in attr.split("."):
            sub = getattr(sub, part)
        for leaf in jax.tree.leaves(sub):
            leaf = np.asarray(leaf)
            if np.issubdtype(leaf.dtype, np.floating) and not np.all(np.isfinite(leaf[seed_index])):
                bad.append(name)
                break
    return bad


LOSS_FIELDS = (("critic_loss", "critic loss"), ("actor_loss", "actor loss"), ("q_mean", "mean Q"))


def _flagged_rounds(r: dict) -> np.ndarray:
    """Per round: flagged, a non-finite return, or an infinite loss or mean Q (NaN there: no update)."""
    flagged = (r["nonfinite"] > 0) | ~np.isfinite(r["return_mean"]) | ~np.isfinite(r["return_std"])
    for f, _ in LOSS_FIELDS:
        flagged |= np.isinf(r[f])
    return flagged


def has_nonfinite(round_logs, eval_log) -> bool:
    """Whether a chunk's logs (all seeds) show a flagged round or a non-finite evaluation."""
    r = {f: np.asarray(getattr(round_logs, f)) for f in ROUND_FIELDS}
    return bool(_flagged_rounds(r).any()
                or not all(np.all(np.isfinite(np.asarray(getattr(eval_log, f)))) for f in EVAL_FIELDS))


def check_finite(host_state, round_logs, eval_log, *, config, seeds, chunk, last_good_step,
                  checkpoint_dir, labels=None) -> None:
    """Raise :class:`NonFiniteError` for the first run (``seeds``/``labels`` per run) with a non-finite
    value in this chunk; logs are ``None`` after pre-training, ``host_state`` ``None`` where only the logs
    are checked (the runner scans the state where they flag a fault and before every checkpoint)."""
    for i, seed in enumerate(seeds):
        quantities = [] if host_state is None else _nonfinite_groups(host_state, i)
        first_round = None
        if round_logs is not None:
            r = {f: np.asarray(getattr(round_logs, f))[i] for f in ROUND_FIELDS}
            flagged = _flagged_rounds(r)
            quantities += [name for f, name in LOSS_FIELDS if np.isinf(r[f]).any()]
            if (~np.isfinite(r["return_mean"])).any():
                quantities.append("training return")
            if flagged.any():
                first_round = chunk * config.rounds_per_chunk + int(np.argmax(flagged))
                if not quantities:
                    quantities.append("a non-finite action, loss or parameter within the round "
                                      "(RoundLog.nonfinite)")
            e = {f: np.asarray(getattr(eval_log, f))[i] for f in EVAL_FIELDS}
            if not all(np.isfinite(v) for v in e.values()):
                quantities.append("evaluation metrics")
        if not quantities:
            continue
        kept = (f"the last good checkpoint (step {last_good_step}) in {checkpoint_dir} is kept"
                if last_good_step is not None else "no checkpoint was written")
        if round_logs is None:
            where = "after behaviour-cloning pre-training"
        else:
            r0 = chunk * config.rounds_per_chunk
            rnd = first_round if first_round is not None else r0 + config.rounds_per_chunk - 1
            lo, hi = rnd * config.num_envs, (rnd + 1) * config.num_envs - 1
            where = (f"in round {rnd} (episodes {lo}-{hi}; chunk {chunk}, rounds {r0}-"
                     f"{r0 + config.rounds_per_chunk - 1})")
        who = labels[i] if labels else f"seed {seed}"
        raise NonFiniteError(
            f"non-finite values {where} of {who}: {', '.join(dict.fromkeys(quantities))}; "
            f"training stopped, {kept}",
            seed=seed, round=None if round_logs is None else rnd,
            quantities=list(dict.fromkeys(quantities)), last_good_step=last_good_step)


__all__ = ["NonFiniteError", "check_finite"]
