"""Test-session setup shared by every test file.

The test configs are tiny, so almost all of a test's time is XLA compiling its programs; LLVM's
optimisation passes are most of that compile and buy nothing for programs that run for milliseconds.
The tests therefore compile at ``--xla_backend_optimization_level=0`` (this cut the suite's wall time
here from 734 s to 568 s), set here before any test module imports jax, and so inherited by the subprocesses
the tests start. Results stay deterministic at a fixed level; every comparison in the tests is
between runs at the same level or against independent computations with tolerances. Set
``UAVJAX_TEST_FULL_OPTIMIZATION=1`` to test the programs as users compile them.
"""
from __future__ import annotations

import os

_FLAG = "--xla_backend_optimization_level=0"
if not os.environ.get("UAVJAX_TEST_FULL_OPTIMIZATION") and _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
