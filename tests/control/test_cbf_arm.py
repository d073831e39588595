"""CBF-based control (sec. 3.3) on the arm setup of sec. 3.4 / Table 3.3, in simulation.

The preceding control loop of Fig. 3.11: a 10 kg virtual mass M_p p'' = tau (3.82) driven by
the impedance law (3.75) with the misprint corrected (reference vs. desired),
tau_no = f_ext + M_p p''_ref + D_p (p'_ref - p') + K_p (p_ref - p), K_p = 200 N/m (CBF),
D_p = 80 Ns/m, filtered by (3.74) with the CBF (3.72) at T_A = 1 ms (zero-order hold).

1. Static box constraints (3.76)-(3.77), mu = 10, zeta_a = 100, zeta_b = 10: the reference
   moves 5 cm beyond a bound (or a corner) and an external force pushes the same way.
2. Dynamic sphere (3.83), radius 0.25 m, mu = 10, zeta_a = zeta_b = 1: the static reference
   p_ref = [0.635, 0.133, -0.441] m of Table 3.3 while the sphere centre approaches it to
   0.1 m (so p_ref lies 0.15 m deep inside the sphere), holds, and retreats.

Expected (Theorems 3.6, 3.7 and the text of sec. 3.4.3): y_B = -h > 0 throughout, the point
"stops at a small distance" from the bound, and it violates the constraint without the filter.

Measured (inter-sample minima included): box min y_B 1.40e-4 .. 1.65e-4 m (the point settles
there and stays), sphere min y_B 3.3e-3 .. 3.4e-3 m; without the filter -0.15 m (corner
-0.125 m). In sampled time the CBF input is not smooth at the bound: a_B of (3.72) vanishes
whenever y_B' = 0, so a step that starts at rest relative to the bound gets the nominal input
unconstrained. The box runs settle into a period-2 cycle of about +-30 N (y_B' alternating
+-1.5 mm/s); the sphere run shows isolated one-step input spikes of ~190 N, and its minimum
moves by ~1e-4 m under 1e-15 perturbations of the data, hence the wide bands asserted below.
Safety is not affected.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.control import Box, ConstraintSet, CorrectiveControl, Spheres
from safe_envs.models import CartesianMass

T_A = 1e-3
MASS, STIFFNESS, DAMPING = 10.0, 200.0, 80.0  # Table 3.3 (CBF)
ETA_MIN = np.array([0.57, 0.13, -0.50])
ETA_MAX = np.array([0.70, 0.40, -0.35])
BOX_CENTRE = 0.5 * (ETA_MIN + ETA_MAX)
P_DES = np.array([0.635, 0.133, -0.441])  # static reference (dynamic constraint)


def cosine_blend(t: float, t0: float, t1: float) -> tuple[float, float, float]:
    """s(t) rising smoothly from 0 at t0 to 1 at t1, with exact s' and s''."""
    if t <= t0:
        return 0.0, 0.0, 0.0
    if t >= t1:
        return 1.0, 0.0, 0.0
    w = np.pi / (t1 - t0)
    phase = w * (t - t0)
    return 0.5 - 0.5 * np.cos(phase), 0.5 * w * np.sin(phase), 0.5 * w * w * np.cos(phase)


def impedance(f_ext, p_ref, v_ref, a_ref, p, v) -> np.ndarray:
    """(3.75), reference vs. desired (see the misprint note in shared/reference/README.md)."""
    return f_ext + MASS * a_ref + DAMPING * (v_ref - v) + STIFFNESS * (p_ref - p)


def interval_minimum(y, dy, ddy, dt: float) -> np.ndarray:
    """Exact min over [0, dt] of y + dy s + ddy s^2 / 2 (half-spaces on a point mass)."""
    end = y + dy * dt + 0.5 * ddy * dt * dt
    low = np.minimum(y, end)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = (dy < 0) & (ddy > 0) & (-dy / ddy < dt)
        apex = np.where(inside, y - dy * dy / (2.0 * ddy), np.inf)
    return np.minimum(low, apex)


def run_box(target, force, filtered: bool = True, duration: float = 4.0) -> dict:
    """Reference from the box centre to ``target`` over [0, 1] s, force ramped in on [1.5, 2]."""
    plant = CartesianMass(MASS, dim=3)
    constraints = ConstraintSet([Box(ETA_MIN, ETA_MAX, group="workspace")])
    control = CorrectiveControl(3, method="cbf", mu=10.0, zeta_a=100.0, zeta_b=10.0)
    x = np.concatenate((BOX_CENTRE, np.zeros(3)))
    shift = np.asarray(target, dtype=float) - BOX_CENTRE
    min_y = np.inf
    outside = infeasible = 0
    for k in range(round(duration / T_A)):
        t = k * T_A
        s, ds, dds = cosine_blend(t, 0.0, 1.0)
        f_ext = cosine_blend(t, 1.5, 2.0)[0] * np.asarray(force, dtype=float)
        p, v = x[:3], x[3:]
        u = impedance(f_ext, BOX_CENTRE + s * shift, ds * shift, dds * shift, p, v)
        rows = constraints.linearize(plant.kinematics(x))
        if filtered:
            u, report = control.filter(u, rows)
            outside += bool(report.outside.any())
            infeasible += not report.feasible
        # y_B = -h is a parabola over each step (constant a, b): take its exact minimum.
        y_min = interval_minimum(-rows.h, -rows.derivatives[:, 1], -(rows.a @ u + rows.b), T_A)
        min_y = min(min_y, float(y_min.min()))
        x = plant.step(x, u, T_A)
    return {"min_y": min_y, "final": x[:3], "outside": outside, "infeasible": infeasible}


