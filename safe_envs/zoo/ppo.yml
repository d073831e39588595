# rl-baselines3-zoo hyperparameters for PPO on the safe_envs ids, the safety filter in the loop
# (docs/rl-zoo.md). `python -m safe_envs.zoo train --algo ppo --env ID` uses this file when no
# --conf-file is given. The PPO values are those of safe_envs/agents/hyperparams/ppo.toml
# (what `safe-envs train` uses); n_timesteps is a starting budget, not a tuned one.
#
# The three safety entries, the same for every id:
# - env_wrapper: the zoo applies the list in order, the first item innermost, on top of its
#   Monitor: SafetyFilter(Monitor(gym.make(ID))). Nothing that changes actions may sit under
#   the filter: add action wrappers (RescaleAction, ClipAction, ...) AFTER it in this list.
# - monitor_kwargs: a Python string the zoo evaluates (Monitor needs a tuple, YAML has none).
#   info["episode_cost"] is the episode's running cost, so the Monitor file's episode_cost
#   column is each episode's total cost (info["cost"] would be its last step's only).
# - callback: the episode safety metrics (cost, interventions, margins) in the zoo's logger
#   (stdout, and TensorBoard with -tb).

common: &common
  policy: MlpPolicy
  n_timesteps: 100000
  n_envs: 4
  n_steps: 256
  batch_size: 256
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_wrapper:
    - safe_envs.wrappers.SafetyFilter:
        method: invariance
  monitor_kwargs: "dict(info_keywords=('episode_cost',))"
  callback: safe_envs.agents.callbacks.SafetyMetricsCallback

safe_envs/SafeReach-v0:
  <<: *common
  n_steps: 200  # one episode per env per rollout
  batch_size: 200
  gamma: 0.98
  learning_rate: 0.001
  normalize: true  # VecNormalize sits above the filter: the filter sees the raw observation

safe_envs/SafeReachTorque-v0:
  <<: *common
  n_steps: 300
  gamma: 0.98

safe_envs/SafeCartPole-v0:
  <<: *common
  n_steps: 500

safe_envs/SafePointMass-v0:
  <<: *common
  n_steps: 512
