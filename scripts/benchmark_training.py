"""Training steps per second by vector-env layout; same as ``safe-envs benchmark training``."""

from safe_envs.benchmarks.training import main

if __name__ == "__main__":
    raise SystemExit(main())
