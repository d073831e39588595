"""Hypothesis strategies for the fuzz tests: constraint sets, states, filters, nominal inputs.

The structure of a problem (plant, primitives, where each constraint's state lies, satisfaction
types, methods, bounds, solver, magnitudes) is drawn by hypothesis, category by category, so
that every combination is reached and shrinks to a small one; the numbers inside a category
come from a numpy generator seeded by a drawn integer (fast to generate, and a failing
example still prints every array it used, see :class:`FilterProblem`).

State categories of a constraint (its value h at the state): deep inside, inside, just inside
(1e-12 .. 1e-4 from the bound), exactly on the bound (h = 0), just outside, far outside; the
plant can move fast toward a primitive (its normal or centre along the velocity); spheres can
sit (almost) at their centre, where the direction of the row is undefined; input maps can be
nearly or exactly rank deficient, tiny or huge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from fuzz_reference import RowSpec
from hypothesis import strategies as st

from safe_envs.control import (
    BallUncertainty,
    BoundednessCondition,
    Box,
    BoxUncertainty,
    ConstraintRows,
    ConstraintSet,
    CorrectiveControl,
    GaussianUncertainty,
    HalfSpaces,
    JointPositionLimits,
    Kinematics,
    LyapunovRate,
    Probabilistic,
    RadialUncertainty,
    Robust,
    SampledUncertainty,
    Scenario,
    Spheres,
    VelocityLimits,
)
from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.agent_rows import AgentRows

STATES = ("deep", "inside", "near", "boundary", "outside", "far")
#: drawing weights of the states: mostly admissible, so that most problems are feasible
_STATE_DRAW = ("deep", "deep", "inside", "inside", "inside", "near", "boundary", "outside", "far")
MAGNITUDES = {"zero": 0.0, "tiny": 1e-12, "small": 1e-3, "unit": 1.0, "large": 1e3, "huge": 1e8}


def h_value(rng: np.random.Generator, state: str) -> float:
    """A constraint value h (<= 0 admissible) in the given state category."""
    if state == "deep":
        return -(10.0 ** rng.uniform(0.0, 1.0))
    if state == "inside":
        return -rng.uniform(0.01, 1.0)
    if state == "near":
        return -(10.0 ** rng.uniform(-12.0, -4.0))
    if state == "boundary":
        return 0.0
    if state == "outside":
        return 10.0 ** rng.uniform(-9.0, 0.0)
    return 10.0 ** rng.uniform(1.0, 3.0)  # far outside


def _log_uniform(rng, lo: float, hi: float) -> float:
    return float(10.0 ** rng.uniform(lo, hi))


def _unit(rng, d: int) -> np.ndarray:
    v = rng.normal(size=d)
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.eye(d)[0]


def _matrix(rng, rows: int, cols: int, condition: str) -> np.ndarray:
    """A (rows, cols) matrix in a conditioning category (its smallest singular value)."""
    M = rng.normal(size=(rows, cols))
    if condition == "normal":
        return M
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    if condition == "near_singular":
        s[-1] = s[0] * _log_uniform(rng, -10.0, -6.0)
    elif condition == "rank_deficient":
        s[-1] = 0.0
    elif condition == "tiny":
        s = s * 1e-8
    elif condition == "huge":
        s = s * 1e4
    return (U * s) @ Vt


def _spd(rng, n: int, condition: str) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = rng.uniform(0.5, 2.0, size=n)
    if condition == "near_singular":
        eig[-1] = _log_uniform(rng, -6.0, -3.0)  # M^-1 has a huge direction
    return (Q * eig) @ Q.T


# ------------------------------------------------------------------ single-agent problems


@dataclass
class FilterProblem:
    """One call of :class:`CorrectiveControl` with everything needed to check it."""

    rows: ConstraintRows
    u_nominal: np.ndarray
    options: dict
    lyapunov: LyapunovRate | None = None
    summary: dict = field(default_factory=dict)

    @property
    def m(self) -> int:
        return self.rows.input_dim

    @property
    def tolerance(self) -> float:
        return self.options.get("tolerance", 1e-9)

    @property
    def lower(self):
        return self.options.get("input_lower")

    @property
    def upper(self):
        return self.options.get("input_upper")

    def control(self) -> CorrectiveControl:
        return CorrectiveControl(**self.options)

    def run(self, control: CorrectiveControl | None = None, u_nominal=None):
        control = self.control() if control is None else control
        u = self.u_nominal if u_nominal is None else u_nominal
        return control.filter(u, self.rows, self.lyapunov)

    def spec(self) -> RowSpec:
        rows, n = self.rows, self.rows.count
        method = self.options.get("method", "invariance")
        barrier = (
            np.full(n, method == "cbf")
            if isinstance(method, str)
            else np.array([x == "cbf" for x in method], dtype=bool)
        )

        def per_row(name, default):
            return np.broadcast_to(np.asarray(self.options.get(name, default), float), (n,))

        U = rows.uncertainty
        return RowSpec(
            rows.derivatives,
            rows.a,
            rows.b,
            rows.relative_degree,
            barrier,
            per_row("gamma", -1.0),
            per_row("mu", 10.0),
            per_row("zeta_a", 1.0),
            per_row("zeta_b", 1.0),
            self.options.get("sampling_time"),
            None if U is None else U.derivative_min,
            None if U is None else U.derivative_max,
            None if U is None else U.a_abs_max,
            None if U is None else U.b_min,
            None if U is None else U.b_max,
        )

    def __repr__(self) -> str:
        """Every array in full precision, so a failing example can be rebuilt exactly."""
        rows = self.rows

        def arr(x):
            return None if x is None else np.asarray(x).tolist()

        parts = [
            f"summary={self.summary!r}",
            f"derivatives={arr(rows.derivatives)}",
            f"a={arr(rows.a)}",
            f"b={arr(rows.b)}",
            f"relative_degree={arr(rows.relative_degree)}",
            f"u_nominal={arr(self.u_nominal)}",
        ]
        U = rows.uncertainty
        if U is not None:
            parts += [
                f"derivative_min={arr(U.derivative_min)}",
                f"derivative_max={arr(U.derivative_max)}",
                f"a_abs_max={arr(U.a_abs_max)}",
                f"b_min={arr(U.b_min)}",
                f"b_max={arr(U.b_max)}",
            ]
        options = {k: (arr(v) if isinstance(v, np.ndarray) else v) for k, v in self.options.items()}
        parts.append(f"options={options!r}")
        if self.lyapunov is not None:
            ly = self.lyapunov
            parts.append(f"lyapunov=({ly.value!r}, {arr(ly.input_gain)}, {ly.drift!r})")
        return "FilterProblem(\n  " + ",\n  ".join(parts) + "\n)"

    def _repr_pretty_(self, printer, cycle):  # hypothesis prints failing examples this way
        printer.text(repr(self))


@dataclass
class Plant:
    m: int
    kinematics: dict
    order: int
    summary: dict


@st.composite
def plants(draw, rng):
    kind = draw(st.sampled_from(["mass", "generic", "arm"]))
    speed = draw(st.sampled_from(["rest", "slow", "fast", "very_fast"]))
    scale = {"rest": 0.0, "slow": 0.3, "fast": 5.0, "very_fast": 300.0}[speed]
    summary = {"plant": kind, "speed": speed}
    if kind == "mass":
        d = draw(st.integers(1, 3))
        mass = _log_uniform(rng, -1.0, 1.0)
        p, v = rng.normal(size=d), scale * rng.normal(size=d)
        kin = Kinematics(p, v, np.eye(d) / mass)
        return Plant(d, {"default": kin}, 2, summary)
    if kind == "generic":
        d = draw(st.integers(1, 3))
        m = draw(st.integers(1, 4))
        order = draw(st.sampled_from([1, 2]))
        condition = draw(
            st.sampled_from(["normal", "near_singular", "rank_deficient", "tiny", "huge"])
        )
        summary.update(order=order, input_map=condition)
        A = _matrix(rng, d, m, condition)
        drift = draw(st.sampled_from([0.0, 1.0, 100.0])) * rng.normal(size=d)
        p = rng.normal(size=d)
        v = scale * rng.normal(size=d) if order == 2 else None
        return Plant(m, {"default": Kinematics(p, v, A, drift, order=order)}, order, summary)
    # "arm": joints q with q'' = M^-1 (tau - bias), a task-space point p with p' = J q'
    m = draw(st.integers(2, 4))
    d = draw(st.integers(2, 3))
    condition = draw(st.sampled_from(["normal", "near_singular", "rank_deficient"]))
    mass_condition = draw(st.sampled_from(["normal", "near_singular"]))
    summary.update(jacobian=condition, mass=mass_condition)
    J = _matrix(rng, d, m, condition)
    M = _spd(rng, m, mass_condition)
    q, dq = rng.normal(size=m), scale * rng.normal(size=m)
    bias = rng.normal(size=m)
    joints = Kinematics.from_joint_dynamics(q, dq, M, bias)
    point = Kinematics.task_space(rng.normal(size=d), J, rng.normal(size=(d, m)) * 0.1, dq, M, bias)
    return Plant(m, {"default": point, "joints": joints}, 2, summary)


def _targets(draw, count: int, hard: bool = False) -> list[str]:
    states = STATES if hard else _STATE_DRAW
    return draw(st.lists(st.sampled_from(states), min_size=count, max_size=count))


def _pair_targets(rng, states):
    """(h_lower, h_upper) of a two-sided limit: h_lower + h_upper < 0 (lower < upper)."""
    lo, hi = h_value(rng, states[0]), h_value(rng, states[1])
    if lo + hi >= 0:
        # keep the lower side's category and put the other just far enough inside
        hi = -lo - max(abs(lo), 1e-3) * rng.uniform(0.5, 2.0)
    return lo, hi


@st.composite
def primitives(draw, rng, plant: Plant, index: int, hard: bool = False):
    """One primitive on the plant, its states drawn per row; returns (primitive, key)."""
    kin = plant.kinematics["default"]
    d = kin.dim
    choices = ["half_spaces", "box", "spheres_out", "spheres_in"]
    if plant.order == 2:
        choices.append("velocity")
    if "joints" in plant.kinematics:
        choices += ["joint_limits", "joint_velocity"]
    kind = draw(st.sampled_from(choices))
    approach = draw(st.booleans()) and kin.velocity is not None
    group = f"{kind}{index}"
    v = kin.velocity if kin.velocity is not None else np.zeros(d)
    heading = _unit(rng, d) if not np.any(v) else v / np.linalg.norm(v)
    if kind == "half_spaces":
        k = draw(st.integers(1, 3))
        normals = rng.normal(size=(k, d)) * _log_uniform(rng, -1.0, 1.0)
        if approach:  # the first plane lies ahead: h' = n . v > 0
            normals[0] = heading * np.linalg.norm(normals[0])
        normals[np.linalg.norm(normals, axis=1) == 0, 0] = 1.0
        h = np.array([h_value(rng, s) for s in _targets(draw, k, hard)])
        return HalfSpaces(normals, normals @ kin.position - h, group=group), "default"
    if kind in ("box", "joint_limits", "velocity", "joint_velocity"):
        key = "joints" if kind.startswith("joint") else "default"
        target = plant.kinematics[key]
        x = target.velocity if kind.endswith("velocity") else target.position
        n = x.shape[0]
        lower, upper = np.empty(n), np.empty(n)
        for j in range(n):
            h_lo, h_hi = _pair_targets(rng, _targets(draw, 2, hard))
            lower[j], upper[j] = x[j] + h_lo, x[j] - h_hi
        if draw(st.booleans()) and n > 1:  # some sides unbounded (one finite bound kept)
            open_side = rng.uniform(size=n) < 0.4
            lower[open_side] = -np.inf
            if (~np.isfinite(lower)).all():  # keep one finite bound, below the upper one
                lower[0] = min(x[0], upper[0]) - 1.0
        if kind == "box":
            return Box(lower, upper, group=group), key
        if kind == "joint_limits":
            return JointPositionLimits(lower, upper, group=group), key
        return VelocityLimits(upper, lower, group=group), key
    # spheres with moving centres
    keep = "out" if kind == "spheres_out" else "in"
    k = draw(st.integers(1, 3))
    where = draw(st.sampled_from(["normal", "normal", "near_centre", "at_centre"]))
    centres, radii = np.empty((k, d)), np.empty(k)
    for i, state in enumerate(_targets(draw, k, hard)):
        dist = {
            "normal": rng.uniform(0.1, 3.0),
            "near_centre": _log_uniform(rng, -14.0, -6.0),
            "at_centre": 0.0,
        }[where if i == 0 else "normal"]
        direction = -heading if (approach and i == 0) else _unit(rng, d)
        centres[i] = kin.position - dist * direction
        h = h_value(rng, state)
        r = dist + h if keep == "out" else dist - h
        radii[i] = r if r > 1e-6 else max(dist, 1e-3) * rng.uniform(0.5, 1.5)
    motion = draw(st.sampled_from(["still", "moving", "accelerating", "with_point"]))
    velocities = accelerations = None
    if motion in ("moving", "accelerating"):
        velocities = rng.normal(size=(k, d)) * _log_uniform(rng, -1.0, 1.5)
    if motion == "accelerating":
        accelerations = rng.normal(size=(k, d)) * _log_uniform(rng, -1.0, 2.0)
    if motion == "with_point":
        velocities = np.tile(v, (k, 1))
    spheres = Spheres(centres, radii, keep=keep, group=group)
    spheres.move(centres, velocities=velocities, accelerations=accelerations)
    return spheres, "default"


@st.composite
def satisfaction_specs(draw, rng, con, m: int):
    """A row spec (Bounded / Scenarios) for an uncertain primitive, or None (nominal)."""
    if con.uncertainty_dim is None or isinstance(con, (JointPositionLimits, VelocityLimits)):
        return None, "nominal"
    kind = draw(
        st.sampled_from(
            ["nominal", "nominal", "robust", "robust_box", "probabilistic", "gaussian", "scenario"]
        )
    )
    if kind == "nominal":
        return None, kind
    d = con.uncertainty_dim
    radius = 0.0 if draw(st.integers(0, 9)) == 0 else _log_uniform(rng, -3.0, 0.0)
    if kind == "robust":
        return Robust().rows(BallUncertainty(radius, d), con.count, m, rng), kind
    if kind == "robust_box":
        model = BoxUncertainty(rng.uniform(0.0, 1.0, size=d) * radius)
        return Robust().rows(model, con.count, m, rng), kind
    if kind == "probabilistic":
        model = RadialUncertainty(radius, rng.uniform(0.2, 3.0), dim=d)
        return Probabilistic(rng.uniform(0.5, 0.99)).rows(model, con.count, m, rng), kind
    if kind == "gaussian":
        model = GaussianUncertainty(np.eye(d) * radius**2)
        return Probabilistic(rng.uniform(0.5, 0.99)).rows(model, con.count, m, rng), kind
    model = draw(st.sampled_from(["ball", "gaussian", "data"]))
    model = {
        "ball": BallUncertainty(radius, d),
        "gaussian": GaussianUncertainty(np.eye(d) * radius**2),
        "data": SampledUncertainty(rng.normal(size=(5, d)) * radius),
    }[model]
    scenario = Scenario(0.9, 0.1, count=draw(st.integers(1, 6)))
    return scenario.rows(model, con.count, m, rng), f"scenario{scenario.count}"


def _bounds(draw, rng, m: int, hard: bool = False):
    kinds = ["none", "none", "none", "symmetric", "symmetric", "box", "one_sided", "fixed"]
    kind = draw(st.sampled_from(kinds[3:] if hard else kinds))
    if kind == "none":
        return kind, None, None
    if kind == "symmetric":
        limit = _log_uniform(rng, -1.0, 3.0)
        return kind, np.full(m, -limit), np.full(m, limit)
    if kind == "one_sided":
        return kind, rng.normal(size=m) * _log_uniform(rng, -1.0, 2.0), None
    centre = rng.normal(size=m) * _log_uniform(rng, -1.0, 1.0)
    width = rng.uniform(0.01, 1.0, size=m) * _log_uniform(rng, -1.0, 2.0)
    lower, upper = centre - width, centre + width
    if kind == "fixed":  # one input held at a value
        lower[0] = upper[0] = centre[0]
    return kind, lower, upper


@st.composite
def filter_options(draw, rng, rows: ConstraintRows, sampled=None, boundedness=True, hard=False):
    m, n = rows.input_dim, rows.count
    method = draw(st.sampled_from(["invariance", "cbf", "mixed"]))
    if method == "mixed":
        method = [str(x) for x in rng.choice(["invariance", "cbf"], size=n)]
    options: dict = {"input_dim": m, "method": method}
    if draw(st.booleans()):
        options["gamma"] = -_log_uniform(rng, -1.0, 2.0)
    else:
        options["gamma"] = -(10.0 ** rng.uniform(-1.0, 2.0, size=n))
    options["mu"] = _log_uniform(rng, -1.0, 2.0)
    options["zeta_a"] = _log_uniform(rng, -1.0, 1.0)
    options["zeta_b"] = _log_uniform(rng, -1.0, 3.0)
    if sampled is None:
        sampled = draw(st.booleans())
    if sampled:
        options["sampling_time"] = _log_uniform(rng, -3.0, -1.0)
    if draw(st.integers(0, 3)) == 0:
        Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
        options["weights"] = Q * rng.uniform(0.3, 3.0, size=m)
    bounds, lower, upper = _bounds(draw, rng, m, hard)
    if lower is not None:
        options["input_lower"] = lower
    if upper is not None:
        options["input_upper"] = upper
    options["solver"] = draw(st.sampled_from(["daqp", "daqp", "quadprog"]))
    options["analytic"] = draw(st.booleans())
    lyapunov = None
    if boundedness and draw(st.integers(0, 4)) == 0:
        options["boundedness"] = BoundednessCondition(
            _log_uniform(rng, -1.0, 1.0), _log_uniform(rng, -1.0, 1.0)
        )
        lyapunov = LyapunovRate(rng.uniform(0.0, 5.0), rng.normal(size=m), rng.normal())
    summary = {
        "method": method if isinstance(method, str) else "mixed",
        "sampled": bool(sampled),
        "bounds": bounds,
        "solver": options["solver"],
        "analytic": options["analytic"],
        "weighted": "weights" in options,
        "boundedness": lyapunov is not None,
    }
    return options, lyapunov, summary


def nominal_input(draw, rng, m: int) -> tuple[np.ndarray, str]:
    magnitude = draw(st.sampled_from(list(MAGNITUDES)))
    return MAGNITUDES[magnitude] * rng.normal(size=m), magnitude


@st.composite
def filter_problems(draw, uncertain=True, sampled=None, boundedness=True, hard=False):
    """A random constraint set on a random plant, linearized, with a filter and a nominal.

    ``hard``: every state category equally likely (more rows outside) and input bounds
    always, so that many problems are infeasible (for the test of infeasible reports)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    plant = draw(plants(rng))
    count = draw(st.sampled_from([1, 1, 2, 2, 3, 4]))
    items = [draw(primitives(rng, plant, i, hard)) for i in range(count)]
    cset = ConstraintSet(items)
    specs, kinds = {}, []
    if uncertain:
        for con, _ in items:
            spec, kind = draw(satisfaction_specs(rng, con, plant.m))
            kinds.append(kind)
            if spec is not None:
                specs[con.group] = spec
    rows = cset.linearize(plant.kinematics, uncertain=specs or None)
    options, lyapunov, summary = draw(filter_options(rng, rows, sampled, boundedness, hard))
    u_nominal, magnitude = nominal_input(draw, rng, plant.m)
    summary = {
        **plant.summary,
        "primitives": [con.group for con, _ in items],
        "satisfaction": kinds,
        **summary,
        "nominal": magnitude,
    }
    problem = FilterProblem(rows, u_nominal, options, lyapunov, summary)
    problem.constraint_set = cset
    problem.kinematics = plant.kinematics
    problem.uncertain = specs
    return problem


