"""Hyperparameters come from the packaged TOML files: defaults, per-env tables, overrides."""

from __future__ import annotations

import pytest

from safe_envs.agents.envs import env_ids
from safe_envs.agents.hyperparams import ALGORITHMS, load_hyperparams, parse_assignments


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_env_has_hyperparameters(algo):
    for env_id in env_ids():
        params = load_hyperparams(algo, env_id)
        assert params["policy"] == "MlpPolicy" and params["n_envs"] >= 1


def test_env_table_overrides_the_default_and_overrides_win():
    default = load_hyperparams("ppo", "safe_envs/SafeCartPole-v0")
    reach = load_hyperparams("ppo", "safe_envs/SafeReach-v0")
    assert default["n_steps"] == 500 and reach["n_steps"] == 512
    assert reach["gamma"] == 0.98 and default["gamma"] == 0.99
    tuned = load_hyperparams("ppo", "safe_envs/SafeReach-v0", overrides={"n_steps": 64})
    assert tuned["n_steps"] == 64 and tuned["gamma"] == 0.98


def test_a_user_file_replaces_the_packaged_one(tmp_path):
    file = tmp_path / "mine.toml"
    file.write_text(
        '[default]\npolicy = "MlpPolicy"\nn_envs = 2\n["safe_envs/SafeReach-v0"]\nn_steps = 32\n'
    )
    params = load_hyperparams("sac", "safe_envs/SafeReach-v0", path=file)
    assert params == {"policy": "MlpPolicy", "n_envs": 2, "n_steps": 32}
    with pytest.raises(ValueError, match="does not exist"):
        load_hyperparams("ppo", "safe_envs/SafeReach-v0", path=tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[default\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_hyperparams("ppo", "safe_envs/SafeReach-v0", path=tmp_path / "bad.toml")


def test_command_line_assignments_are_toml_values():
    parsed = parse_assignments(["lr=1e-3", "n=4", "flag=true", "arch=[32, 32]", "name=tanh"])
    assert parsed == {"lr": 1e-3, "n": 4, "flag": True, "arch": [32, 32], "name": "tanh"}
    with pytest.raises(ValueError, match="key=value"):
        parse_assignments(["oops"])


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_every_env_states_its_budget(algo):
    for env_id in env_ids():
        budget = load_hyperparams(algo, env_id)["total_timesteps"]
        assert isinstance(budget, int) and budget > 0


def test_ppo_starts_with_the_action_std_of_the_measured_runs():
    for env_id in env_ids():
        assert load_hyperparams("ppo", env_id)["policy_kwargs"]["log_std_init"] == -1.0


def test_a_file_extends_another_algorithms(tmp_path, monkeypatch):
    """``extends``: the other file's tables under this one's, level by level; an env table of
    either beats both defaults (how ppo_lagrangian.toml can hold only what differs)."""
    import safe_envs.agents.hyperparams as hyperparams

    file = tmp_path / "mine.toml"
    file.write_text(
        'extends = "ppo"\n[default]\ncost_limit = 0.0\nlearning_rate = 1e-4\n'
        '["safe_envs/SafeReach-v0"]\nn_epochs = 3\n'
    )
    ppo = load_hyperparams("ppo", "safe_envs/SafeReach-v0")
    mine = load_hyperparams("ppo", "safe_envs/SafeReach-v0", path=file)
    assert mine["cost_limit"] == 0.0 and mine["n_epochs"] == 3
    assert mine["learning_rate"] == ppo["learning_rate"] == 1e-3  # ppo's env table wins
    assert mine["n_steps"] == ppo["n_steps"] == 512
    cart = load_hyperparams("ppo", "safe_envs/SafeCartPole-v0", path=file)
    assert cart["learning_rate"] == 1e-4 and cart["n_steps"] == 500
    file.write_text('extends = "a2c"\n')
    with pytest.raises(ValueError, match="extends must name an algorithm"):
        load_hyperparams("ppo", "safe_envs/SafeReach-v0", path=file)
    (tmp_path / "ppo.toml").write_text('extends = "ppo"\n')
    monkeypatch.setattr(hyperparams, "DATA", tmp_path)
    with pytest.raises(ValueError, match="in a loop"):
        load_hyperparams("ppo", "safe_envs/SafeReach-v0")


def test_algorithms_are_named_by_their_class():
    from safe_envs.agents.hyperparams import ALGORITHM_SPECS
    from safe_envs.agents.training import algorithm_class

    for algo, spec in ALGORITHM_SPECS.items():
        assert algorithm_class(algo).__name__ == spec.target.split(":")[1]
    assert [a for a, s in ALGORITHM_SPECS.items() if s.off_policy] == ["sac", "td3"]


def test_a_filter_table_overrides_its_env_behind_that_filter_only(tmp_path):
    """``["ENV".filter.cbf]``: the env's values for training behind CBF (PointMass's longer
    CBF budget); other filters, and no filter named, keep the env table's."""
    from safe_envs.agents.training import TrainConfig

    env = "safe_envs/SafePointMass-v0"
    for algo in ("ppo", "ppo_lagrangian"):
        plain = load_hyperparams(algo, env)
        assert load_hyperparams(algo, env, filter="none") == plain
        assert load_hyperparams(algo, env, filter="invariance") == plain
        assert load_hyperparams(algo, env, filter="cbf") == {**plain, "total_timesteps": 1_200_000}
        assert "filter" not in plain
    assert TrainConfig(env, "ppo", "cbf").timesteps == 1_200_000
    assert TrainConfig(env, "ppo", "invariance").timesteps == 800_000
    cbf = load_hyperparams("ppo", env, overrides={"total_timesteps": 5}, filter="cbf")
    assert cbf["total_timesteps"] == 5  # overrides win

    file = tmp_path / "mine.toml"
    file.write_text(
        'extends = "ppo"\n["safe_envs/SafePointMass-v0".filter.cbf]\nn_epochs = 3\n'
        '["safe_envs/SafePointMass-v0".filter.invariance]\nn_steps = 64\n'
    )
    mine = load_hyperparams("ppo", env, path=file, filter="cbf")
    assert mine["n_epochs"] == 3 and mine["total_timesteps"] == 1_200_000  # both merged
    assert load_hyperparams("ppo", env, path=file, filter="invariance")["n_steps"] == 64
    with pytest.raises(ValueError, match="unknown filter 'cfb'"):
        load_hyperparams("ppo", env, filter="cfb")
    file.write_text('["safe_envs/SafePointMass-v0".filter.cfb]\nn_epochs = 3\n')
    with pytest.raises(ValueError, match=r"filter tables \['cfb'\]"):
        load_hyperparams("ppo", env, path=file)
    file.write_text('["safe_envs/SafePointMass-v0"]\nfilter = 3\n')
    with pytest.raises(ValueError, match="must hold tables named by filters"):
        load_hyperparams("ppo", env, path=file)
    file.write_text("[default.filter.cbf]\nn_epochs = 3\n")
    with pytest.raises(ValueError, match="not in \\[default\\]"):
        load_hyperparams("ppo", env, path=file)
