"""Cost of the sec. 4.5 filters; same as ``safe-envs benchmark uncertainty``."""

from safe_envs.benchmarks.uncertainty import main

if __name__ == "__main__":
    raise SystemExit(main())
