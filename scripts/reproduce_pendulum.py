"""Thesis Table 3.1 / Fig. 3.6, pendulum; same as ``safe-envs reproduce pendulum``."""

from safe_envs.experiments.pendulum import main

if __name__ == "__main__":
    raise SystemExit(main())
