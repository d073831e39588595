"""SharedSafetyFilter's default priority communities follow the env's thesis experiments
(issue 18, the dual-arm split).

Sec. 5.3.3 runs the dual-arm crossing with static priorities c = (2, 1) and reads the
relative position deviation (5.13) against the weights w_l = 1/3, w_r = 2/3 of (5.6): both
arms share the pair constraint, so they are in one priority community. With a community per
priority value (the swarm's sec. 5.3.1-5.3.2: agents in different communities) the right arm
carried it alone, 0 : 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SharedSafetyFilter

PAIR = 12  # dual_arm_v0's pair row


def pair_only_weights(env, steps: int = 700, wanted: int = 20) -> list[list]:
    """``weight_share`` of (left, right) at the first ``wanted`` steps where the pair row is
    the filter's only active row, on the crossing at five times the thesis's speed."""
    base = env.unwrapped
    env.reset(seed=0)
    found = []
    for _ in range(steps):
        _, _, _, _, infos = env.step(base.input_to_action(base.nominal_inputs()))
        report = env.last_report
        if np.flatnonzero(report.active).tolist() == [PAIR]:
            found.append([infos[a]["safety"]["weight_share"] for a in ("left", "right")])
            assert [infos[a]["safety"]["community"] for a in ("left", "right")] in ([0, 0], [1, 0])
            if len(found) == wanted:
                break
    return found


@pytest.mark.parametrize("communities", ["default", None])
def test_dual_arm_shares_the_pair_by_the_weights_by_default(communities):
    """By default (``communities="default"``, the env's ``"shared"``) the static priorities
    (2, 1) split the pair row 1/3 : 2/3, as in sec. 5.3.3; ``communities=None`` still gives
    a community per priority value: the right arm carries the row alone."""
    base = dual_arm_v0.parallel_env(
        task="trajectory", time_scale=5.0, priorities=(2.0, 1.0), human=False
    )
    kwargs = {} if communities == "default" else {"communities": None}
    env = SharedSafetyFilter(base, record_time=False, **kwargs)
    try:
        weights = pair_only_weights(env)
    finally:
        env.close()
    assert len(weights) == 20
    expected = [1.0 / 3.0, 2.0 / 3.0] if communities == "default" else [None, 1.0]
    for w in weights:
        if communities == "default":
            np.testing.assert_allclose(w, expected, rtol=1e-12)
        else:
            assert w == expected


def test_swarm_keeps_a_community_per_priority_by_default():
    """swarm_v0 has no default: sec. 5.3.1's swap puts the agents in different communities,
    and the lower-priority one evades alone."""
    env = SharedSafetyFilter(
        swarm_v0.parallel_env(scenario="swap", priorities=(1.0, 2.0)), record_time=False
    )
    try:
        env.reset(seed=0)
        base = env.unwrapped
        _, _, _, _, infos = env.step(base.input_to_action(base.nominal_inputs()))
        assert [infos[a]["safety"]["community"] for a in base.possible_agents] == [0, 1]
    finally:
        env.close()


def test_an_unknown_community_name_is_named():
    env = swarm_v0.parallel_env(scenario="swap")
    try:
        with pytest.raises(ValueError, match="'default'"):
            SharedSafetyFilter(env, communities="separate")
    finally:
        env.close()
