"""Registration of the env IDs with Gymnasium (the only side effect of ``import safe_envs``)."""

from __future__ import annotations

import gymnasium

#: id -> (entry point, max_episode_steps)
ENVS = {
    "safe_envs/SafeReach-v0": ("safe_envs.envs.reach:SafeReachEnv", 200),
    "safe_envs/SafeReachTorque-v0": ("safe_envs.envs.reach_torque:SafeReachTorqueEnv", 600),
    "safe_envs/SafeCartPole-v0": ("safe_envs.envs.cart_pole:SafeCartPoleEnv", 500),
    "safe_envs/SafePointMass-v0": ("safe_envs.envs.point_mass:SafePointMassEnv", 1000),
}


#: id -> natively vectorized entry point (``gymnasium.make_vec``'s default mode for the id)
VECTOR_ENVS = {
    "safe_envs/SafePointMass-v0": "safe_envs.envs.point_mass_vector:SafePointMassVectorEnv",
}


def register_envs() -> None:
    """Register every env once (importing twice, or reloading, is harmless)."""
    for env_id, (entry_point, steps) in ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=entry_point,
                vector_entry_point=VECTOR_ENVS.get(env_id),
                max_episode_steps=steps,
            )


def registered_horizon(cls: type) -> int:
    """``max_episode_steps`` of the id whose entry point is ``cls`` (a subclass: its first
    registered base); ValueError for a class no id is registered with."""
    steps = {entry: horizon for entry, horizon in ENVS.values()}
    for klass in cls.__mro__:
        horizon = steps.get(f"{klass.__module__}:{klass.__qualname__}")
        if horizon is not None:
            return horizon
    raise ValueError(
        f"{cls.__name__} is not registered: make it with gymnasium.make(..., "
        "max_episode_steps=N) so its episode length is known"
    )
