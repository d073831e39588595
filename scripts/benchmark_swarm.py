"""Shared filter time per step on swarms; same as ``safe-envs benchmark swarm``."""

from safe_envs.benchmarks.swarm import main

if __name__ == "__main__":
    raise SystemExit(main())
