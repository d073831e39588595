"""The numerical example of thesis sec. 4.5: two moving spheres with uncertain centres.

A disc of radius r_x with double-integrator dynamics p'' = u (state [p, p'], m = 2) tracks
p_des from p_0 to p_f with the PD law u_no = p_des'' + K_P (p_des - p) + K_D (p_des' - p')
among two moving discs h_i = (r_x + r_i) - ||p - c_i|| (4.29). The true centres are
c_i = c_bar_i + Delta_c_i (4.30) with a constant error of the radial distribution
(4.31)-(4.33); the filter is told c_bar_i (and its derivatives) and the uncertainty model.
All trajectories are the cubic splines of sec. 4.5.3; parameters are Table 4.1's.

Because the filter sees only c_bar and the model, the closed loop of a robust or
probabilistic controller is the same for every true error: one simulation, evaluated against
any number of random constraint trajectories (draws of Delta_c). A scenario controller
depends on its scenario set: one simulation per set. :func:`run_case` is the one runner
function that a sweep maps over cases (processes here; a distributed engine later).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..control import (
    ConstraintSet,
    CorrectiveControl,
    Kinematics,
    RadialUncertainty,
    Spheres,
)
from ..control.corrective import Method
from ..control.satisfaction import Bounded, Probabilistic, Robust, Scenario, Scenarios

SATISFACTIONS = ("nominal", "exact", "robust", "probabilistic", "scenario")
#: h_i or Phi_i above this counts as positive (a violation) in the tables: round-off, the
#: largest value the exactly informed filter reaches (2.3e-10 m at Table 4.1's parameters)
POSITIVE = 1e-9


@dataclass(frozen=True)
class Parameters:
    """Table 4.1."""

    step: float = 1e-3  # T_A [s]
    duration: float = 50.0  # t_end [s]
    stiffness: float = 100.0  # K_P [1/s^2]
    damping: float = 20.0  # K_D [1/s]
    robot_radius: float = 1.0  # r_x [m]
    start: tuple[float, float] = (0.0, 0.0)
    goal: tuple[float, float] = (10.0, 10.0)
    radii: tuple[float, float] = (1.0, 1.0)
    centre_starts: tuple[tuple[float, float], ...] = ((5.0, -1.0), (10.0, 2.0))
    centre_goals: tuple[tuple[float, float], ...] = ((0.0, 10.0), (6.0, 10.0))
    motion_duration: float = 40.0  # t_T [s]
    r_max: float = 0.5  # [m]
    gamma: float = -50.0  # [1/s^2]
    p: float = 0.9
    beta: float = 0.1
    mu: float = 10.0  # CBF only (not in Table 4.1; Table 3.3's value)
    zeta: float = 1.0  # CBF only (Table 3.3)


def spline(
    q0: ArrayLike, qf: ArrayLike, t: ArrayLike, t_T: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cubic of sec. 4.5.3 with zero end velocities, held after t_T; t is an array.

    Returns position, velocity and acceleration, each ``t.shape + q0.shape``.
    """
    q0, qf = np.asarray(q0, float), np.asarray(qf, float)
    s = np.clip(np.asarray(t, float) / t_T, 0.0, 1.0)[..., None]
    moving = ((np.asarray(t) >= 0) & (np.asarray(t) <= t_T))[..., None]
    # d1 = -(qf - q0), d2 = qf - q0: q = q0 + (qf - q0)(3 s^2 - 2 s^3).
    delta = qf - q0
    position = q0 + delta * s * s * (3.0 - 2.0 * s)
    velocity = np.where(moving, delta * 6.0 * s * (1.0 - s) / t_T, 0.0)
    acceleration = np.where(moving, delta * (6.0 - 12.0 * s) / t_T**2, 0.0)
    return position, velocity, acceleration


