"""Benchmarks: ``python -m experiments.bench {env,train,quadrotor} [options]``.

* ``env``: environment steps per second, JAX against plain NumPy (:mod:`experiments.bench.env`).
* ``train``: training throughput of the compiled chunk (:mod:`experiments.bench.train`, the
  measurement in :mod:`experiments.bench.chunks`).
* ``quadrotor``: the rigid-body quadrotor env against its NumPy twin (:mod:`experiments.bench.quadrotor`).

Results and what they show: ``docs/benchmarks.md``.
"""
