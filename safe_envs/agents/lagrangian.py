"""PPO-Lagrangian: PPO on the Lagrangian of a constrained MDP, with the cost from ``info["cost"]``.

The constrained problem (Altman's CMDP, as posed for safe exploration by Ray, Achiam & Amodei
2019, "Benchmarking Safe Exploration in Deep Reinforcement Learning", Sec. 2-3) is

    max_π J_r(π)   subject to   J_c(π) <= d,

with ``J_r`` the expected return, ``J_c`` the expected episode cost (the sum of ``info["cost"]``
over an episode: in safe_envs the number of constraints violated, step by step) and ``d`` the
``cost_limit`` per episode. PPO-Lagrangian solves the saddle-point problem
``min_{λ >= 0} max_π  J_r(π) - λ (J_c(π) - d)`` by alternating

* a PPO step on the policy, whose clipped surrogate (Schulman et al. 2017, eq. 7) is taken of
  the Lagrangian advantage

      Â_t = (A^r_t - λ A^c_t) / (1 + λ),

  with ``A^r`` the reward advantage and ``A^c`` the cost advantage from a separate cost
  critic V^c. Dividing by ``1 + λ`` keeps the step size bounded as λ grows (the form of Ray et
  al.'s reference agents, safety-starter-agents, and of OmniSafe's ``PPOLag``). PPO's
  per-minibatch normalization (``normalize_advantage``) centres both advantages and divides
  both by the reward advantage's standard deviation: one positive factor of the whole
  surrogate, so λ stays the multiplier of the CMDP, in reward units per unit of cost.
  (Standardizing A^r alone and only centring A^c, as some implementations do, makes the
  weight of cost shrink with the policy's noise; on the toy problem of the tests λ then grew
  without settling, at 4.9-6.7 after 20k steps on 6 runs, instead of λ* = 2.)
* a projected gradient step on the multiplier, once per rollout, before the policy update:

      λ <- max(0, λ + lambda_lr (Ĵ_c - d)),

  with ``Ĵ_c`` the mean cost of the episodes that ended in this rollout (no episode ended: λ
  stays). ``∂/∂λ`` of the Lagrangian is ``-(J_c - d)``, so λ rises while the policy costs
  more than the limit and decays to 0 while it costs less. Stooke, Achiam & Abbeel 2020
  ("Responsive Safety in RL by PID Lagrangian Methods") show this integral-only update
  oscillates around the limit; their PID variant is not implemented here.

Both advantages are GAE(γ, λ_GAE) estimates (Schulman et al. 2016, eq. 16) with the same γ
and ``gae_lambda``; the cost critic regresses the cost TD(λ_GAE) returns (MSE, its own Adam
optimizer, PPO's epochs and minibatch size). A step cut by a time limit bootstraps the cost
with ``γ V^c(terminal observation)``, as SB3 does for the reward.

With λ = 0 the policy update is PPO's exactly: the cost critic has its own parameters,
optimizer and random streams, so for the same seed ``PPOLagrangian`` with a loose limit and
``lambda_init = 0`` trains the very same policy as ``PPO`` (tested).

Limits: Box or Discrete observations (``MlpPolicy`` or a custom ``ActorCriticPolicy``); the
cost critic is an MLP of the reward critic's architecture on the flattened observation.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from typing import TYPE_CHECKING, Any, ClassVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from numpy.typing import ArrayLike
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, preprocess_obs
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutBufferSamples
from stable_baselines3.common.utils import obs_as_tensor, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import nn
from torch.nn import functional as F

from ..control._validation import nonnegative

if TYPE_CHECKING:
    from typing import Self

#: offset of the cost critic's torch seed from the model's seed (a stream of its own, so the
#: policy's initialization and action noise are PPO's)
_COST_SEED_OFFSET = 7919


def update_multiplier(
    multiplier: float, episode_cost: float, cost_limit: float, lambda_lr: float
) -> float:
    """One projected gradient-ascent step on the Lagrange multiplier,
    ``max(0, λ + lambda_lr (Ĵ_c - d))`` (module docstring)."""
    return max(0.0, float(multiplier) + float(lambda_lr) * (float(episode_cost) - cost_limit))


def generalized_advantages(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(γ, λ) advantages and TD(λ) returns of a rollout (Schulman et al. 2016, eq. 16).

    ``rewards``, ``values``, ``episode_starts``: shape (n_steps, n_envs), in SB3's convention
    (``episode_starts[t]``: step t is the first of an episode); ``last_values``,
    ``last_dones``: the value of the observation after the last step and whether that step
    ended an episode, shape (n_envs,). With δ_t = r_t + γ V(s_{t+1}) m_{t+1} - V(s_t) and
    m_{t+1} = 0 across an episode end,

        A_t = δ_t + γ λ m_{t+1} A_{t+1},        returns_t = A_t + V(s_t).
    """
    rewards = np.asarray(rewards, dtype=np.float32)
    values = np.asarray(values, dtype=np.float32)
    starts = np.asarray(episode_starts, dtype=np.float32)
    advantages = np.zeros_like(rewards)
    following = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in reversed(range(rewards.shape[0])):
        if t == rewards.shape[0] - 1:
            next_nonterminal = 1.0 - np.asarray(last_dones, dtype=np.float32)
            next_values = np.asarray(last_values, dtype=np.float32).reshape(-1)
        else:
            next_nonterminal = 1.0 - starts[t + 1]
            next_values = values[t + 1]
        delta = rewards[t] + gamma * next_values * next_nonterminal - values[t]
        following = delta + gamma * gae_lambda * next_nonterminal * following
        advantages[t] = following
    return advantages, advantages + values


class CostRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer with the per-step costs, the cost critic's values and the cost
    advantages; its minibatches carry the Lagrangian advantage ``(A^r - λ A^c) / (1 + λ)``
    in ``advantages`` (so PPO's own update runs unchanged on it).

    ``lagrange_multiplier`` and ``normalize_reward_advantage`` are set by
    :class:`PPOLagrangian` before each update.
    """

    costs: np.ndarray
    cost_values: np.ndarray
    cost_advantages: np.ndarray
    cost_returns: np.ndarray

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.lagrange_multiplier = 0.0
        self.normalize_reward_advantage = True
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        self.costs = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        super().reset()

    def get(self, batch_size: int | None = None) -> Generator[RolloutBufferSamples, None, None]:
        if not self.generator_ready:
            for name in ("costs", "cost_values", "cost_advantages", "cost_returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
        yield from super().get(batch_size)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> RolloutBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        reward_adv = samples.advantages
        cost_adv = self.to_torch(self.cost_advantages[batch_inds].flatten())
        lam = self.lagrange_multiplier
        # PPO's normalization (switched off in PPO.train, see PPOLagrangian): both centred,
        # both divided by the reward advantage's scale, one positive factor of the whole
        # surrogate, so that λ stays the multiplier in reward units per unit of cost.
        if self.normalize_reward_advantage and len(reward_adv) > 1:
            scale = reward_adv.std() + 1e-8
            reward_adv = reward_adv - reward_adv.mean()
            cost_adv = cost_adv - cost_adv.mean()
            return samples._replace(advantages=(reward_adv - lam * cost_adv) / scale / (1.0 + lam))
        return samples._replace(advantages=(reward_adv - lam * cost_adv) / (1.0 + lam))


class CostCritic(nn.Module):
    """V^c(s): an MLP on the flattened (preprocessed) observation, expected discounted cost."""

    def __init__(
        self,
        observation_space: spaces.Space,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        ortho_init: bool = True,
    ) -> None:
        super().__init__()
        self.observation_space = observation_space
        layers = create_mlp(get_flattened_obs_dim(observation_space), 1, net_arch, activation_fn)
        self.net = nn.Sequential(*layers)
        if ortho_init:  # SB3's value-net initialization: sqrt(2) hidden, 1 at the output
            linears = [m for m in self.net if isinstance(m, nn.Linear)]
            for i, layer in enumerate(linears):
                nn.init.orthogonal_(layer.weight, gain=1.0 if i == len(linears) - 1 else 2**0.5)
                nn.init.zeros_(layer.bias)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        features = preprocess_obs(observations, self.observation_space, normalize_images=False)
        flat = th.flatten(cast(th.Tensor, features), start_dim=1)  # (Box observations)
        return self.net(flat.float()).flatten()


class PPOLagrangian(PPO):
    """PPO-Lagrangian over ``info["cost"]`` (module docstring for the update rules).

    Takes every argument of SB3's ``PPO``, and:

    Args:
        cost_limit: d, the admissible expected cost per episode (sum of ``info["cost"]``),
            >= 0.
        lambda_init: the initial Lagrange multiplier λ, >= 0.
        lambda_lr: the multiplier's step size per rollout, >= 0 (0: a fixed penalty
            ``lambda_init``).

    Attributes:
        lagrange_multiplier: λ now (saved with the model; ``load`` restores it).
        cost_critic, cost_optimizer: V^c and its Adam optimizer (saved with the model).

    Every environment step must carry a finite ``info["cost"] >= 0``. Logged each rollout:
    ``lagrangian/lambda``, ``lagrangian/episode_cost`` (Ĵ_c, when an episode ended),
    ``lagrangian/cost_limit`` and ``train/cost_value_loss``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": ActorCriticPolicy}
    rollout_buffer: CostRolloutBuffer

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        cost_limit: float = 25.0,
        lambda_init: float = 0.0,
        lambda_lr: float = 0.05,
        normalize_advantage: bool = True,
        rollout_buffer_class: type[RolloutBuffer] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self.cost_limit = nonnegative(cost_limit, "cost_limit")
        self.lagrange_multiplier = nonnegative(lambda_init, "lambda_init")
        self.lambda_lr = nonnegative(lambda_lr, "lambda_lr")
        if rollout_buffer_class is None:
            rollout_buffer_class = CostRolloutBuffer
        if not (
            isinstance(rollout_buffer_class, type)
            and issubclass(rollout_buffer_class, CostRolloutBuffer)
        ):
            raise ValueError(
                f"rollout_buffer_class must be a CostRolloutBuffer, got {rollout_buffer_class!r}"
            )
        if not isinstance(normalize_advantage, bool):
            raise ValueError(
                f"normalize_advantage must be true or false, got {normalize_advantage!r}"
            )
        super().__init__(
            policy,
            env,
            normalize_advantage=normalize_advantage,
            rollout_buffer_class=rollout_buffer_class,
            _init_setup_model=False,
            **kwargs,
        )
        # The buffer normalizes the reward advantage before it is combined with the cost
        # advantage; PPO.train must take the combined one as it is.
        self.normalize_reward_advantage = normalize_advantage
        self.normalize_advantage = False
        self._episode_cost: np.ndarray | None = None
        self._finished_costs: list[float] = []
        self._truncated: list[tuple[int, int, Any]] = []
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if isinstance(self.observation_space, spaces.Dict):
            raise ValueError("PPOLagrangian takes Box or Discrete observations, not a Dict")
        super()._setup_model()
        net_arch = self.policy.net_arch
        arch = list(net_arch.get("vf", [])) if isinstance(net_arch, dict) else list(net_arch)
        # Its own torch stream: the policy's initialization and sampling stay PPO's.
        with th.random.fork_rng(devices=[]):
            if self.seed is not None:
                th.manual_seed(self.seed + _COST_SEED_OFFSET)
            self.cost_critic = CostCritic(
                self.observation_space, arch, self.policy.activation_fn, self.policy.ortho_init
            ).to(self.device)
        self.cost_optimizer = th.optim.Adam(
            self.cost_critic.parameters(), lr=self.lr_schedule(1.0), eps=1e-5
        )
        seed = None if self.seed is None else self.seed + _COST_SEED_OFFSET
        self._cost_rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "cost_critic",
            "cost_optimizer",
            "_cost_rng",
            "_episode_cost",
            "_finished_costs",
            "_truncated",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, others = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_optimizer"], others

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        *args: Any,
        **kw: Any,
    ) -> tuple[int, BaseCallback]:
        reset = reset_num_timesteps or self._last_obs is None
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, *args, **kw)
        if reset or self._episode_cost is None:
            self._episode_cost = np.zeros(cast(VecEnv, self.env).num_envs)  # (set up: an env)
        return out

    def _update_info_buffer(
        self, infos: list[dict[str, Any]], dones: np.ndarray | None = None
    ) -> None:
        """SB3 calls this once per vector step, right after ``env.step`` and before the step
        is added to the buffer: the step's costs go to the slot it will be added at."""
        super()._update_info_buffer(infos, dones)
        buffer = self.rollout_buffer
        costs = np.array([_step_cost(info, i) for i, info in enumerate(infos)])
        buffer.costs[buffer.pos] = costs
        self._episode_cost = cast(np.ndarray, self._episode_cost)  # (set in _setup_learn)
        self._episode_cost += costs
        for i, done in enumerate(np.asarray(dones).reshape(-1) if dones is not None else []):
            if not done:
                continue
            self._finished_costs.append(float(self._episode_cost[i]))
            self._episode_cost[i] = 0.0
            terminal = infos[i].get("terminal_observation")
            if terminal is not None and infos[i].get("TimeLimit.truncated", False):
                self._truncated.append((buffer.pos, i, terminal))

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """SB3's rollout, then the cost critic's values and cost advantages, then the
        multiplier update (module docstring)."""
        self._finished_costs, self._truncated = [], []
        if not super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps):
            return False
        buffer = cast(CostRolloutBuffer, rollout_buffer)  # (the class checks it)
        n_steps, n_envs = buffer.costs.shape
        with th.no_grad():
            flat = buffer.observations.reshape(n_steps * n_envs, *buffer.obs_shape)
            buffer.cost_values[:] = self._cost_value(flat).reshape(n_steps, n_envs)
            last_values = self._cost_value(cast(np.ndarray, self._last_obs))  # (no Dict spaces)
            costs = buffer.costs.copy()
            if self._truncated:
                terminal = np.stack([np.asarray(obs) for _, _, obs in self._truncated])
                bootstrap = self._cost_value(terminal)
                for (pos, i, _), value in zip(self._truncated, bootstrap, strict=True):
                    costs[pos, i] += self.gamma * value
        buffer.cost_advantages[:], buffer.cost_returns[:] = generalized_advantages(
            costs,
            buffer.cost_values,
            buffer.episode_starts,
            last_values,
            np.asarray(self._last_episode_starts),
            self.gamma,
            self.gae_lambda,
        )
        if self._finished_costs:
            mean_cost = float(np.mean(self._finished_costs))
            self.lagrange_multiplier = update_multiplier(
                self.lagrange_multiplier, mean_cost, self.cost_limit, self.lambda_lr
            )
            self.logger.record("lagrangian/episode_cost", mean_cost)
        self.logger.record("lagrangian/lambda", self.lagrange_multiplier)
        self.logger.record("lagrangian/cost_limit", self.cost_limit)
        return True

    def _cost_value(self, observations: ArrayLike) -> np.ndarray:
        tensor = obs_as_tensor(np.asarray(observations), self.device)
        return self.cost_critic(tensor).cpu().numpy()

    def train(self) -> None:
        """PPO's update on the Lagrangian advantage, then the cost critic's regression."""
        self.rollout_buffer.lagrange_multiplier = self.lagrange_multiplier
        self.rollout_buffer.normalize_reward_advantage = self.normalize_reward_advantage
        super().train()
        self._train_cost_critic()

    def _train_cost_critic(self) -> None:
        buffer = self.rollout_buffer
        update_learning_rate(
            self.cost_optimizer, self.lr_schedule(self._current_progress_remaining)
        )
        # PPO.train flattened the buffer to (n_steps * n_envs, ...).
        observations = buffer.to_torch(buffer.observations)
        returns = buffer.to_torch(buffer.cost_returns.flatten())
        size = returns.shape[0]
        losses = []
        for _ in range(self.n_epochs):
            order = self._cost_rng.permutation(size)
            for start in range(0, size, self.batch_size):
                batch = th.as_tensor(order[start : start + self.batch_size], device=self.device)
                loss = F.mse_loss(self.cost_critic(observations[batch]), returns[batch])
                self.cost_optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), self.max_grad_norm)
                self.cost_optimizer.step()
                losses.append(loss.item())
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PPOLagrangian",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> Self:
        return super().learn(
            total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


def _step_cost(info: dict[str, Any], index: int) -> float:
    if "cost" not in info:
        raise ValueError(
            f"PPOLagrangian needs info['cost'] at every step; env {index} of the vector env "
            f"gave none (info keys: {sorted(info)})"
        )
    cost = info["cost"]
    try:
        value = float(cost)
    except (TypeError, ValueError):
        raise ValueError(f"info['cost'] must be a number, got {cost!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"info['cost'] must be finite and >= 0, got {cost!r}")
    return value


__all__ = [
    "CostCritic",
    "CostRolloutBuffer",
    "PPOLagrangian",
    "generalized_advantages",
    "update_multiplier",
]