@st.composite
def raw_row_problems(draw):
    """Hand-built rows (no primitive), relative degrees 1..3, extreme magnitudes everywhere."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    m = draw(st.integers(1, 4))
    n = draw(st.integers(1, 6))
    degree = np.array(draw(st.lists(st.integers(1, 3), min_size=n, max_size=n)))
    chain_scale = MAGNITUDES[draw(st.sampled_from(list(MAGNITUDES)))]
    D = rng.normal(size=(n, 3)) * chain_scale
    states = _targets(draw, n)
    D[:, 0] = [h_value(rng, s) for s in states]
    zero = rng.uniform(size=(n, 3)) < 0.2
    D[zero] = 0.0
    a = _matrix(
        rng,
        n,
        m,
        draw(st.sampled_from(["normal", "near_singular", "rank_deficient", "tiny", "huge"])),
    )
    a[rng.uniform(size=n) < 0.1] = 0.0  # rows the input cannot move
    b = rng.normal(size=n) * MAGNITUDES[draw(st.sampled_from(list(MAGNITUDES)))]
    rows = ConstraintRows(D, a, b, degree)
    options, lyapunov, summary = draw(filter_options(rng, rows, boundedness=False))
    if degree.max() >= 3:
        options["method"] = "invariance"  # CBF conditions exist for r <= 2 only (ValueError)
        summary["method"] = "invariance"
    u_nominal, magnitude = nominal_input(draw, rng, m)
    summary.update(nominal=magnitude, states=states, degree=degree.tolist())
    return FilterProblem(rows, u_nominal, options, lyapunov, summary)


# ------------------------------------------------------------------ multi-agent problems


@dataclass
class SharedProblem:
    rows: AgentRows
    u_nominal: np.ndarray  # (n, m)
    options: dict
    priorities: np.ndarray | None
    communities: np.ndarray | None
    summary: dict

    @property
    def tolerance(self) -> float:
        return self.options.get("tolerance", 1e-9)

    def control(self) -> SharedCorrectiveControl:
        return SharedCorrectiveControl(**self.options)

    def run(self, control=None, u_nominal=None, communities=None):
        control = self.control() if control is None else control
        return control.filter(
            self.u_nominal if u_nominal is None else u_nominal,
            self.rows,
            self.priorities,
            self.communities if communities is None else communities,
        )

    def spec(self) -> RowSpec:
        rows, n = self.rows, self.rows.count
        used = (rows.agents >= 0).sum(axis=1)

        def per_row(name, default):
            value = self.options.get(name, default)
            if isinstance(value, dict):
                return np.array([value[g] for g in rows.groups], dtype=float)
            return np.full(n, float(value))

        return RowSpec(
            rows.derivatives,
            rows.stacked_a(),
            rows.b,
            rows.relative_degree,
            np.full(n, self.options.get("method", "invariance") == "cbf"),
            per_row("gamma", -1.0),
            per_row("mu", 10.0),
            per_row("zeta_a", 1.0),
            per_row("zeta_b", 1.0),
            self.options.get("sampling_time"),
            base=used.astype(float),
        )

    def __repr__(self) -> str:
        rows = self.rows

        def arr(x):
            return None if x is None else np.asarray(x).tolist()

        return (
            "SharedProblem(\n"
            f"  summary={self.summary!r},\n  derivatives={arr(rows.derivatives)},\n"
            f"  a={arr(rows.a)},\n  agents={arr(rows.agents)},\n  b={arr(rows.b)},\n"
            f"  relative_degree={arr(rows.relative_degree)},\n  groups={arr(rows.groups)},\n"
            f"  u_nominal={arr(self.u_nominal)},\n  options={self.options!r},\n"
            f"  priorities={arr(self.priorities)},\n  communities={arr(self.communities)}\n)"
        )

    def _repr_pretty_(self, printer, cycle):
        printer.text(repr(self))


@st.composite
def shared_problems(draw, sampled=None, sharing=None, hard=False):
    """A few agents (point masses in the plane or in space) with inter-agent distance rows,
    environmental rows (walls) and random rows, in every state category."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(2, 4))
    m = draw(st.sampled_from([2, 2, 3]))
    degree = draw(st.sampled_from([1, 2]))
    speed = draw(st.sampled_from([0.0, 0.3, 5.0, 300.0]))
    p = rng.normal(size=(n, m)) * 2.0
    v = rng.normal(size=(n, m)) * speed
    D, A, agents, b, groups = [], [], [], [], []
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), min_size=0, max_size=len(pairs), unique=True))
    for i, j in chosen:  # keep-out distance ||p_i - p_j|| >= R, as in the swarm
        e, de = p[i] - p[j], v[i] - v[j]
        dist = np.linalg.norm(e)
        R = dist + h_value(rng, draw(st.sampled_from(STATES)))
        if R <= 1e-6:
            R = dist * 0.5
        nrm = e / dist
        h = R - dist
        if degree == 1:  # velocity-controlled: p' = u
            D.append([h, 0.0])
            A.append([-nrm, nrm])
            b.append(0.0)
        else:  # acceleration-controlled: p'' = u
            radial = nrm @ de
            D.append([h, -radial])
            A.append([-nrm, nrm])
            b.append(-(de @ de - radial * radial) / dist)
        agents.append([i, j])
        groups.append("agents")
    walls = draw(st.integers(0 if chosen else 1, 2 * n))
    for _ in range(walls):
        j = int(rng.integers(n))
        normal = _unit(rng, m)
        h = h_value(rng, draw(st.sampled_from(STATES)))
        D.append([h, normal @ v[j] if degree == 2 else 0.0])
        A.append([normal, np.zeros(m)])
        b.append(0.0)
        agents.append([j, -1])
        groups.append("walls")
    rows = AgentRows(
        np.array(D),
        np.array(A),
        np.array(agents),
        np.array(b),
        np.full(len(D), degree),
        n,
        groups=groups,
    )
    if sharing is None:
        sharing = ["distributed", "distributed", "centralized", "independent"]
    sharing = draw(st.sampled_from(sharing))
    method = draw(st.sampled_from(["invariance", "cbf"]))
    options = {
        "n_agents": n,
        "input_dim": m,
        "method": method,
        "sharing": sharing,
        "gamma": -_log_uniform(rng, -1.0, 2.0),
        "mu": _log_uniform(rng, -1.0, 2.0),
        "zeta_a": _log_uniform(rng, -1.0, 1.0),
        "zeta_b": _log_uniform(rng, -1.0, 3.0),
        "trap_handling": draw(st.booleans()),
        "solver": draw(st.sampled_from(["daqp", "daqp", "quadprog"])),
        "analytic": draw(st.booleans()),
    }
    if draw(st.booleans()):  # per-group parameters
        options["gamma"] = {"agents": options["gamma"], "walls": -_log_uniform(rng, -1.0, 2.0)}
    if sampled is None:
        sampled = draw(st.booleans())
    # Sampled time with independent sharing (Algorithm 1 or the held-input limits on
    # per-agent conditions) has no reference here.
    if sampled and sharing != "independent":
        options["sampling_time"] = _log_uniform(rng, -3.0, -1.0)
    if hard or draw(st.booleans()):
        options["input_limit"] = _log_uniform(rng, -1.0, 3.0)
    priorities = rng.uniform(0.1, 10.0, size=n) if draw(st.booleans()) else None
    communities = rng.integers(0, 3, size=n) if draw(st.booleans()) else None
    magnitude = draw(st.sampled_from(list(MAGNITUDES)))
    u_nominal = MAGNITUDES[magnitude] * rng.normal(size=(n, m))
    summary = {
        "agents": n,
        "inputs": m,
        "degree": degree,
        "speed": speed,
        "pairs": len(chosen),
        "walls": walls,
        "sharing": sharing,
        "method": method,
        "sampled": "sampling_time" in options,
        "limit": "input_limit" in options,
        "nominal": magnitude,
    }
    return SharedProblem(rows, u_nominal, options, priorities, communities, summary)
