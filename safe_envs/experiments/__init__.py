"""Reproductions of the thesis's numerical experiments, as importable modules.

Each reproduction (:data:`~safe_envs.experiments.catalog.REPRODUCTIONS`: ``chattering``,
``pendulum``, ``examples``, ``uncertainty``, ``multiagent``) is a module with runner functions
(the science, reused by the tests and by other front ends such as a distributed sweep) and a
``main(argv) -> int`` that parses arguments, prints the tables and writes them, with the
figures, under ``--out`` (:mod:`~safe_envs.experiments.reporting`). ``safe-envs reproduce NAME``
and ``python scripts/reproduce_NAME.py`` call that ``main``. Nothing is imported here.
"""
