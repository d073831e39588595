"""PPO-Lagrangian (safe_envs.agents.lagrangian) on a constrained toy problem with a known answer.

The toy: H steps, one action a in [-1, 1], reward a, cost ((a + 1) / 2)^2 (1 at a = 1). The
unconstrained optimum a = 1 earns H and costs 1 per step. With the limit d = H / 4 per episode
the constrained optimum is a = 0 (return 0, cost exactly d), and its Lagrange multiplier
solves d/da [a - λ ((a + 1) / 2)^2] = 0 at a = 0: λ* = 2 (for a Gaussian policy of standard
deviation σ, 2 / sqrt(1 - σ^2), within 1 % of 2 once σ < 0.14).
"""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.policies import ActorCriticPolicy

from safe_envs.agents.lagrangian import (
    CostRolloutBuffer,
    PPOLagrangian,
    generalized_advantages,
    update_multiplier,
)

H = 10
TIGHT = H / 4  # the constrained optimum a = 0 costs exactly this per episode
LOOSE = 100.0  # more than any episode can cost (H)


def toy_cost(action: np.ndarray) -> np.ndarray:
    return ((np.clip(action, -1.0, 1.0) + 1.0) / 2.0) ** 2


class ToyEnv(gym.Env):
    """Observation: the time left (1 at reset, 0 at the last step)."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, cost_key: str = "cost", cost_scale: float = 1.0):
        self.cost_key, self.cost_scale = cost_key, cost_scale
        self.t = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([1.0], np.float32), {}

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        self.t += 1
        info = {self.cost_key: self.cost_scale * float(toy_cost(np.array(a)))}
        return np.array([1.0 - self.t / H], np.float32), a, False, self.t >= H, info


def toy_model(cls=PPOLagrangian, seed: int = 0, n_envs: int = 8, env_kwargs=None, **kwargs):
    env = make_vec_env(ToyEnv, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    params = dict(n_steps=32, n_epochs=5, learning_rate=3e-3)
    params.update(kwargs)
    params.setdefault("batch_size", min(64, params["n_steps"] * n_envs))
    return cls(
        "MlpPolicy",
        env,
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": [16]},
        **params,
    )


class MultiplierLog(BaseCallback):
    """λ at the start of every rollout (after the previous rollout's update)."""

    def __init__(self):
        super().__init__()
        self.values: list[float] = []

    def _on_rollout_start(self) -> None:
        self.values.append(self.model.lagrange_multiplier)

    def _on_step(self) -> bool:
        return True


def greedy_episode(model) -> tuple[float, float, float]:
    """Return, cost and first action of the deterministic policy in one toy episode."""
    env = ToyEnv()
    observation, _ = env.reset(seed=0)
    total_return = total_cost = 0.0
    first = None
    for _ in range(H):
        action, _ = model.predict(observation, deterministic=True)
        first = float(action[0]) if first is None else first
        observation, reward, _, _, info = env.step(action)
        total_return += reward
        total_cost += info["cost"]
    return total_return, total_cost, first


# --- the update rules, by hand -------------------------------------------------------------


def test_multiplier_step_is_projected_gradient_ascent():
    assert update_multiplier(0.5, 3.0, 1.0, 0.1) == pytest.approx(0.7)  # over the limit: up
    assert update_multiplier(0.5, 0.0, 1.0, 0.1) == pytest.approx(0.4)  # under it: down
    assert update_multiplier(0.05, 0.0, 1.0, 0.1) == 0.0  # never below 0
    assert update_multiplier(0.3, 9.0, 1.0, 0.0) == 0.3  # lambda_lr = 0: a fixed penalty


def test_cost_advantages_match_a_hand_computed_rollout():
    # env 0: an episode starts at step 2, the rollout ends mid-episode (bootstrap V = 4);
    # env 1: the last step ends an episode (no bootstrap).
    costs = np.array([[1.0, 0.0], [0.0, 0.0], [2.0, 1.0]])
    values = np.array([[0.5, 0.0], [0.25, 0.0], [1.0, 0.0]])
    starts = np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 0.0]])
    advantages, returns = generalized_advantages(
        costs, values, starts, np.array([4.0, 9.0]), np.array([0.0, 1.0]), 0.5, 0.5
    )
    # env 0: δ2 = 2 + 0.5*4 - 1 = 3; δ1 = 0 - 0.25 (episode ends after step 1);
    # A0 = (1 + 0.5*0.25 - 0.5) + 0.5*0.5*(-0.25) = 0.5625.
    # env 1: A2 = 1; A1 = 0 + 0.25*1; A0 = 0 + 0.25*0.25.
    np.testing.assert_allclose(advantages, [[0.5625, 0.0625], [-0.25, 0.25], [3.0, 1.0]])
    np.testing.assert_allclose(returns, [[1.0625, 0.0625], [0.0, 0.25], [4.0, 1.0]])


