"""Adversarial soak of every env x filter x hostile policy; same as ``safe-envs soak``."""

from safe_envs.reliability.soak import main

if __name__ == "__main__":
    raise SystemExit(main())
