"""Env steps per second, bare vs filtered; same as ``safe-envs benchmark envs``."""

from safe_envs.benchmarks.envs import main

if __name__ == "__main__":
    raise SystemExit(main())
