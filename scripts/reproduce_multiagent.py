"""Thesis ch. 5, Tables 5.1 / 5.2; same as ``safe-envs reproduce multiagent``."""

from safe_envs.experiments.multiagent import main

if __name__ == "__main__":
    raise SystemExit(main())
