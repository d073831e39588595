"""Benchmarks that print numbers (medians, and ratios measured in the same run), never assert.

One module per benchmark, each with ``main(argv) -> int`` and a ``--quick`` smoke run:
:mod:`~safe_envs.benchmarks.filter` (``CorrectiveControl.filter`` against a bare QP solve),
:mod:`~safe_envs.benchmarks.envs` (env steps per second, bare and filtered),
:mod:`~safe_envs.benchmarks.swarm` (shared filter time per step for growing swarms),
:mod:`~safe_envs.benchmarks.traps` (the trap test of Theorem 5.2 against a general LP solver)
and :mod:`~safe_envs.benchmarks.uncertainty` (robust / probabilistic / scenario filters of
sec. 4.5 against the exactly-known one). Run them with ``safe-envs benchmark NAME`` (the
catalog is :data:`safe_envs.experiments.catalog.BENCHMARKS`) or
``python scripts/benchmark_NAME.py``. Nothing is imported here: each module loads its
dependencies only when it is imported itself.
"""
