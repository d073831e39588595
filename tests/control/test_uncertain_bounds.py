"""Bounds (4.13) of uncertain constraint rows, scenario rows and satisfaction types (ch. 4).

The rows the library builds for a group whose geometry is translated by an unknown Delta are
checked against the rows of the primitive itself with its geometry actually translated by
sampled Delta (inside and on the ball ||Delta|| <= rho), linearized the ordinary way:

* containment: every sampled instance lies within the bounds (Lemma 4.1);
* tightness: for spheres the sampled extremes reach the bounds, so a needlessly loose bound
  fails (except b for order-2 kinematics with a relative velocity, see
  ``test_order_two_sphere_b_bound_is_valid_but_not_tight``);
* the bounds are never looser than the thesis's geometric bounds of sec. 4.5.2.

Tolerances: h, h', a compared at 1e-9 absolute plus 1e-9 relative to the rows' magnitude;
b at 1e-9 relative to |b| + ||e'||^2 / (||e|| - rho) (b grows like 1/distance).
"""

from __future__ import annotations

import numpy as np
import pytest
from uncertain_instances import shifted_sphere_rows

from safe_envs.control import (
    Box,
    ConstraintRows,
    ConstraintSet,
    GaussianUncertainty,
    HalfSpaces,
    Kinematics,
    RadialUncertainty,
    Spheres,
)
from safe_envs.control.satisfaction import (
    Bounded,
    Probabilistic,
    Robust,
    Scenario,
    Scenarios,
)
from safe_envs.control.uncertainty import BallUncertainty

TOL = 1e-9


# ----------------------------------------------------------------------------------------------
# helpers


def ball_offsets(rng, n: int, count: int, dim: int, radius) -> np.ndarray:
    """(n, count, dim) offsets: the first half on the sphere of ``radius``, the rest uniform
    inside (radius per constraint)."""
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (count,))
    directions = rng.normal(size=(n, count, dim))
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)
    lengths = np.ones((n, count, 1))
    half = n // 2
    lengths[half:] = rng.uniform(size=(n - half, count, 1)) ** (1.0 / dim)
    return directions * lengths * radius[None, :, None]


def random_kinematics(rng, dim: int, m: int, order: int, scale: float = 2.0) -> Kinematics:
    return Kinematics(
        rng.normal(size=dim) * scale,
        rng.normal(size=dim),
        rng.normal(size=(dim, m)),
        rng.normal(size=dim),
        order=order,
    )


def random_spheres(rng, dim: int, count: int, keep: str, group: str = "sphere") -> Spheres:
    return Spheres(
        rng.normal(size=(count, dim)) * 2.0,
        rng.uniform(0.2, 2.0, size=count),
        keep=keep,
        velocities=rng.normal(size=(count, dim)),
        accelerations=rng.normal(size=(count, dim)),
        group=group,
    )


def assert_within_bounds(rows: ConstraintRows, true, b_scale):
    """Every instance (derivatives, a, b) of ``true`` lies within ``rows.uncertainty``."""
    U = rows.uncertainty
    derivatives, a, b = true
    width = derivatives.shape[2]
    d_chain = derivatives - rows.derivatives[None, :, :width]
    chain_tol = TOL * (1.0 + np.abs(rows.derivatives[None, :, :width]))
    assert (d_chain >= U.derivative_min[None, :, :width] - chain_tol).all()
    assert (d_chain <= U.derivative_max[None, :, :width] + chain_tol).all()
    a_tol = TOL * (1.0 + np.abs(rows.a))
    assert (np.abs(a - rows.a[None]) <= U.a_abs_max[None] + a_tol).all()
    d_b = b - rows.b[None]
    b_tol = TOL * (1.0 + b_scale)
    assert (d_b >= U.b_min[None] - b_tol).all()
    assert (d_b <= U.b_max[None] + b_tol).all()