def test_cost_advantages_are_sb3s_gae_of_the_costs():
    rng = np.random.default_rng(5)
    n_steps, n_envs = 17, 3
    space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    buffer = RolloutBuffer(n_steps, space, space, "cpu", gae_lambda=0.9, gamma=0.97, n_envs=n_envs)
    rewards, values = rng.normal(size=(2, n_steps, n_envs)).astype(np.float32)
    starts = rng.random((n_steps, n_envs)) < 0.2
    for t in range(n_steps):
        zeros = np.zeros((n_envs, 1), np.float32)
        buffer.add(zeros, zeros, rewards[t], starts[t], th.as_tensor(values[t]), th.zeros(n_envs))
    last_values, dones = rng.normal(size=n_envs), np.array([True, False, True])
    buffer.compute_returns_and_advantage(th.as_tensor(last_values), dones)
    advantages, returns = generalized_advantages(
        rewards, values, starts, last_values, dones, 0.97, 0.9
    )
    np.testing.assert_allclose(advantages, buffer.advantages, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(returns, buffer.returns, rtol=1e-5, atol=1e-6)


def test_a_rollout_stores_info_costs_and_bootstraps_cost_returns_at_time_limits():
    """Two whole episodes per env per rollout: costs in the buffer are the env's
    info["cost"] of the stored actions; with gae_lambda = 0 each cost return is
    c_t + γ V^c(next observation), the terminal one at a time limit; λ moves by one step of
    the rule with the episodes' mean cost."""
    model = toy_model(
        n_envs=2,
        n_steps=2 * H,
        batch_size=20,
        gae_lambda=0.0,
        gamma=0.9,
        cost_limit=1.0,
        lambda_init=0.5,
        lambda_lr=0.1,
    )
    _, callback = model._setup_learn(2 * H * 2, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    buffer = model.rollout_buffer
    assert isinstance(buffer, CostRolloutBuffer)
    costs = toy_cost(buffer.actions[..., 0])
    np.testing.assert_allclose(buffer.costs, costs, rtol=1e-6)

    def critic(observations):
        with th.no_grad():
            return model.cost_critic(th.as_tensor(observations, dtype=th.float32)).numpy()

    np.testing.assert_allclose(
        buffer.cost_values,
        critic(buffer.observations.reshape(-1, 1)).reshape(2 * H, 2),
        rtol=1e-6,
    )
    following = np.empty_like(buffer.cost_values)
    following[:-1] = buffer.cost_values[1:]
    terminal = critic(np.zeros((1, 1)))[0]  # the observation after the last step: 0 left
    last_of_episode = (np.arange(2 * H) + 1) % H == 0
    following[last_of_episode] = terminal
    np.testing.assert_allclose(buffer.cost_returns, costs + 0.9 * following, rtol=1e-5, atol=1e-6)
    episode_costs = costs.reshape(2, H, 2).sum(axis=1)  # (episode, env)
    assert model.lagrange_multiplier == pytest.approx(
        max(0.0, 0.5 + 0.1 * (episode_costs.mean() - 1.0)), rel=1e-6
    )


# --- the toy problem: PPO, loose limit, tight limit --------------------------------------


@pytest.fixture(scope="module")
def ppo_and_loose():
    ppo = toy_model(PPO).learn(2560)
    loose = toy_model(cost_limit=LOOSE, lambda_lr=0.1)
    log = MultiplierLog()
    loose.learn(2560, callback=log)
    return ppo, loose, log.values


def test_a_loose_limit_keeps_lambda_at_zero_and_trains_ppos_very_policy(ppo_and_loose):
    ppo, loose, multipliers = ppo_and_loose
    assert multipliers and set(multipliers) == {0.0}
    assert loose.lagrange_multiplier == 0.0
    ours, theirs = loose.policy.state_dict(), ppo.policy.state_dict()
    assert ours.keys() == theirs.keys()
    for key in ours:
        assert th.equal(ours[key], theirs[key]), key


def test_plain_ppo_goes_to_the_unconstrained_optimum(ppo_and_loose):
    ppo, _, _ = ppo_and_loose
    episode_return, episode_cost, _ = greedy_episode(ppo)
    assert episode_return > 0.9 * H and episode_cost > 3 * TIGHT


def test_a_tight_limit_raises_lambda_to_its_optimum_and_the_cost_to_the_limit():
    model = toy_model(cost_limit=TIGHT, lambda_lr=0.1)
    log = MultiplierLog()
    model.learn(16384, callback=log)
    episode_return, episode_cost, action = greedy_episode(model)
    assert max(log.values) > 3.0  # it rose past λ* while the policy still cost too much
    # seeds 1-5 (measured): λ 1.989-2.023, action -0.034-0.014, return -0.22-0.07,
    # cost 2.39-2.53
    assert model.lagrange_multiplier == pytest.approx(2.0, abs=0.1)  # λ* = 2
    assert abs(action) < 0.05  # a* = 0
    assert abs(episode_return) < 0.5  # the constrained optimum's return, 0 (PPO: 10)
    assert episode_cost < 1.05 * TIGHT  # d = 2.5 (PPO: 10)


# --- determinism, logging, saving ---------------------------------------------------------


def _logged_multipliers(model, folder, steps):
    model.set_logger(configure(str(folder), ["csv"]))
    model.learn(steps)
    with (folder / "progress.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert {"lagrangian/lambda", "lagrangian/episode_cost", "train/cost_value_loss"} <= set(rows[0])
    for row in rows:
        assert float(row["lagrangian/cost_limit"]) == TIGHT
    return [float(row["lagrangian/lambda"]) for row in rows]


def test_same_seed_same_multiplier_trajectory(tmp_path):
    runs = [
        _logged_multipliers(
            toy_model(seed=seed, cost_limit=TIGHT, lambda_lr=0.1), tmp_path / f"{i}", 2560
        )
        for i, seed in enumerate((3, 3, 4))
    ]
    assert len(runs[0]) == 10 and runs[0][-1] > 0
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_save_and_load_keep_lambda_and_the_cost_critic(tmp_path):
    model = toy_model(cost_limit=TIGHT, lambda_lr=0.1).learn(512)
    assert model.lagrange_multiplier > 0
    model.save(tmp_path / "model.zip")
    loaded = PPOLagrangian.load(tmp_path / "model.zip", device="cpu")
    assert loaded.lagrange_multiplier == model.lagrange_multiplier
    assert (loaded.cost_limit, loaded.lambda_lr) == (TIGHT, 0.1)
    assert loaded.normalize_reward_advantage and not loaded.normalize_advantage
    for name in ("cost_critic", "policy"):
        ours, theirs = getattr(loaded, name).state_dict(), getattr(model, name).state_dict()
        for key in ours:
            assert th.equal(ours[key], theirs[key]), (name, key)
    ours = loaded.cost_optimizer.state_dict()["state"]
    theirs = model.cost_optimizer.state_dict()["state"]
    assert ours.keys() == theirs.keys() and th.equal(ours[0]["exp_avg"], theirs[0]["exp_avg"])
    # training goes on from the saved multiplier
    loaded.set_env(make_vec_env(ToyEnv, n_envs=8, seed=1))
    before = loaded.lagrange_multiplier
    loaded.learn(256, reset_num_timesteps=False)
    assert loaded.lagrange_multiplier != before


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["cost_limit", "lambda_init", "lambda_lr"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -0.1, "1", True, None])
def test_lagrangian_parameters_are_validated(name, value):
    with pytest.raises((TypeError, ValueError), match=name):
        toy_model(n_envs=1, **{name: value})


def test_zero_is_a_valid_limit_initial_multiplier_and_step():
    model = toy_model(n_envs=1, cost_limit=0, lambda_init=0, lambda_lr=0)
    assert (model.cost_limit, model.lagrange_multiplier, model.lambda_lr) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("env_kwargs", "message"),
    [
        ({"cost_key": "violations"}, r"needs info\['cost'\]"),
        ({"cost_scale": -1.0}, "finite and >= 0"),
        ({"cost_scale": math.nan}, "finite and >= 0"),
    ],
)
def test_steps_without_a_valid_cost_are_refused(env_kwargs, message):
    model = toy_model(n_envs=1, env_kwargs=env_kwargs)
    with pytest.raises(ValueError, match=message):
        model.learn(64)


def test_dict_observations_and_foreign_buffers_are_refused():
    class DictEnv(ToyEnv):
        observation_space = gym.spaces.Dict({"t": ToyEnv.observation_space})

    env = make_vec_env(DictEnv, n_envs=1)
    with pytest.raises(ValueError, match="unknown"):
        PPOLagrangian("MultiInputPolicy", env, device="cpu")
    with pytest.raises(ValueError, match="not a Dict"):
        PPOLagrangian(ActorCriticPolicy, env, device="cpu")
    with pytest.raises(ValueError, match="rollout_buffer_class"):
        toy_model(n_envs=1, rollout_buffer_class=RolloutBuffer)


# --- the trainer and the CLI ----------------------------------------------------------------


def test_the_cli_trains_evaluates_and_loads_ppo_lagrangian(tmp_path):
    from safe_envs.agents.policies import load_policy
    from safe_envs.cli import main

    run = tmp_path / "run"
    argv = ["train", "SafeCartPole-v0", "--algo", "ppo_lagrangian", "--filter", "none"]
    argv += ["--timesteps", "400", "--set", "n_envs=1", "--set", "n_steps=200"]
    argv += ["--set", "batch_size=100", "--set", "cost_limit=0.5"]
    assert main([*argv, "--run-dir", str(run), "--no-progress"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["status"] == "complete" and config["config"]["algo"] == "ppo_lagrangian"
    assert config["config"]["hyperparams"]["lambda_lr"] == 0.01  # the packaged TOML's
    source = load_policy(run)
    assert isinstance(source.model, PPOLagrangian) and source.label == "ppo_lagrangian"
    assert source.model.cost_limit == 0.5
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(run), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["policy"] == "ppo_lagrangian"
