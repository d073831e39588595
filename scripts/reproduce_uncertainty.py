"""Thesis Tables 4.3 / 4.4, Fig. 4.2; same as ``safe-envs reproduce uncertainty``."""

from safe_envs.experiments.uncertainty import main

if __name__ == "__main__":
    raise SystemExit(main())