def sphere_b_scale(kin: Kinematics, spheres: Spheres, radius, rows) -> np.ndarray:
    e = kin.position - spheres.centers
    distance = np.linalg.norm(e, axis=1)
    if kin.order == 1:
        return np.abs(rows.b)
    speed2 = np.sum((kin.velocity - spheres.velocities) ** 2, axis=1)
    return np.abs(rows.b) + speed2 / np.maximum(distance - radius, 1e-12)


# ----------------------------------------------------------------------------------------------
# containment


@pytest.mark.parametrize("keep", ["out", "in"])
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("seed", range(4))
def test_sphere_bounds_contain_every_translated_instance(keep, order, seed):
    """Lemma 4.1 for spheres: for random states, input maps A (d x m), drifts and moving
    centres, the true rows of every sampled centre c_bar + Delta with ||Delta|| <= rho lie
    within the bounds. Radii from 5% of the distance up to beyond it (the centre may then
    reach p, so any direction is possible)."""
    rng = np.random.default_rng(100 * seed + 10 * order + (keep == "in"))
    for _ in range(12):
        dim = int(rng.choice([2, 3]))
        m = int(rng.integers(1, 5))
        count = int(rng.integers(1, 4))
        kin = random_kinematics(rng, dim, m, order)
        spheres = random_spheres(rng, dim, count, keep, group="obstacle")
        distance = np.linalg.norm(kin.position - spheres.centers, axis=1)
        radius = rng.uniform(0.05, 1.3, size=count) * distance
        rows = ConstraintSet([spheres]).linearize(kin, {"obstacle": Bounded(radius)})
        assert rows.uncertainty is not None
        assert (rows.groups == "obstacle").all()
        # the nominal rows are the ordinary ones
        plain = spheres.linearize(kin)
        np.testing.assert_array_equal(rows.derivatives, plain.derivatives)
        np.testing.assert_array_equal(rows.a, plain.a)
        np.testing.assert_array_equal(rows.b, plain.b)
        offsets = ball_offsets(rng, 400, count, dim, radius)
        true = shifted_sphere_rows(kin, spheres, offsets)
        assert_within_bounds(rows, true, sphere_b_scale(kin, spheres, radius, rows))