def centres(params: Parameters, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """c_bar_i, c_bar_i', c_bar_i'' at times t: arrays ``t.shape + (2, 2)``."""
    states = [
        spline(c0, cf, t, params.motion_duration)
        for c0, cf in zip(params.centre_starts, params.centre_goals, strict=True)
    ]
    c, dc, ddc = (np.stack([s[j] for s in states], axis=-2) for j in range(3))
    return c, dc, ddc


@dataclass(frozen=True)
class Case:
    """One closed-loop run: satisfaction type, distribution parameter alpha, method, and
    the seeds of the scenario set and of the evaluated constraint trajectories."""

    satisfaction: str
    alpha: float
    method: Method = "invariance"
    scenario_seed: int = 0
    trajectories: int = 1000
    evaluation_seed: int = 2018
    sampled: bool = True
    keep_path: bool = False
    params: Parameters = field(default_factory=Parameters)


@dataclass
class CaseResult:
    """Outcome of :func:`run_case` (plain data, so it crosses process boundaries)."""

    case: Case
    h_violation_rate: np.ndarray  # (2,) share of constraint trajectories with max h_i > 0
    phi_violation_rate: np.ndarray  # (2,) share with max Phi_i > 0 (both up to POSITIVE)
    worst_h: np.ndarray  # (2,) max over trajectories and time of h_i [m]
    infeasible_steps: int
    intervened_steps: int
    filter_time_median: float  # [s] per filter call (linearization + filter)
    wall_time: float  # [s] the whole closed loop
    final_distance: float  # ||p(t_end) - p_f||
    path: np.ndarray | None = None  # (steps + 1, 2) when keep_path
    scenarios: np.ndarray | None = None  # (N, 2, 2) the scenario set, when keep_path


def uncertainty_model(params: Parameters, alpha: float) -> RadialUncertainty:
    """The distribution (4.31)-(4.32) of each centre's error."""
    return RadialUncertainty(params.r_max, alpha, dim=2)


def _uncertain_spec(case: Case) -> Bounded | Scenarios | None:
    params = case.params
    model = uncertainty_model(params, case.alpha)
    if case.satisfaction in ("nominal", "exact"):
        return None
    if case.satisfaction == "robust":
        return Robust().rows(model, 2, 2, None)
    if case.satisfaction == "probabilistic":
        return Probabilistic(params.p).rows(model, 2, 2, None)
    if case.satisfaction == "scenario":
        rng = np.random.default_rng([case.scenario_seed, round(case.alpha * 1000)])
        return Scenario(params.p, params.beta).rows(model, 2, 2, rng)
    raise ValueError(f"satisfaction must be one of {SATISFACTIONS}, got {case.satisfaction!r}")


def true_errors(case: Case) -> np.ndarray:
    """The evaluated constraint trajectories: Delta_c of shape (trajectories, 2, 2)."""
    rng = np.random.default_rng([case.evaluation_seed, round(case.alpha * 1000)])
    model = uncertainty_model(case.params, case.alpha)
    return model.sample(rng, 2 * case.trajectories).reshape(case.trajectories, 2, 2)


def simulate(case: Case) -> dict[str, Any]:
    """The closed loop; returns times, p, p', filter statistics and the scenario set.

    ``"exact"`` runs plain invariance control told the *true* centres of one constraint
    trajectory (the no-uncertainty reference of Fig. 4.2a; evaluate it with
    ``trajectories=1``, its own); ``"nominal"`` runs it told only c_bar (uncertainty ignored).
    """
    params = case.params
    T = params.step
    steps = round(params.duration / T)
    times = np.arange(steps + 1) * T
    reference = spline(params.start, params.goal, times, params.motion_duration)
    c_bar, dc_bar, ddc_bar = centres(params, times)
    if case.satisfaction == "exact":
        c_bar = c_bar + true_errors(replace(case, trajectories=1))[0]
    spec = _uncertain_spec(case)
    spheres = Spheres(c_bar[0], np.asarray(params.radii) + params.robot_radius, group="obstacles")
    constraints = ConstraintSet([spheres])
    uncertain = None if spec is None else {"obstacles": spec}
    control = CorrectiveControl(
        2,
        method=case.method,
        gamma=params.gamma,
        mu=params.mu,
        zeta_a=params.zeta,
        zeta_b=params.zeta,
        sampling_time=T if case.sampled else None,
    )
    identity, zero = np.eye(2), np.zeros(2)
    p = np.asarray(params.start, float).copy()
    dp = np.zeros(2)
    path = np.empty((steps + 1, 2))
    velocity = np.empty((steps + 1, 2))
    path[0], velocity[0] = p, dp
    infeasible = intervened = 0
    durations = np.empty(steps)
    K_P, K_D = params.stiffness, params.damping
    p_des, dp_des, ddp_des = reference
    clock = time.perf_counter
    start_wall = clock()
    for k in range(steps):
        u_no = ddp_des[k] + K_P * (p_des[k] - p) + K_D * (dp_des[k] - dp)
        tic = clock()
        spheres.set_state(c_bar[k], dc_bar[k], ddc_bar[k])
        rows = constraints.linearize(Kinematics.trusted(p, dp, identity, zero), uncertain)
        u, report = control.filter(u_no, rows)
        durations[k] = clock() - tic
        infeasible += not report.feasible
        intervened += report.intervened
        p = p + T * dp + (0.5 * T * T) * u  # exact zero-order hold
        dp = dp + T * u
        path[k + 1], velocity[k + 1] = p, dp
    wall = clock() - start_wall
    scenarios = spec.offsets if spec is not None and hasattr(spec, "offsets") else None
    return {
        "times": times,
        "path": path,
        "velocity": velocity,
        "infeasible": infeasible,
        "intervened": intervened,
        "median": float(np.median(durations)),
        "wall": wall,
        "scenarios": scenarios,
    }


#: times at which no constraint trajectory can come closer than this to h = 0 or Phi = 0 are
#: not evaluated one by one [m]
SKIP_BELOW = -0.05


def evaluate(
    case: Case, path: np.ndarray, velocity: np.ndarray, chunk: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """Max over time of h_i and Phi_i (3.10) for every evaluated constraint trajectory.

    Every trajectory's h_i is at most h_bar_i + max ||Delta|| and its Phi_i at most that plus
    ||p' - c_bar_i'||^2 / (2 |gamma|) (|h'| <= ||p' - c'||, c' = c_bar'); times where this bound
    is below ``SKIP_BELOW`` for both constraints are skipped (exact for the violation shares,
    and for maxima above ``SKIP_BELOW``; a maximum below it is reported as that bound).

    Returns ``(max_h, max_phi)``, each (trajectories, 2).
    """
    params = case.params
    errors = true_errors(case)  # (n, 2, 2)
    times = np.arange(path.shape[0]) * params.step
    radius = np.asarray(params.radii) + params.robot_radius
    c_all, dc_all, _ = centres(params, times)  # (t, 2, 2)
    spread = np.linalg.norm(errors, axis=2).max(axis=0)  # (2,) largest drawn error
    rel = velocity[:, None, :] - dc_all
    bound_h = radius - np.linalg.norm(path[:, None, :] - c_all, axis=2) + spread
    bound_phi = bound_h + np.einsum("tid,tid->ti", rel, rel) / (2.0 * abs(params.gamma))
    keep = np.flatnonzero((bound_phi > SKIP_BELOW).any(axis=1))
    n = errors.shape[0]
    max_h = np.full((n, 2), -np.inf)
    max_phi = np.full((n, 2), -np.inf)
    for start in range(0, keep.shape[0], chunk):
        idx = keep[start : start + chunk]
        c, dc = c_all[idx], dc_all[idx]
        e = path[idx, None, None, :] - c[:, None] - errors[None]  # (t, n, 2, 2)
        de = velocity[idx, None, None, :] - dc[:, None]  # constant error: c' = c_bar'
        d = np.sqrt(np.einsum("tnid,tnid->tni", e, e))
        h = radius - d
        dh = -np.einsum("tnid,tnid->tni", e, np.broadcast_to(de, e.shape)) / d
        phi = np.where(dh > 0, h - dh * dh / (2.0 * params.gamma), h)
        np.maximum(max_h, h.max(axis=0), out=max_h)
        np.maximum(max_phi, phi.max(axis=0), out=max_phi)
    skipped = np.ones(path.shape[0], dtype=bool)
    skipped[keep] = False
    if skipped.any():
        np.maximum(max_h, bound_h[skipped].max(axis=0), out=max_h, where=max_h < SKIP_BELOW)
        np.maximum(max_phi, bound_phi[skipped].max(axis=0), out=max_phi, where=max_phi < SKIP_BELOW)
    return max_h, max_phi


def run_case(case: Case) -> CaseResult:
    """Simulate one case and evaluate it against its constraint trajectories."""
    sim = simulate(case)
    max_h, max_phi = evaluate(case, sim["path"], sim["velocity"])
    final = float(np.linalg.norm(sim["path"][-1] - np.asarray(case.params.goal)))
    return CaseResult(
        case=case,
        h_violation_rate=(max_h > POSITIVE).mean(axis=0),
        phi_violation_rate=(max_phi > POSITIVE).mean(axis=0),
        worst_h=max_h.max(axis=0),
        infeasible_steps=sim["infeasible"],
        intervened_steps=sim["intervened"],
        filter_time_median=sim["median"],
        wall_time=sim["wall"],
        final_distance=final,
        path=sim["path"] if case.keep_path else None,
        scenarios=sim["scenarios"] if case.keep_path else None,
    )
