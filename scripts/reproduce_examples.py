"""Thesis Fig. 3.4, Examples 3.6 / 3.7; same as ``safe-envs reproduce examples``."""

from safe_envs.experiments.examples import main

if __name__ == "__main__":
    raise SystemExit(main())