@pytest.mark.parametrize("order", [1, 2])
def test_half_space_and_box_bounds_contain_every_translated_instance(order):
    """h = N (p - Delta) - o: |Delta_h_i| <= rho ||N_i|| (attained for Delta along N_i),
    h', a and b do not change."""
    rng = np.random.default_rng(5 + order)
    for _ in range(20):
        dim = int(rng.choice([2, 3]))
        m = int(rng.integers(1, 5))
        kin = random_kinematics(rng, dim, m, order)
        count = int(rng.integers(1, 5))
        normals = rng.normal(size=(count, dim)) * rng.uniform(0.2, 3.0, size=(count, 1))
        offsets = rng.normal(size=count)
        lower = -rng.uniform(0.5, 2.0, size=dim)
        box = Box(lower, lower + rng.uniform(0.5, 3.0, size=dim), group="room")
        planes = HalfSpaces(normals, offsets, group="planes")
        radius = rng.uniform(0.0, 0.5)
        for con in (planes, box):
            rows = ConstraintSet([con]).linearize(kin, {con.group: Bounded(radius)})
            U = rows.uncertainty
            spread = radius * np.linalg.norm(con.normals, axis=1)
            np.testing.assert_allclose(U.derivative_max[:, 0], spread, rtol=1e-12)
            np.testing.assert_allclose(U.derivative_min[:, 0], -spread, rtol=1e-12)
            assert not U.derivative_max[:, 1:].any() and not U.derivative_min[:, 1:].any()
            assert not U.a_abs_max.any() and not U.b_min.any() and not U.b_max.any()
            # the extreme translations, along +-N_i, and random ones inside and on the ball
            unit = con.normals / np.linalg.norm(con.normals, axis=1, keepdims=True)
            samples = np.concatenate(
                (
                    (radius * unit)[None],
                    (-radius * unit)[None],
                    ball_offsets(rng, 200, con.count, dim, radius),
                )
            )
            h_true = np.stack(
                [
                    HalfSpaces(
                        con.normals,
                        con.offsets + np.einsum("id,id->i", con.normals, delta),
                    )
                    .linearize(kin)
                    .derivatives
                    for delta in samples
                ]
            )
            a_true = np.broadcast_to(rows.a, (len(samples), *rows.a.shape))
            b_true = np.broadcast_to(rows.b, (len(samples), *rows.b.shape))
            assert_within_bounds(rows, (h_true, a_true, b_true), np.abs(rows.b))
            # tight: the translations along +-N_i reach the bounds
            np.testing.assert_allclose(h_true[0, :, 0] - rows.h, -spread, atol=1e-12)
            np.testing.assert_allclose(h_true[1, :, 0] - rows.h, spread, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# tightness


def _sampled_extremes(rows, true):
    derivatives, a, b = true
    width = derivatives.shape[2]
    d_chain = derivatives - rows.derivatives[None, :, :width]
    return (
        d_chain.max(axis=0),
        d_chain.min(axis=0),
        np.abs(a - rows.a[None]).max(axis=0),
        (b - rows.b[None]).max(axis=0),
        (b - rows.b[None]).min(axis=0),
    )


def _reaches(sampled, bound, scale, share=0.95):
    """Sampled extreme reaches ``share`` of the bound wherever the bound is not negligible."""
    significant = np.abs(bound) > 1e-6 * (1.0 + scale)
    return bool((np.abs(sampled[significant]) >= share * np.abs(bound[significant])).all())


@pytest.mark.parametrize("keep", ["out", "in"])
@pytest.mark.parametrize("order", [1, 2])
def test_sphere_bounds_are_reached_by_sampled_translations(keep, order):
    """The exact cone bounds: the extremes of Delta_h, Delta_h', |Delta_a_j| (and Delta_b
    for order 1, where b is a pure cone projection) over 4000 sampled translations reach at
    least 95% of the bounds, for every row of every state (rho < distance)."""
    rng = np.random.default_rng(31 + order + 2 * (keep == "in"))
    for _ in range(10):
        dim = int(rng.choice([2, 3]))
        m = int(rng.integers(1, 4))
        count = 2
        kin = random_kinematics(rng, dim, m, order)
        spheres = random_spheres(rng, dim, count, keep, group="s")
        distance = np.linalg.norm(kin.position - spheres.centers, axis=1)
        radius = rng.uniform(0.05, 0.8, size=count) * distance
        rows = ConstraintSet([spheres]).linearize(kin, {"s": Bounded(radius)})
        U = rows.uncertainty
        true = shifted_sphere_rows(kin, spheres, ball_offsets(rng, 4000, count, dim, radius))
        high, low, a_abs, b_high, b_low = _sampled_extremes(rows, true)
        scale = np.abs(rows.derivatives).max() + 1.0
        assert _reaches(high, U.derivative_max[:, :order], scale)
        assert _reaches(low, U.derivative_min[:, :order], scale)
        assert _reaches(a_abs, U.a_abs_max, np.abs(rows.a).max())
        if order == 1:
            assert _reaches(b_high, U.b_max, np.abs(rows.b).max())
            assert _reaches(b_low, U.b_min, np.abs(rows.b).max())
        # |Delta_h| reaches rho itself (Delta along -+ n_bar)
        np.testing.assert_allclose(U.derivative_max[:, 0], radius)
        np.testing.assert_allclose(U.derivative_min[:, 0], -radius)


@pytest.mark.parametrize("keep", ["out", "in"])
def test_order_two_sphere_b_bound_is_tight_without_relative_velocity(keep):
    """With p' = c' the quadratic term of b vanishes and b = -sign n.(c_drift - c''): its
    bounds are the exact cone range, reached by the sampled translations."""
    rng = np.random.default_rng(77 + (keep == "in"))
    for _ in range(10):
        dim = int(rng.choice([2, 3]))
        m = int(rng.integers(1, 4))
        spheres = random_spheres(rng, dim, 1, keep, group="s")
        kin = Kinematics(
            rng.normal(size=dim) * 2.0,
            spheres.velocities[0],
            rng.normal(size=(dim, m)),
            rng.normal(size=dim),
        )
        distance = np.linalg.norm(kin.position - spheres.centers, axis=1)
        radius = rng.uniform(0.05, 0.8) * distance
        rows = ConstraintSet([spheres]).linearize(kin, {"s": Bounded(radius)})
        U = rows.uncertainty
        true = shifted_sphere_rows(kin, spheres, ball_offsets(rng, 4000, 1, dim, radius))
        assert_within_bounds(rows, true, np.abs(rows.b))
        _, _, _, b_high, b_low = _sampled_extremes(rows, true)
        assert _reaches(b_high, U.b_max, np.abs(rows.b).max())
        assert _reaches(b_low, U.b_min, np.abs(rows.b).max())


def test_order_two_sphere_b_bound_shrinks_to_zero_with_rho():
    """The term -||e'_perp||^2 / ||e|| is bounded through the cone range of n.e' and the
    range of ||e||, so an exactly known centre (Bounded(0)) gives zero bounds, and the
    bounds grow continuously with rho."""
    kin = Kinematics([0.0, 0.0], [1.0, 0.3], np.eye(2), np.zeros(2))
    spheres = Spheres([[3.0, 0.0]], 1.0, velocities=[[0.1, 0.0]], group="s")
    rows = ConstraintSet([spheres]).linearize(kin, {"s": Bounded(0.0)})
    U = rows.uncertainty
    for name in ("derivative_min", "derivative_max", "a_abs_max", "b_min", "b_max"):
        assert np.abs(getattr(U, name)).max() == pytest.approx(0.0, abs=1e-12), name
    widths = []
    for rho in (1e-3, 1e-2, 1e-1):
        U = ConstraintSet([spheres]).linearize(kin, {"s": Bounded(rho)}).uncertainty
        widths.append(U.b_max[0] - U.b_min[0])
    assert 0 < widths[0] < widths[1] < widths[2] < 1.0
    assert widths[0] < 2e-2 * widths[2] * 10  # roughly linear in rho


# ----------------------------------------------------------------------------------------------
# comparison with the thesis, sec. 4.5.2


def test_bounds_never_looser_than_the_thesis_bounds():
    """A = I in 2-D, drift 0, keep out, rho < ||p - c_bar||: with phi_max = asin(rho / d),

    * |Delta_a_k| <= sqrt(2 (1 - cos phi_max));
    * |Delta_h'| <= sqrt(2 (1 - cos phi_max)) ||p' - c_bar'||;
    * Delta_b <= ||c_bar''|| + 2 ||p' - c_bar'||^2 / (d - rho) - b_bar.
    """
    rng = np.random.default_rng(2024)
    for _ in range(300):
        kin = Kinematics(rng.normal(size=2) * 3.0, rng.normal(size=2) * 2.0, np.eye(2))
        spheres = Spheres(
            rng.normal(size=(2, 2)) * 3.0,
            1.0,
            velocities=rng.normal(size=(2, 2)),
            accelerations=rng.normal(size=(2, 2)),
            group="s",
        )
        e = kin.position - spheres.centers
        de = kin.velocity - spheres.velocities
        d = np.linalg.norm(e, axis=1)
        radius = rng.uniform(0.0, 0.99) * d
        rows = ConstraintSet([spheres]).linearize(kin, {"s": Bounded(radius)})
        U = rows.uncertainty
        chord = np.sqrt(2.0 * (1.0 - np.cos(np.arcsin(radius / d))))
        assert (U.a_abs_max <= chord[:, None] * (1 + 1e-12) + 1e-15).all()
        speed = np.linalg.norm(de, axis=1)
        assert (U.derivative_max[:, 1] <= chord * speed * (1 + 1e-12) + 1e-15).all()
        assert (-U.derivative_min[:, 1] <= chord * speed * (1 + 1e-12) + 1e-15).all()
        thesis_b = (
            np.linalg.norm(spheres.accelerations, axis=1) + 2.0 * speed**2 / (d - radius) - rows.b
        )
        assert (U.b_max <= thesis_b + 1e-12 * (1 + np.abs(thesis_b))).all()
        # |Delta_h| <= rho, as in the thesis
        assert (U.derivative_max[:, 0] <= radius + 1e-15).all()
        assert (-U.derivative_min[:, 0] <= radius + 1e-15).all()


def test_a_bound_equals_the_thesis_bound_in_the_worst_direction():
    """When the chord between n_bar and the cone edge is along axis 1 (n_bar at phi_max / 2
    from axis 2), |Delta_a_1|^max equals the thesis's sqrt(2 (1 - cos phi_max))."""
    d, radius = 2.0, 0.6
    phi = np.arcsin(radius / d)
    direction = np.array([np.sin(phi / 2), np.cos(phi / 2)])
    kin = Kinematics(d * direction, [0.0, 0.0], np.eye(2))
    rows = ConstraintSet([Spheres([[0.0, 0.0]], 1.0, group="s")]).linearize(
        kin, {"s": Bounded(radius)}
    )
    assert rows.uncertainty.a_abs_max[0, 0] == pytest.approx(np.sqrt(2 * (1 - np.cos(phi))))


# ----------------------------------------------------------------------------------------------
# scenario rows


@pytest.mark.parametrize("order", [1, 2])
def test_scenario_rows_are_the_rows_of_the_translated_primitives(order):
    """Row s * count + i is scenario s of constraint i (4.26): for Spheres (both keeps),
    HalfSpaces and Box equal to linearizing the primitive with its geometry translated by
    Delta_s."""
    rng = np.random.default_rng(9 + order)
    dim, m, n = 3, 2, 7
    kin = random_kinematics(rng, dim, m, order)
    primitives = [
        random_spheres(rng, dim, 3, "out", group="out"),
        random_spheres(rng, dim, 2, "in", group="in"),
        HalfSpaces(rng.normal(size=(2, dim)), rng.normal(size=2), group="planes"),
        Box([-1.0, -2.0, -np.inf], [1.0, 2.0, 3.0], group="box"),
    ]
    for con in primitives:
        offsets = rng.normal(size=(n, con.count, dim)) * 0.3
        rows = ConstraintSet([con]).linearize(kin, {con.group: Scenarios(offsets)})
        assert rows.count == n * con.count
        assert rows.uncertainty is None  # each scenario is a row of its own
        assert (rows.groups == con.group).all()
        assert (rows.relative_degree == order).all()
        for s in range(n):
            if isinstance(con, Spheres):
                shifted = Spheres(
                    con.centers + offsets[s],
                    con.radii,
                    keep=con.keep,
                    velocities=con.velocities,
                    accelerations=con.accelerations,
                )
            else:
                shifted = HalfSpaces(
                    con.normals, con.offsets + np.einsum("id,id->i", con.normals, offsets[s])
                )
            expected = shifted.linearize(kin)
            block = slice(s * con.count, (s + 1) * con.count)
            np.testing.assert_allclose(rows.derivatives[block], expected.derivatives, atol=1e-12)
            np.testing.assert_allclose(rows.a[block], expected.a, atol=1e-12)
            np.testing.assert_allclose(rows.b[block], expected.b, atol=1e-12, rtol=1e-12)


def test_scenario_offsets_with_bad_shapes_raise_naming_the_group():
    kin = Kinematics([0.0, 0.0], [0.0, 0.0], np.eye(2))
    spheres = Spheres([[3.0, 0.0], [0.0, 3.0]], 1.0, group="hands")
    planes = HalfSpaces([[1.0, 0.0]], [2.0], group="table")
    cset = ConstraintSet([spheres, planes])
    for bad in (np.zeros((4, 3, 2)), np.zeros((4, 2, 3)), np.zeros((4, 1, 2))):
        with pytest.raises(ValueError, match="hands"):
            cset.linearize(kin, {"hands": Scenarios(bad)})
    with pytest.raises(ValueError, match="table"):
        cset.linearize(kin, {"table": Scenarios(np.zeros((4, 2, 2)))})
    for bad in (np.zeros((4, 2)), np.zeros((0, 2, 2)), np.full((1, 2, 2), np.nan)):
        with pytest.raises(ValueError, match="offsets"):
            Scenarios(bad)
    with pytest.raises(ValueError, match="radius"):
        cset.linearize(kin, {"hands": Bounded([0.1, 0.2, 0.3])})
    for bad in (-0.1, np.inf, np.nan):
        with pytest.raises(ValueError, match="radius"):
            Bounded(bad)


# ----------------------------------------------------------------------------------------------
# mixed sets


def test_mixed_set_stacks_exact_bounded_and_scenario_groups():
    """Box (exact) + Spheres (Bounded) + Spheres (Scenarios) -> one ConstraintRows with the
    groups in order, each block equal to its own linearization, and uncertainty bounds that
    are zero on the exact and on the scenario rows."""
    rng = np.random.default_rng(3)
    kin = Kinematics([0.5, -0.2], [0.3, 0.4], rng.normal(size=(2, 3)), rng.normal(size=2))
    box = Box([-5.0, -5.0], [5.0, 5.0], group="room")
    near = random_spheres(rng, 2, 2, "out", group="near")
    sampled = random_spheres(rng, 2, 1, "out", group="sampled")
    offsets = rng.normal(size=(5, 1, 2)) * 0.1
    cset = ConstraintSet([box, near, sampled])
    rows = cset.linearize(kin, {"near": Bounded(0.2), "sampled": Scenarios(offsets)})
    assert rows.count == 4 + 2 + 5
    assert rows.input_dim == 3
    assert list(rows.groups) == ["room"] * 4 + ["near"] * 2 + ["sampled"] * 5
    np.testing.assert_array_equal(rows.relative_degree, 2)

    exact = box.linearize(kin)
    bounded = ConstraintSet([near]).linearize(kin, {"near": Bounded(0.2)})
    scenarios = ConstraintSet([sampled]).linearize(kin, {"sampled": Scenarios(offsets)})
    for block, part in ((slice(0, 4), exact), (slice(4, 6), bounded), (slice(6, 11), scenarios)):
        np.testing.assert_array_equal(rows.derivatives[block], part.derivatives)
        np.testing.assert_array_equal(rows.a[block], part.a)
        np.testing.assert_array_equal(rows.b[block], part.b)

    U = rows.uncertainty
    assert U.derivative_min.shape == (11, 2) and U.a_abs_max.shape == (11, 3)
    zero = np.r_[0:4, 6:11]
    for values in (U.derivative_min, U.derivative_max, U.a_abs_max):
        assert not values[zero].any()
    assert not U.b_min[zero].any() and not U.b_max[zero].any()
    np.testing.assert_array_equal(U.derivative_max[4:6], bounded.uncertainty.derivative_max)
    np.testing.assert_array_equal(U.derivative_min[4:6], bounded.uncertainty.derivative_min)
    np.testing.assert_array_equal(U.a_abs_max[4:6], bounded.uncertainty.a_abs_max)
    np.testing.assert_array_equal(U.b_min[4:6], bounded.uncertainty.b_min)
    np.testing.assert_array_equal(U.b_max[4:6], bounded.uncertainty.b_max)
    assert (U.derivative_max[4:6, 0] > 0).all()

    # without uncertain groups the ordinary rows come back, with no bounds
    plain = cset.linearize(kin)
    assert plain.uncertainty is None and plain.count == 7

    with pytest.raises(ValueError, match="hand"):
        cset.linearize(kin, {"hand": Bounded(0.1)})
    with pytest.raises(ValueError, match="Bounded or Scenarios"):
        cset.linearize(kin, {"near": 0.1})


def test_mixed_set_on_two_kinematics():
    """Uncertain groups work with named kinematics: a joint box (exact) and an uncertain
    end-effector sphere."""
    joints = Kinematics([0.1, 0.2, 0.3], [0.0, 0.0, 0.0], np.eye(3))
    ee = Kinematics([1.0, 0.0], [0.5, 0.0], np.ones((2, 3)))
    cset = ConstraintSet(
        [(Box(-np.ones(3), np.ones(3), group="joints"), "q"), (Spheres([[3, 0]], 1.0), "ee")]
    )
    rows = cset.linearize({"q": joints, "ee": ee}, {"sphere": Bounded(0.3)})
    assert rows.count == 7
    assert not rows.uncertainty.derivative_max[:6].any()
    assert rows.uncertainty.derivative_max[6, 0] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="kinematics"):
        cset.linearize({"q": joints}, {"sphere": Bounded(0.3)})


