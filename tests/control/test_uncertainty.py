"""Uncertainty descriptions of ch. 4: scenario counts, probability radii, sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safe_envs.control.uncertainty import (
    BallUncertainty,
    BoxUncertainty,
    GaussianUncertainty,
    RadialUncertainty,
    SampledUncertainty,
    scenario_count,
)

SAMPLES = 200_000


def coverage(model, p: float, seed: int = 0) -> float:
    """Share of samples inside the ball of radius ``model.radius(p)``."""
    draws = model.sample(np.random.default_rng(seed), SAMPLES)
    return float(np.mean(np.linalg.norm(draws, axis=1) <= model.radius(p)))


def binomial_margin(p: float) -> float:
    """Four standard deviations of a share estimated from SAMPLES draws."""
    return 4.0 * math.sqrt(p * (1.0 - p) / SAMPLES)


def test_scenario_count_matches_the_thesis():
    # Sec. 4.5.3: p = 0.9, beta = 0.1, m = 2 gives N_i = 87 conditions per constraint.
    assert scenario_count(0.9, 0.1, 2) == 87
    assert scenario_count(0.99, 0.1, 2) > scenario_count(0.9, 0.1, 2)
    assert scenario_count(0.9, 0.01, 2) > scenario_count(0.9, 0.1, 2)


@pytest.mark.parametrize(
    ("p", "beta", "m"), [(0.0, 0.1, 2), (1.0, 0.1, 2), (0.9, 0.0, 2), (0.9, 0.1, 0)]
)
def test_scenario_count_rejects_bad_arguments(p, beta, m):
    with pytest.raises(ValueError):
        scenario_count(p, beta, m)


@pytest.mark.parametrize("alpha", [1.0, 5.0])
@pytest.mark.parametrize("dim", [2, 3])
def test_radial_distribution_radius_holds_p(alpha, dim):
    """(4.33)-(4.34): the ball of radius p^alpha r_max holds the error with probability p."""
    model = RadialUncertainty(r_max=0.5, alpha=alpha, dim=dim)
    assert model.radius(0.9) == pytest.approx(0.9**alpha * 0.5)
    assert model.bound == 0.5
    assert abs(coverage(model, 0.9) - 0.9) <= binomial_margin(0.9)
    draws = model.sample(np.random.default_rng(1), 10_000)
    assert np.linalg.norm(draws, axis=1).max() <= 0.5 + 1e-12


@pytest.mark.parametrize(
    "covariance", [0.04 * np.eye(2), np.diag([0.01, 0.04]), [[0.02, 0.01], [0.01, 0.03]]]
)
def test_gaussian_radius_holds_at_least_p(covariance):
    model = GaussianUncertainty(covariance)
    got = coverage(model, 0.9)
    assert got >= 0.9 - binomial_margin(0.9)
    if np.allclose(covariance, covariance[0][0] * np.eye(2)):
        assert abs(got - 0.9) <= binomial_margin(0.9)  # exact for an isotropic Gaussian
    assert model.bound == math.inf and model.radius(1.0) == math.inf


def test_bounded_sets_sample_inside_and_bound_every_p():
    ball = BallUncertainty(0.3, dim=3)
    box = BoxUncertainty([0.1, 0.2])
    rng = np.random.default_rng(2)
    assert np.linalg.norm(ball.sample(rng, 5000), axis=1).max() <= 0.3 + 1e-12
    draws = box.sample(rng, 5000)
    assert (np.abs(draws) <= [0.1, 0.2]).all()
    assert box.bound == pytest.approx(math.hypot(0.1, 0.2))
    for p in (0.0, 0.5, 1.0):
        assert ball.radius(p) == 0.3 and box.radius(p) == box.bound
    # Uniform in the ball: half of the volume lies inside radius 0.3 * 0.5^(1/3).
    inside = np.linalg.norm(ball.sample(rng, SAMPLES), axis=1) <= 0.3 * 0.5 ** (1 / 3)
    assert abs(inside.mean() - 0.5) <= binomial_margin(0.5)


def test_sampled_uncertainty_uses_its_data():
    data = np.random.default_rng(3).normal(0.0, 0.1, (1000, 2))
    model = SampledUncertainty(data)
    norms = np.linalg.norm(data, axis=1)
    assert model.bound == norms.max()
    assert model.radius(0.9) == pytest.approx(np.quantile(norms, 0.9))
    resampled = model.sample(np.random.default_rng(4), 50)
    assert all((row == data).all(axis=1).any() for row in resampled)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: BallUncertainty(-1.0, 2), "radius"),
        (lambda: BoxUncertainty([0.1, np.nan]), "half_widths"),
        (lambda: RadialUncertainty(0.5, 0.0), "alpha"),
        (lambda: GaussianUncertainty([[1.0, 2.0], [2.0, 1.0]]), "semi-definite"),
        (lambda: GaussianUncertainty([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
        (lambda: SampledUncertainty(np.zeros((0, 2))), "data"),
        (lambda: RadialUncertainty(0.5, 1.0).radius(1.5), "p must"),
    ],
)
def test_bad_descriptions_are_named(build, match):
    with pytest.raises(ValueError, match=match):
        build()
