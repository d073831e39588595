"""PettingZoo environments (thesis ch. 5): ``swarm_v0`` (disc robots) and ``dual_arm_v0`` (two
iiwa arms); :mod:`.evaluation` measures multi-agent episodes.

Import a module and call ``parallel_env(**kwargs)`` or ``env(**kwargs)``, as with PettingZoo's
own envs: ``from safe_envs.multiagent import swarm_v0; env = swarm_v0.parallel_env(n=8)``.
"""