# ----------------------------------------------------------------------------------------------
# satisfaction types


def test_robust_needs_a_bounded_model():
    model = GaussianUncertainty(0.01 * np.eye(2))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"Probabilistic|Scenario"):
        Robust().rows(model, 2, 2, rng)
    spec = Robust().rows(BallUncertainty(0.4, 2), 2, 2, rng)
    assert isinstance(spec, Bounded)
    np.testing.assert_array_equal(spec.radii(2), [0.4, 0.4])


def test_probabilistic_radius_of_the_radial_model():
    """(4.34): r_pr = p^alpha r_max with p = 0.9, alpha = 5, r_max = 0.5."""
    spec = Probabilistic(0.9).rows(RadialUncertainty(0.5, 5), 2, 2, np.random.default_rng(0))
    assert isinstance(spec, Bounded)
    assert float(spec.radius) == pytest.approx(0.9**5 * 0.5, rel=1e-12)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError):
            Probabilistic(bad)


def test_scenario_count_and_reproducible_draws():
    """N_i = 87 for p = 0.9, beta = 0.1, m = 2 (sec. 4.5.3); draws repeat for the same seed
    and are shaped (N, count, dim)."""
    assert Scenario(0.9, 0.1).sample_count(2) == 87
    assert Scenario(0.9, 0.1, count=10).sample_count(2) == 10
    model = RadialUncertainty(0.5, 1)
    spec = Scenario(0.9, 0.1)
    first = spec.rows(model, 2, 2, np.random.default_rng(42))
    again = spec.rows(model, 2, 2, np.random.default_rng(42))
    other = spec.rows(model, 2, 2, np.random.default_rng(43))
    assert isinstance(first, Scenarios)
    assert first.offsets.shape == (87, 2, 2)
    np.testing.assert_array_equal(first.offsets, again.offsets)
    assert not np.array_equal(first.offsets, other.offsets)
    assert np.linalg.norm(first.offsets, axis=2).max() <= 0.5 + 1e-12
    for bad in ({"p": 1.0}, {"beta": 0.0}, {"count": 0}, {"count": 2.5}):
        with pytest.raises(ValueError):
            Scenario(**bad)


def test_scenario_draws_linearize_into_rows():
    """The drawn scenarios plug straight into ConstraintSet.linearize."""
    kin = Kinematics([0.0, 0.0], [1.0, 0.0], np.eye(2))
    spheres = Spheres([[3.0, 0.0], [0.0, 3.0]], 1.0, group="s")
    spec = Scenario(0.9, 0.1).rows(RadialUncertainty(0.5, 5), 2, 2, np.random.default_rng(1))
    rows = ConstraintSet([spheres]).linearize(kin, {"s": spec})
    assert rows.count == 2 * 87
    assert np.isfinite(rows.derivatives).all() and np.isfinite(rows.b).all()
