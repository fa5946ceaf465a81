"""Benchmarks: ``python -m experiments.bench {env,train} [options]``.

* ``env``: environment steps per second, JAX against plain NumPy (:mod:`experiments.bench.env`).
* ``train``: training throughput of the compiled chunk (:mod:`experiments.bench.train`, the
  measurement in :mod:`experiments.bench.chunks`).

Results and what they show: ``docs/benchmarks.md``.
"""
