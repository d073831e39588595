"""PettingZoo environments (thesis ch. 5): ``swarm_v0``.

Import a module and call ``parallel_env(**kwargs)`` or ``env(**kwargs)``, as with PettingZoo's
own envs: ``from safe_envs.multiagent import swarm_v0; env = swarm_v0.parallel_env(n=8)``.
"""
