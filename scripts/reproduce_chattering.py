"""Thesis Table 3.2 / Fig. 3.9, chattering; same as ``safe-envs reproduce chattering``."""

from safe_envs.experiments.chattering import main

if __name__ == "__main__":
    raise SystemExit(main())
