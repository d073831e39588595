"""VecSafetyFilter / VectorSafetyFilter: N envs' filter calls in one batch give what N
SafetyFilters give on their own, bit for bit (observations, rewards, dones, infos with
info["safety"]), on every vector env they take, through episode ends."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.agents.vector import ProcessVecEnv
from safe_envs.control import BallUncertainty
from safe_envs.wrappers import SafetyFilter, VecSafetyFilter, VectorSafetyFilter
from safe_envs.wrappers.batched import FilteredInput

SINGLE = ["SafePointMass-v0", "SafeReach-v0", "SafeCartPole-v0", "SafeReachTorque-v0"]


def assert_same(a: Any, b: Any, path: str = "") -> None:
    """Equal bit for bit, recursively (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype, path
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a.ravel(), b.ravel(), strict=True)):
                assert_same(x, y, f"{path}[{i}]")
        else:
            assert np.array_equal(a, b, equal_nan=True), (path, a, b)
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (path, a, b)


def filtered(env_id: str, method: Any = "invariance", steps: int = 40, **kwargs: Any):
    def build() -> gym.Env:
        return SafetyFilter(
            gym.make(f"safe_envs/{env_id}", max_episode_steps=steps), method=method, **kwargs
        )

    return build


def run_sb3(venv: Any, steps: int, seed: int = 3) -> list[Any]:
    venv.seed(seed)
    out = [venv.reset()]
    rng = np.random.default_rng(seed)
    shape = (venv.num_envs, *venv.action_space.shape)
    push = rng.choice([-4.0, 4.0], shape)  # saturated pushes: the filters intervene
    for _ in range(steps):
        actions = push + rng.uniform(-1.0, 1.0, shape)
        observation, reward, done, infos = venv.step(actions)
        out.append((observation, reward, done, [dict(info) for info in infos]))
        out.append([dict(info) for info in venv.reset_infos])
    venv.close()
    return out


@pytest.mark.parametrize("method", ["invariance", "cbf"])
@pytest.mark.parametrize("env_id", SINGLE)
def test_dummy_vec_env_filtered_together_is_filtered_one_by_one(env_id, method):
    build = filtered(env_id, method)
    alone = run_sb3(DummyVecEnv([build] * 3), 90)
    together = run_sb3(VecSafetyFilter(DummyVecEnv([build] * 3)), 90)
    assert_same(alone, together)
    # the run saw episode ends (auto-resets) and interventions
    assert any(step[2].any() for step in alone[1::2])
    assert any(info["safety"]["intervened"] for step in alone[1::2] for info in step[3])


def test_mixed_methods_and_uncertain_constraints_are_filtered_together_too():
    mixed = filtered("SafePointMass-v0", {"walls": "cbf", "obstacles": "invariance"})
    assert_same(
        run_sb3(DummyVecEnv([mixed] * 2), 60),
        run_sb3(VecSafetyFilter(DummyVecEnv([mixed] * 2)), 60),
    )

    def uncertain() -> gym.Env:
        env = gym.make(
            "safe_envs/SafePointMass-v0",
            obstacle_uncertainty=BallUncertainty(0.05, 2),
            max_episode_steps=30,
        )
        return SafetyFilter(env, satisfaction="scenario")

    assert_same(
        run_sb3(DummyVecEnv([uncertain] * 2), 60),
        run_sb3(VecSafetyFilter(DummyVecEnv([uncertain] * 2)), 60),
    )


def test_subproc_and_process_vec_envs_filter_together_as_one_by_one():
    build = filtered("SafePointMass-v0", "cbf")
    alone = run_sb3(SubprocVecEnv([build] * 2), 40)
    assert_same(alone, run_sb3(VecSafetyFilter(SubprocVecEnv([build] * 2)), 40))
    alone = run_sb3(ProcessVecEnv([build] * 3, workers=2), 60)
    assert_same(alone, run_sb3(VecSafetyFilter(ProcessVecEnv([build] * 3, workers=2)), 60))


def run_gym(venv: Any, steps: int) -> list[Any]:
    out = [venv.reset(seed=5)]
    rng = np.random.default_rng(5)
    push = rng.choice([-4.0, 4.0], venv.action_space.shape)
    for _ in range(steps):
        out.append(venv.step(push + rng.uniform(-1.0, 1.0, push.shape)))
    venv.close()
    return out