def _box_case(index: int, upper: bool):
    target, force = BOX_CENTRE.copy(), np.zeros(3)
    target[index] = ETA_MAX[index] + 0.05 if upper else ETA_MIN[index] - 0.05
    force[index] = 20.0 if upper else -20.0
    return target, force


BOX_CASES = {
    f"{'max' if upper else 'min'}_p{index + 1}": _box_case(index, upper)
    for index in range(3)
    for upper in (False, True)
}
# Three bounds at once: the reference beyond the corner (p1 max, p2 min, p3 max).
BOX_CASES["corner"] = (
    np.array([ETA_MAX[0] + 0.05, ETA_MIN[1] - 0.05, ETA_MAX[2] + 0.05]),
    np.array([15.0, -15.0, 15.0]),
)


@pytest.mark.parametrize("case", sorted(BOX_CASES))
def test_cbf_keeps_the_point_inside_the_box(case):
    target, force = BOX_CASES[case]
    result = run_box(target, force)
    assert result["outside"] == 0 and result["infeasible"] == 0
    # Strictly inside, inter-sample minimum included; measured 1.40e-4 .. 1.65e-4 m.
    assert result["min_y"] > 5e-5
    # ... and it does get close ("stops at a small distance", sec. 3.4.3).
    assert result["min_y"] < 1e-3
    assert (result["final"] > ETA_MIN).all() and (result["final"] < ETA_MAX).all()


@pytest.mark.parametrize("case", ["max_p1", "min_p2", "corner"])
def test_box_is_violated_without_the_filter(case):
    target, force = BOX_CASES[case]
    # Reference 5 cm out plus f_ext / K_p = 7.5 .. 10 cm: measured min y_B -0.150 / -0.125 m.
    assert run_box(target, force, filtered=False)["min_y"] < -0.1


SPHERE_RADIUS = 0.25
APPROACH = np.array([1.0, 0.5, -0.3]) / np.linalg.norm([1.0, 0.5, -0.3])


def sphere_centre(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre eta(t) = p_des + d(t) n: d from 0.7 m to 0.1 m on [0.5, 3] s, held, back to
    0.7 m on [4.5, 6.5] s; returns eta, eta' and eta'' (exact)."""
    s1, ds1, dds1 = cosine_blend(t, 0.5, 3.0)
    s2, ds2, dds2 = cosine_blend(t, 4.5, 6.5)
    d = 0.7 - 0.6 * s1 + 0.6 * s2
    dd = -0.6 * ds1 + 0.6 * ds2
    ddd = -0.6 * dds1 + 0.6 * dds2
    return P_DES + d * APPROACH, dd * APPROACH, ddd * APPROACH


def run_sphere(filtered: bool = True, duration: float = 8.0, substeps: int = 10) -> dict:
    plant = CartesianMass(MASS, dim=3)
    hand = Spheres([sphere_centre(0.0)[0]], radii=SPHERE_RADIUS, group="hand")
    constraints = ConstraintSet([hand])
    control = CorrectiveControl(3, method="cbf", mu=10.0, zeta_a=1.0, zeta_b=1.0)
    x = np.concatenate((P_DES, np.zeros(3)))
    zero = np.zeros(3)
    tau = np.linspace(0.0, T_A, substeps + 1)[:, None]
    min_y, max_deviation = np.inf, 0.0
    outside = infeasible = 0
    for k in range(round(duration / T_A)):
        t = k * T_A
        hand.move(*(c[None, :] for c in sphere_centre(t)))
        p, v = x[:3], x[3:]
        u = impedance(zero, P_DES, zero, zero, p, v)
        if filtered:
            u, report = control.filter(u, constraints.linearize(plant.kinematics(x)))
            outside += bool(report.outside.any())
            infeasible += not report.feasible
        # y_B = ||p - eta|| - r on a grid inside the step (exact p(s) under the ZOH input).
        path = p + v * tau + 0.5 * tau**2 * (u / MASS)
        centres = np.array([sphere_centre(t + s)[0] for s in tau[:, 0]])
        min_y = min(min_y, float((np.linalg.norm(path - centres, axis=1) - SPHERE_RADIUS).min()))
        max_deviation = max(max_deviation, float(np.linalg.norm(p - P_DES)))
        x = plant.step(x, u, T_A)
    return {
        "min_y": min_y,
        "max_deviation": max_deviation,
        "final_deviation": float(np.linalg.norm(x[:3] - P_DES)),
        "outside": outside,
        "infeasible": infeasible,
    }


def test_cbf_evades_the_approaching_sphere():
    result = run_sphere()
    assert result["outside"] == 0 and result["infeasible"] == 0
    # Measured min y_B = 3.3e-3 .. 3.4e-3 m: strictly outside, stopping short of the surface.
    assert result["min_y"] > 1e-3
    assert result["min_y"] < 1e-2
    # The point had to give way (the centre comes within 0.1 m of p_des: at least 0.15 m)
    # and returns to p_des once the sphere has left (measured 0.155 m and 4e-7 m).
    assert result["max_deviation"] > 0.15
    assert result["final_deviation"] < 1e-3


def test_sphere_is_violated_without_the_filter():
    # The point stays at p_des, 0.1 m from the centre: y_B = 0.1 - 0.25 m.
    result = run_sphere(filtered=False, substeps=1)
    assert result["min_y"] == pytest.approx(-0.15, abs=1e-9)
