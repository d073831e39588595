"""Filter latency vs a bare QP solve; same as ``safe-envs benchmark filter``."""

from safe_envs.benchmarks.filter import main

if __name__ == "__main__":
    raise SystemExit(main())
