"""Trap test (Theorem 5.2) vs an LP solver; same as ``safe-envs benchmark traps``."""

from safe_envs.benchmarks.traps import main

if __name__ == "__main__":
    raise SystemExit(main())
