"""The compiled programs of a run, vmapped over seeds, sharded over local devices, cached per config."""
from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uavjax.config import TrainConfig
from uavjax.experts import ExpertDataset
from uavjax.io import to_jsonable
from uavjax.trainer import make_train


def seed_sharding(num_seeds: int) -> jax.sharding.NamedSharding | None:
    """The seed axis split over the local devices (an equal share each), or ``None`` for one device."""
    devices = jax.local_devices()
    d = max(n for n in range(1, min(len(devices), num_seeds) + 1) if num_seeds % n == 0)
    if d == 1:
        return None
    mesh = jax.sharding.Mesh(np.array(devices[:d]), ("seeds",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seeds"))


@dataclasses.dataclass
class Programs:
    """The compiled programs of one (config, number of seeds, expert shapes); compiled on first need."""

    trainer: Any
    num_seeds: int
    expert_shape: Any
    init: Any = None
    pretrain: Any = None
    chunk: Any = None
    compile_seconds: float = 0.0
    evaluate_policy: Any = None
    evaluate_actors: Any = None
    abstract_state: Any = None
    sharding: Any = None

    def __post_init__(self):
        self.sharding = seed_sharding(self.num_seeds)

    @property
    def num_devices(self) -> int:
        return 1 if self.sharding is None else len(self.sharding.mesh.devices)

    def place(self, state):
        """``state`` (all seeds) on the devices: split over them on its seed axis, if several."""
        if self.sharding is None:
            return jax.device_put(state)
        return jax.device_put(state, self.sharding)

    def state_shape(self):
        """The abstract train state of all seeds (traced once: the restore target and the compile need it)."""
        if self.abstract_state is None:
            keys = jax.ShapeDtypeStruct((self.num_seeds, 2), jnp.uint32)
            shape = jax.eval_shape(jax.vmap(self.trainer.init, in_axes=(0, None)), keys,
                                   self.expert_shape)
            if self.sharding is not None:
                shape = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype,
                                                                    sharding=self.sharding), shape)
            self.abstract_state = shape
        return self.abstract_state

    def compile(self) -> float:
        """Compile the vmapped programs (state donated); returns the seconds spent (0 if compiled before)."""
        if self.chunk is not None:
            return 0.0
        trainer = self.trainer
        start = time.perf_counter()
        state_shape = self.state_shape()
        chunk_index = jax.ShapeDtypeStruct((), jnp.int32)
        # Independent compilations run side by side (XLA compiles outside the GIL). Initial states come
        # from the single-seed init, stacked: the same values at a fraction of the compile time. Every
        # output keeps the seed axis's sharding, or pretrain's replicated outputs would not fit chunk.
        sharded = {} if self.sharding is None else {"out_shardings": self.sharding}
        with concurrent.futures.ThreadPoolExecutor(4) as pool:
            evaluate = (pool.submit(lambda: jax.jit(jax.vmap(trainer.evaluate))
                                    .lower(state_shape.agent.actor).compile())
                        if trainer.config.uses_bc and trainer.config.bc_steps else None)
            single_init = pool.submit(lambda: jax.jit(trainer.init).lower(
                jax.ShapeDtypeStruct((2,), jnp.uint32), self.expert_shape).compile())
            pretrain = pool.submit(lambda: jax.jit(jax.vmap(trainer.pretrain), donate_argnums=0,
                                                   **sharded).lower(state_shape).compile())
            chunk = pool.submit(lambda: jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)),
                                                donate_argnums=0, **sharded)
                                .lower(state_shape, chunk_index).compile())
            single_init, self.pretrain, self.chunk = single_init.result(), pretrain.result(), chunk.result()
            self.evaluate_actors = None if evaluate is None else evaluate.result()

        def init(seed_keys, expert):
            states = [single_init(k, expert) for k in seed_keys]
            return self.place(jax.tree.map(lambda *leaves: jnp.stack(leaves), *states))

        self.init = init
        self.compile_seconds = time.perf_counter() - start
        return self.compile_seconds


PROGRAM_CACHE: dict[tuple, Programs] = {}


def clear_cache() -> None:
    """Forget the compiled programs of this process."""
    PROGRAM_CACHE.clear()


def _abstract(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), tree)


def cached_programs(config: TrainConfig, num_seeds: int, expert: ExpertDataset) -> tuple[Programs, bool]:
    """The (cached) programs of this run, compiled; the flag says whether they were compiled before."""
    programs = program_entry(config, num_seeds, expert)
    return programs, programs.compile() == 0.0


def program_entry(config: TrainConfig, num_seeds: int, expert: ExpertDataset) -> Programs:
    key = (json.dumps(to_jsonable(config.to_dict()), sort_keys=True), num_seeds,
           tuple(expert.observations.shape), tuple(expert.actions.shape))
    if key not in PROGRAM_CACHE:
        PROGRAM_CACHE[key] = Programs(trainer=make_train(config), num_seeds=num_seeds,
                                expert_shape=_abstract(expert))
    return PROGRAM_CACHE[key]