@pytest.mark.parametrize(
    ("mode", "autoreset"),
    [
        ("sync", AutoresetMode.NEXT_STEP),
        ("sync", AutoresetMode.SAME_STEP),
        ("async", AutoresetMode.NEXT_STEP),
    ],
)
def test_gymnasium_vector_envs_filter_together_as_one_by_one(mode, autoreset):
    def make() -> Any:
        return gym.make_vec(
            "safe_envs/SafePointMass-v0",
            num_envs=3,
            vectorization_mode=mode,
            vector_kwargs={"autoreset_mode": autoreset},
            wrappers=[lambda env: SafetyFilter(env, method="cbf")],
            max_episode_steps=25,
        )

    alone = run_gym(make(), 70)
    assert_same(alone, run_gym(VectorSafetyFilter(make()), 70))
    assert any((step[2] | step[3]).any() for step in alone[1:])  # episode ends


def test_what_cannot_be_filtered_together_is_refused_by_name():
    plain = lambda: gym.make("safe_envs/SafePointMass-v0")  # noqa: E731
    with pytest.raises(ValueError, match="exactly one SafetyFilter"):
        VecSafetyFilter(DummyVecEnv([plain]))
    with pytest.raises(ValueError, match="differ"):
        VecSafetyFilter(
            DummyVecEnv([filtered("SafePointMass-v0", gamma=-3.0), filtered("SafePointMass-v0")])
        )
    with pytest.raises(ValueError, match="directly on"):
        VecSafetyFilter(VecNormalize(DummyVecEnv([filtered("SafePointMass-v0")])))
    with pytest.raises(ValueError, match="augmented"):
        VecSafetyFilter(
            DummyVecEnv(
                [lambda: SafetyFilter(gym.make("safe_envs/SafeCartPole-v0"), method="augmented")]
            )
        )
    clipped = lambda: gym.wrappers.ClipAction(filtered("SafePointMass-v0")())  # noqa: E731
    with pytest.raises(ValueError, match="ClipAction"):
        VecSafetyFilter(DummyVecEnv([clipped]))
    with pytest.raises(ValueError, match="SyncVectorEnv or AsyncVectorEnv"):
        VectorSafetyFilter(object())  # type: ignore[arg-type]


class Doubling(gym.Wrapper):
    """A user's wrapper outside the filter that changes the action in ``step``."""

    def step(self, action):
        return self.env.step(2.0 * np.asarray(action))


def test_an_action_changed_above_the_filter_stops_the_step_before_it_runs():
    venv = VecSafetyFilter(DummyVecEnv([lambda: Doubling(filtered("SafePointMass-v0")())]))
    venv.reset()
    with pytest.raises(RuntimeError, match="another action"):
        venv.step(np.full((1, 2), 0.3))


def test_a_delivery_without_a_request_and_of_the_wrong_shape_is_refused():
    env = filtered("SafePointMass-v0")()
    env.reset(seed=0)
    answer = FilteredInput(np.zeros(2), {}, 0.0)
    with pytest.raises(RuntimeError, match="request"):
        env.deliver(answer)
    request = env.request(np.zeros(2))
    with pytest.raises(ValueError, match="another request"):
        env.deliver(answer)  # not this request's answer (e.g. another env's)
    with pytest.raises(ValueError, match="shape"):
        env.deliver(FilteredInput(np.zeros(3), {}, 0.0, token=request.token))
    # a step without the delivery filters on its own, as a plain step
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["safety"]["path"] != "reset"


def test_training_filters_its_copies_together():
    from safe_envs.agents.training import make_vec_env

    vec = make_vec_env("safe_envs/SafePointMass-v0", "cbf", 2, seed=0, vec_env="dummy")
    assert isinstance(vec.venv, VecSafetyFilter)
    vec.close()
    alone = make_vec_env("safe_envs/SafePointMass-v0", "cbf", 1, seed=0, vec_env="dummy")
    assert not isinstance(alone.venv, VecSafetyFilter)  # one copy: nothing to batch
    alone.close()
