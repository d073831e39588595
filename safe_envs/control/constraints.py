"""Constraint primitives with analytic derivatives, linearized along a constrained point.

A constrained coordinate vector p (a Cartesian point, or the joint vector) is described by its
:class:`Kinematics`: position, velocity and the affine map of its highest derivative to the
input, p'' = A u + c (order 2, e.g. a virtual mass (3.82) or joints under torque (2.5)) or
p' = A u + c (order 1). Each primitive turns that into :class:`ConstraintRows` in one
vectorized pass: h and its derivatives up to r - 1, a and b with h^(r) = a u + b (3.1), and r.

Kinematics with ``constant_map=True`` (A and c constant while the input is held: a virtual
mass, a point mass) also give the rows the pseudo input's rate under the held input
(``rate_a``, ``rate_b`` of :class:`~.rows.ConstraintRows`), which the sampled-time filter needs
for Theorem 3.5 over the whole interval (Lemma 3.7's S_a, S_b, (3.57)). Spheres supply it
(their b changes with the relative velocity and the curvature of ||p - eta||); half-spaces,
boxes and velocity limits have constant a and b and get zero rates.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_matrix, as_vector, boolean
from .batch import RowBatch
from .primitive_rows import linear_rows, set_rows, sphere_rows
from .rows import ConstraintRows, UncertaintyBounds, stack_bounds, stack_rates
from .satisfaction import Bounded, Scenarios
from .uncertainty_bounds import half_space_bounds, sphere_bounds

#: ``(derivatives, a, b, relative_degree)`` of a primitive's rows.
RowParts = tuple[np.ndarray, np.ndarray, np.ndarray, int]
#: ``(rate_a, rate_b)``: the rate of the pseudo input under the held input.
Rates = tuple[np.ndarray, np.ndarray]
#: ``(derivatives, a, b, relative_degree, rate_a, rate_b)`` of a set's rows with a batch axis
FilledRows = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None
]
#: ``(position, velocity)`` of one constrained vector (the velocity may be left out).
PointState = tuple[ArrayLike] | tuple[ArrayLike, ArrayLike | None]


class Kinematics:
    """Kinematics of a constrained coordinate vector p in R^d for an input u in R^m.

    Args:
        position: p, shape ``(d,)``.
        velocity: p', shape ``(d,)``; required for ``order=2``.
        input_map: A, shape ``(d, m)``, with p^(order) = A u + c.
        drift: c, shape ``(d,)``; zero when omitted.
        order: 2 (p'' is affine in u, position constraints get r = 2) or 1 (p' is affine in u).
        constant_map: A and c stay constant over a sampling interval while u is held (a
            virtual mass (3.82), a double integrator), so p^(3) = 0 under the zero-order
            hold: order-2 sphere rows then carry the pseudo input's rate (``rate_a``,
            ``rate_b``) for the sampled-time conditions. Leave it False where A or c change
            with the state (an arm: J M^-1, J' q' and the bias move with q and q'): the rate
            would miss those terms, so no rates are given and the filter takes a and b as
            constant over the interval (Assumption 3.6). Order-1 kinematics get no rates
            either (the rate of a sphere's h' is quadratic in u there, not affine).
    """

    __slots__ = ("constant_map", "drift", "input_map", "order", "position", "velocity")

    position: np.ndarray
    velocity: np.ndarray | None
    input_map: np.ndarray
    drift: np.ndarray
    order: int
    constant_map: bool

    def __init__(
        self,
        position: ArrayLike,
        velocity: ArrayLike | None = None,
        input_map: ArrayLike | None = None,
        drift: ArrayLike | None = None,
        order: int = 2,
        constant_map: bool = False,
    ) -> None:
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order}")
        self.position = as_vector(position, "position")
        d = self.position.shape[0]
        if input_map is None:
            raise ValueError("input_map A (p^(order) = A u + c) is required")
        self.input_map = as_matrix(input_map, "input_map", (d, None))
        self.drift = np.zeros(d) if drift is None else as_vector(drift, "drift", d)
        if order == 2:
            if velocity is None:
                raise ValueError("order-2 kinematics need a velocity")
            self.velocity = as_vector(velocity, "velocity", d)
        else:
            self.velocity = None if velocity is None else as_vector(velocity, "velocity", d)
        self.order = order
        self.constant_map = bool(constant_map)

    @classmethod
    def trusted(
        cls,
        position: np.ndarray,
        velocity: np.ndarray | None,
        input_map: np.ndarray,
        drift: np.ndarray,
        order: int = 2,
        constant_map: bool = False,
    ) -> Kinematics:
        """Skip validation for arrays produced by the library itself (per-step fast path)."""
        kin = cls.__new__(cls)
        kin.position, kin.velocity, kin.input_map, kin.drift, kin.order = (
            position,
            velocity,
            input_map,
            drift,
            order,
        )
        kin.constant_map = constant_map
        return kin

    @property
    def rated(self) -> bool:
        """Whether rows along these kinematics carry the pseudo input's rate."""
        return self.order == 2 and getattr(self, "constant_map", False)

    @classmethod
    def from_joint_dynamics(
        cls, q: ArrayLike, dq: ArrayLike, mass_matrix: ArrayLike, bias: ArrayLike
    ) -> Kinematics:
        """Joint kinematics of M(q) q'' + C(q, q') q' + g(q) = tau (2.4)-(2.5).

        q'' = M^-1 tau - M^-1 (C q' + g), so A = M^-1 and c = -M^-1 bias with
        ``bias`` = C q' + g; joint limits then have relative degree 2 (3.4)-(3.5) and joint
        velocity limits relative degree 1 (3.2)-(3.3).
        """
        q = as_vector(q, "q")
        mass = as_matrix(mass_matrix, "mass_matrix", (q.shape[0], q.shape[0]))
        bias = as_vector(bias, "bias", q.shape[0])
        try:
            inverse = np.linalg.inv(mass)
        except np.linalg.LinAlgError:
            raise ValueError("mass_matrix is singular") from None
        return cls(q, dq, inverse, -inverse @ bias)

    @classmethod
    def task_space(
        cls,
        p: ArrayLike,
        jacobian: ArrayLike,
        jacobian_rate: ArrayLike,
        dq: ArrayLike,
        mass_matrix: ArrayLike,
        bias: ArrayLike,
    ) -> Kinematics:
        """Task-space point p = f_p(q) (2.21) of a torque-controlled robot (Example 3.1).

        p' = J q' (2.22) and p'' = J q'' + J' q' = J M^-1 tau + J' q' - J M^-1 bias.
        """
        J = as_matrix(jacobian, "jacobian", (None, None))
        dq = as_vector(dq, "dq", J.shape[1])
        mass = as_matrix(mass_matrix, "mass_matrix", (J.shape[1], J.shape[1]))
        bias = as_vector(bias, "bias", J.shape[1])
        J_dot = as_matrix(jacobian_rate, "jacobian_rate", J.shape)
        try:
            j_minv = J @ np.linalg.inv(mass)
        except np.linalg.LinAlgError:
            raise ValueError("mass_matrix is singular") from None
        return cls(p, J @ dq, j_minv, J_dot @ dq - j_minv @ bias)

    @property
    def dim(self) -> int:
        return self.position.shape[-1]

    @property
    def input_dim(self) -> int:
        return self.input_map.shape[-1]


class Constraint:
    """Base of the primitives: a group of constraint rows on one :class:`Kinematics`."""

    group: str
    count: int

    def linearize(self, kin: Kinematics) -> ConstraintRows:
        """Rows of this group: h and its derivatives, a, b and r along ``kin`` (with the
        pseudo input's rate along :attr:`Kinematics.rated` kinematics, zeros where a and b
        are constant)."""
        rates = None
        if kin.rated:
            (derivatives, a, b, degree), rates = self._rated_parts(kin)
            if rates is None:
                rates = (np.zeros_like(a), np.zeros(a.shape[0]))
        else:
            derivatives, a, b, degree = self._parts(kin)
        return ConstraintRows.trusted(
            derivatives,
            a,
            b,
            np.full(a.shape[0], degree, dtype=np.int64),
            np.full(a.shape[0], self.group, dtype=object),
            None,
            *(rates or (None, None)),
        )

    def _parts(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """``(derivatives, a, b, relative_degree)`` of the rows: the per-step work."""
        raise NotImplementedError

    def _rated_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        """``(parts, rates)`` for :attr:`Kinematics.rated` kinematics: :meth:`_parts` and
        ``(rate_a, rate_b)`` of the rows, or None where a and b are constant while the input
        is held (the default)."""
        return self._parts(kin), None

    def _batch_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        """``(parts, rates)`` of N calls at once: ``kin`` holds ``(N, d)`` positions,
        velocities and drifts and ``(N, d, m)`` input maps; the parts carry a leading batch
        axis (rates None where a and b are constant while the input is held)."""
        raise ValueError(
            f"{type(self).__name__} constraints have no batched linearization: "
            "linearize each call and stack the rows (RowBatch.stack)"
        )

    def values(self, position: ArrayLike, velocity: ArrayLike | None = None) -> np.ndarray:
        """The constraint functions h (<= 0 admissible) at a position (and velocity)."""
        raise NotImplementedError

    #: dimension of the translation an uncertain position of this primitive is described in
    #: (None: the primitive has no uncertainty model).
    if TYPE_CHECKING:  # subclasses give it as a property

        @property
        def uncertainty_dim(self) -> int | None: ...

    else:
        uncertainty_dim: int | None = None

    def _bounded_parts(
        self, kin: Kinematics, radius: np.ndarray
    ) -> tuple[RowParts, UncertaintyBounds]:
        """``(parts, UncertaintyBounds)`` when the geometry is translated by an unknown
        Delta with ||Delta|| <= radius (per row of the group), Lemma 4.1."""
        raise ValueError(f"{type(self).__name__} constraints have no uncertainty model")

    def _scenario_parts(self, kin: Kinematics, offsets: np.ndarray) -> RowParts:
        """Parts of every scenario: the geometry translated by ``offsets`` (N, count, dim);
        row s * count + i is scenario s of row i (sec. 4.3)."""
        raise ValueError(f"{type(self).__name__} constraints have no uncertainty model")


class CompiledConstraint(Constraint):
    """A primitive whose rows come from a compiled kernel of :mod:`.primitive_rows`: it
    writes its rows into slices of arrays the caller allocates (:meth:`_fill`), so a
    :class:`ConstraintSet` of such primitives linearizes in one pass with no concatenation,
    and one call, a batch of calls and :meth:`Constraint.linearize` share the same loops."""

    #: whether the rows carry a pseudo input's rate along rated kinematics (spheres; the
    #: linear primitives have constant a and b, their rates are zero)
    has_rates = False

    @property
    def point_dim(self) -> int:
        """Dimension d of the constrained vector the rows act on."""
        raise NotImplementedError

    def _degree(self, order: int) -> int:
        """Relative degree of the rows on kinematics of ``order``."""
        raise NotImplementedError

    def _fill(
        self,
        kin: Kinematics,
        arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: Rates | None,
    ) -> None:
        """Write the rows of the calls ``arrays`` (:func:`_batch_view` of ``kin``) into
        ``derivatives`` ``(N, count, w)``, ``a``, ``b``, and with ``rates`` (rated ``kin``,
        :attr:`has_rates`) into ``rate_a``, ``rate_b``."""
        raise NotImplementedError

    def _compiled_parts(self, kin: Kinematics, rated: bool) -> tuple[RowParts, Rates | None]:
        """Batched ``(parts, rates)`` (one call: N = 1); rates only with ``rated`` and
        :attr:`has_rates`."""
        _check_dim(self, kin, self.point_dim)
        arrays = _batch_view(kin)
        calls, inputs = arrays[0].shape[0], arrays[2].shape[2]
        degree = self._degree(kin.order)
        derivatives = np.empty((calls, self.count, degree))
        a = np.empty((calls, self.count, inputs))
        b = np.empty((calls, self.count))
        rates = None
        if rated and self.has_rates:
            rates = (np.empty((calls, self.count, inputs)), np.empty((calls, self.count)))
        self._fill(kin, arrays, derivatives, a, b, rates)
        return (derivatives, a, b, degree), rates

    def _parts(self, kin: Kinematics) -> RowParts:
        return _single(self._compiled_parts(kin, False)[0])

    def _rated_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        parts, rates = self._compiled_parts(kin, True)
        return _single(parts), None if rates is None else (rates[0][0], rates[1][0])

    def _batch_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        return self._compiled_parts(kin, kin.rated)


class HalfSpaces(CompiledConstraint):
    """Linear constraints h = N p - o <= 0, (2.6); one row per normal.

    For order-2 kinematics: h' = N p', h'' = N (A u + c), r = 2 (3.78)-(3.81).
    """

    def __init__(self, normals: ArrayLike, offsets: ArrayLike, group: str = "half_space") -> None:
        normals = np.atleast_2d(np.asarray(normals, dtype=float))
        self.normals = as_matrix(normals, "normals", (None, None))
        self.offsets = as_vector(offsets, "offsets", self.normals.shape[0])
        if not (np.linalg.norm(self.normals, axis=1) > 0).all():
            raise ValueError("every half-space normal must be non-zero")
        self.group = group
        self.count = self.normals.shape[0]

    def values(self, position: ArrayLike, velocity: ArrayLike | None = None) -> np.ndarray:
        return self.normals @ np.asarray(position, dtype=float) - self.offsets

    @property
    def point_dim(self) -> int:
        return self.normals.shape[1]

    def _degree(self, order: int) -> int:
        return order

    def _fill(
        self,
        kin: Kinematics,
        arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: Rates | None,
    ) -> None:
        linear_rows(self.normals, self.offsets, False, *arrays, kin.order, derivatives, a, b)

    @property
    def uncertainty_dim(self) -> int:
        return self.normals.shape[1]

    def _bounded_parts(
        self, kin: Kinematics, radius: np.ndarray
    ) -> tuple[RowParts, UncertaintyBounds]:
        parts = self._parts(kin)
        return parts, half_space_bounds(self.normals, radius, kin.order, kin.input_dim)

    def _scenario_parts(self, kin: Kinematics, offsets: np.ndarray) -> RowParts:
        derivatives, a, b, degree = self._parts(kin)
        # h = N (p - Delta_s) - o: only h moves, by -N_i . Delta_s,i.
        shift = np.einsum("id,sid->si", self.normals, offsets).reshape(-1)
        n = offsets.shape[0]
        chain = np.tile(derivatives, (n, 1))
        chain[:, 0] -= shift
        return chain, np.tile(a, (n, 1)), np.tile(b, n), degree


class Box(HalfSpaces):
    """Axis-aligned box lower <= p <= upper as 2d half-spaces (3.76)-(3.77).

    Infinite bounds are dropped. Rows are ordered lower bounds first, then upper bounds.
    """

    def __init__(self, lower: ArrayLike, upper: ArrayLike, group: str = "box") -> None:
        lower = np.asarray(lower, dtype=float).ravel()
        upper = np.asarray(upper, dtype=float).ravel()
        if lower.shape != upper.shape:
            raise ValueError(f"lower {lower.shape} and upper {upper.shape} differ in shape")
        if np.isnan(lower).any() or np.isnan(upper).any():
            raise ValueError("box bounds contain NaN")
        if not (lower < upper).all():
            raise ValueError(f"box needs lower < upper everywhere, got {lower} and {upper}")
        d = lower.shape[0]
        eye = np.eye(d)
        normals = np.vstack((-eye, eye))
        offsets = np.concatenate((-lower, upper))
        keep = np.isfinite(offsets)
        if not keep.any():
            raise ValueError("box has no finite bound")
        self.lower, self.upper = lower, upper
        super().__init__(normals[keep], offsets[keep], group=group)


class JointPositionLimits(Box):
    """Joint limits q_min <= q <= q_max on joint kinematics (r = 2 under torque, (3.4)-(3.5))."""

    def __init__(self, lower: ArrayLike, upper: ArrayLike, group: str = "joint_position") -> None:
        super().__init__(lower, upper, group=group)


class VelocityLimits(CompiledConstraint):
    """Velocity limits lower <= p' <= upper, relative degree 1 for order-2 kinematics (3.2)-(3.3).

    h = p'_j - upper_j and h = lower_j - p'_j; h' = +-(A u + c)_j.
    """

    def __init__(
        self, upper: ArrayLike, lower: ArrayLike | None = None, group: str = "velocity"
    ) -> None:
        upper = np.asarray(upper, dtype=float).ravel()
        lower = -upper if lower is None else np.asarray(lower, dtype=float).ravel()
        if lower.shape != upper.shape:
            raise ValueError(f"lower {lower.shape} and upper {upper.shape} differ in shape")
        if np.isnan(lower).any() or np.isnan(upper).any():
            raise ValueError("velocity limits contain NaN")
        if not (lower < upper).all():
            raise ValueError(f"velocity limits need lower < upper, got {lower} and {upper}")
        d = upper.shape[0]
        eye = np.eye(d)
        normals = np.vstack((-eye, eye))
        offsets = np.concatenate((-lower, upper))
        keep = np.isfinite(offsets)
        self.normals, self.offsets = normals[keep], offsets[keep]
        self.lower, self.upper = lower, upper
        self.group = group
        self.count = self.normals.shape[0]

    def values(self, position: ArrayLike, velocity: ArrayLike | None = None) -> np.ndarray:
        if velocity is None:
            raise ValueError("velocity limits need the velocity")
        return self.normals @ np.asarray(velocity, dtype=float) - self.offsets

    @property
    def point_dim(self) -> int:
        return self.normals.shape[1]

    def _degree(self, order: int) -> int:
        if order != 2:
            raise ValueError(
                "velocity limits on order-1 kinematics constrain the input directly "
                "(relative degree 0); use input bounds instead"
            )
        return 1

    def _fill(
        self,
        kin: Kinematics,
        arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: Rates | None,
    ) -> None:
        linear_rows(self.normals, self.offsets, True, *arrays, kin.order, derivatives, a, b)


class Spheres(CompiledConstraint):
    """Spherical constraints with moving centres, (2.9)-(2.10) and (3.83)-(3.85).

    ``keep="out"``: h = r - ||p - eta|| (the point stays outside, e.g. the human hand);
    ``keep="in"``: h = ||p - eta|| - r (the point stays inside). With e = p - eta, d = ||e||:
    h' = -e^T e'/d and, for order-2 kinematics, h'' = a u + b with a = -e^T A/d and
    b = -e^T (c - eta'')/d - ||e'||^2/d + (e^T e')^2/d^3 (signs flipped for ``keep="in"``).

    The centres move: call :meth:`move` each step with centre, velocity and acceleration.
    """

    def __init__(
        self,
        centers: ArrayLike,
        radii: ArrayLike,
        keep: Literal["out", "in"] = "out",
        velocities: ArrayLike | None = None,
        accelerations: ArrayLike | None = None,
        group: str = "sphere",
    ) -> None:
        if keep not in ("out", "in"):
            raise ValueError(f"keep must be 'out' or 'in', got {keep!r}")
        centers = np.atleast_2d(np.asarray(centers, dtype=float))
        self.count, self.dim = centers.shape
        self.radii = _broadcast(radii, "radii", self.count)
        if not (self.radii > 0).all():
            raise ValueError(f"sphere radii must be positive, got {self.radii}")
        self.sign = 1.0 if keep == "out" else -1.0
        self.keep = keep
        self.group = group
        self.move(centers, velocities, accelerations)

    def move(
        self,
        centers: ArrayLike,
        velocities: ArrayLike | None = None,
        accelerations: ArrayLike | None = None,
    ) -> None:
        """Set the centres eta (k, d) and their first two time derivatives (zero if omitted)."""
        shape = (self.count, self.dim)
        self.centers = _as_rows(centers, "centers", shape)
        self.velocities = (
            np.zeros(shape)
            if velocities is None
            else _as_rows(velocities, "center velocities", shape)
        )
        self.accelerations = (
            np.zeros(shape)
            if accelerations is None
            else _as_rows(accelerations, "center accelerations", shape)
        )

    def set_state(
        self, centers: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray
    ) -> None:
        """:meth:`move` without the checks, for ``(k, d)`` float arrays from the caller's own
        motion model (the per-step path of an env)."""
        self.centers, self.velocities, self.accelerations = centers, velocities, accelerations

    @contextmanager
    def moved(
        self, centers: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray
    ) -> Iterator[Spheres]:
        """The centres at another state for the ``with`` block (e.g. a prediction), then back."""
        now = (self.centers, self.velocities, self.accelerations)
        self.set_state(centers, velocities, accelerations)
        try:
            yield self
        finally:
            self.set_state(*now)

    def values(self, position: ArrayLike, velocity: ArrayLike | None = None) -> np.ndarray:
        d = np.linalg.norm(np.asarray(position, dtype=float) - self.centers, axis=1)
        return self.sign * (self.radii - d)

    @property
    def uncertainty_dim(self) -> int:
        return self.dim

    @property
    def point_dim(self) -> int:
        return self.dim

    def _degree(self, order: int) -> int:
        return order

    has_rates = True

    def _fill(
        self,
        kin: Kinematics,
        arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: Rates | None,
    ) -> None:
        """The rows by :func:`~.primitive_rows.sphere_rows` (with the rates of h^(3) under
        the held input where ``rates`` are asked for)."""
        rate_a, rate_b = rates or (_NO_RATES_A, _NO_RATES_B)
        p, v, A, c = arrays
        sphere_rows(
            *_per_call(self.centers, self.velocities, self.accelerations),
            self.radii,
            self.sign,
            p,
            v,
            A,
            c,
            kin.order,
            derivatives,
            a,
            b,
            rates is not None,
            rate_a,
            rate_b,
            np.empty((p.shape[0], self.count, 3, self.dim)),
        )

    def _kernel(
        self,
        kin: Kinematics,
        arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        centers: np.ndarray,
        radii: np.ndarray,
        motion: tuple[np.ndarray, np.ndarray] | None,
        derivatives: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        rates: Rates | None,
        X: np.ndarray,
    ) -> None:
        velocities, accelerations = motion or (self.velocities, self.accelerations)
        rate_a, rate_b = rates or (_NO_RATES_A, _NO_RATES_B)
        sphere_rows(
            *_per_call(centers, velocities, accelerations),
            radii,
            self.sign,
            *arrays,
            kin.order,
            derivatives,
            a,
            b,
            rates is not None,
            rate_a,
            rate_b,
            X,
        )

    def _unrated_rows(
        self,
        kin: Kinematics,
        centers: np.ndarray,
        radii: np.ndarray,
        motion: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[RowParts, np.ndarray]:
        """One call's parts of spheres at ``centers`` and the stacked rows ``X`` (k, 3, d)
        (e, e', c - eta'') for the bounds of Lemma 4.1."""
        _check_dim(self, kin, self.dim)
        arrays = _batch_view(kin)
        count, inputs = centers.shape[0], arrays[2].shape[2]
        derivatives = np.empty((1, count, kin.order))
        a, b = np.empty((1, count, inputs)), np.empty((1, count))
        X = np.empty((1, count, 3, self.dim))
        self._kernel(kin, arrays, centers, radii, motion, derivatives, a, b, None, X)
        return (derivatives[0], a[0], b[0], kin.order), X[0]

    def _bounded_parts(
        self, kin: Kinematics, radius: np.ndarray
    ) -> tuple[RowParts, UncertaintyBounds]:
        """(4.36)-(4.40): the centres lie within ``radius`` of the nominal ones, see
        :mod:`.bounds`."""
        parts, X = self._unrated_rows(kin, self.centers, self.radii)
        if kin.order == 2:
            bounds = sphere_bounds(self.sign, X[:, 0], X[:, 1], X[:, 2], kin.input_map, radius)
        else:
            bounds = sphere_bounds(self.sign, X[:, 0], None, -X[:, 2], kin.input_map, radius)
        return parts, bounds

    def _scenario_parts(self, kin: Kinematics, offsets: np.ndarray) -> RowParts:
        """Rows of every scenario centre c_bar + Delta_s in one pass (4.26)."""
        n = offsets.shape[0]
        centers = (self.centers[None] + offsets).reshape(-1, self.dim)
        motion = (np.tile(self.velocities, (n, 1)), np.tile(self.accelerations, (n, 1)))
        return self._unrated_rows(kin, centers, np.tile(self.radii, n), motion)[0]


def _per_call(*motion: np.ndarray) -> list[np.ndarray]:
    """Centres, velocities, accelerations as ``(1, k, d)`` (shared by every call) from
    ``(k, d)``; ``(N, k, d)`` (each call's own, e.g. the native vector env's obstacles) as
    they are."""
    return [m if m.ndim == 3 else m[None] for m in motion]


#: the rate arrays the sphere kernel is handed when no rates are asked for (never written)
_NO_RATES_A, _NO_RATES_B = np.empty((0, 0, 0)), np.empty((0, 0))


def _batch_view(kin: Kinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(position, velocity, input_map, drift)`` of ``kin`` with a leading batch axis (one
    call's arrays as N = 1 views); the position stands in for a missing velocity (order 1,
    where the kernels do not read it)."""
    p, v = kin.position, kin.velocity
    v = p if v is None else v
    if p.ndim == 2:
        return p, v, kin.input_map, kin.drift
    d = p.shape[0]
    return (
        p.reshape(1, d),
        v.reshape(1, d),
        kin.input_map.reshape(1, d, -1),
        kin.drift.reshape(1, d),
    )


def _single(parts: RowParts) -> RowParts:
    """One call's parts from batched parts with N = 1."""
    derivatives, a, b, degree = parts
    return derivatives[0], a[0], b[0], degree


def sphere_rate_terms(
    w: np.ndarray, inv: np.ndarray, ede: np.ndarray, ww: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """h^(3) = gain^T e'' + drift of h = r - ||e||, d = ||e||, while e'' is held (Lemma 3.7's
    rate of the pseudo input under a zero-order hold): ``gain`` ``(k, p)`` and ``drift``
    ``(k,)`` from the tangential relative velocity w = e' - n n^T e' (n = e/d), 1/d, e^T e'
    and ||w||^2.

    From h'' = -n^T e'' - ||w||^2/d, n' = w/d and w' = (I - n n^T) e'' - (n^T e') w/d -
    n ||w||^2/d, with e^(3) = 0: h^(3) = -3 w^T e''/d + 3 (e^T e') ||w||^2/d^3.
    """
    gain = w * (-3.0 * inv)[..., None]
    drift = 3.0 * ede * ww * inv**3
    return gain, drift


class ConstraintSet:
    """Several constraint primitives, each on a named :class:`Kinematics`, linearized together.

    Args:
        constraints: the primitives, or ``(primitive, kinematics_name)`` pairs when the
            constraints act on more than one constrained vector (e.g. end effector and joints).
    """

    def __init__(self, constraints: Sequence[Constraint | tuple[Constraint, str]]) -> None:
        self.items: list[tuple[Constraint, str]] = []
        for item in constraints:
            con, key = item if isinstance(item, tuple) else (item, "default")
            if not isinstance(con, Constraint):
                raise ValueError(f"not a constraint primitive: {con!r}")
            self.items.append((con, key))
        if not self.items:
            raise ValueError("a ConstraintSet needs at least one constraint")
        self.groups = np.concatenate(
            [np.full(con.count, con.group, dtype=object) for con, _ in self.items]
        )
        self._degrees: dict[tuple[int, ...], np.ndarray] = {}
        self._group_names = frozenset(self.groups)
        # (rows, degree) per primitive -> (relative degrees, group labels) of uncertain rows
        self._uncertain_labels: dict[
            tuple[tuple[int, int], ...], tuple[np.ndarray, np.ndarray]
        ] = {}
        #: every primitive writes its rows with a compiled kernel: one pass, no concatenation
        self._compiled = all(_compiled(con) for con, _ in self.items)
        self._bounds = np.cumsum([0] + [con.count for con, _ in self.items])
        #: (primitive, kinematics name, its d, first row, end row, rows carry rates)
        self._plan: list[tuple[Any, str, int, int, int, bool]] = []
        if self._compiled:
            self._plan = [
                (con, key, compiled.point_dim, int(start), int(stop), compiled.has_rates)
                for (con, key), start, stop in zip(
                    self.items, self._bounds[:-1], self._bounds[1:], strict=True
                )
                for compiled in (cast(CompiledConstraint, con),)
            ]
        #: some primitive's rows carry rates along rated kinematics (spheres)
        self._rated_rows = any(plan[5] for plan in self._plan)
        self._unrated = [False] * len(self._plan)
        self._fused = _FusedSet.of(self) if self._compiled else None

    @property
    def count(self) -> int:
        return sum(con.count for con, _ in self.items)

    def linearize(
        self,
        kinematics: Kinematics | Mapping[str, Kinematics],
        uncertain: Mapping[str, Bounded | Scenarios] | None = None,
    ) -> ConstraintRows:
        """Rows of every constraint, in the order the primitives were given.

        Args:
            kinematics: one :class:`Kinematics`, or one per name the primitives were given.
            uncertain: for constraint groups whose geometry is known only up to a translation
                (ch. 4): :class:`~.satisfaction.Bounded` -- rows with the bounds of Lemma 4.1
                (robust) / 4.2 (probabilistic) for a ball of the given radius -- or
                :class:`~.satisfaction.Scenarios` -- one row per scenario (sec. 4.3).
                Groups not named are exactly known.

        Rows along :attr:`Kinematics.rated` kinematics carry the pseudo input's rate
        (``rate_a``, ``rate_b``; zeros for primitives whose a and b are constant). Uncertain
        rows do not (the bounds of Lemma 4.1 / 4.2 say nothing about the rate): with
        ``uncertain`` given, every row is taken as constant over the interval.
        """
        if isinstance(kinematics, Kinematics):
            kinematics = {"default": kinematics}
        if uncertain:
            return self._linearize_uncertain(kinematics, uncertain)
        if self._compiled:
            filled, a_all, b_all, degrees, rates_a, rates_b = self._fill(kinematics)
            return ConstraintRows.trusted(
                filled[0],
                a_all[0],
                b_all[0],
                degrees,
                self.groups,
                None,
                None if rates_a is None else rates_a[0],
                None if rates_b is None else rates_b[0],
            )
        rate_a = rate_b = None
        try:
            if any(kin.rated for kin in kinematics.values()):
                pairs = [
                    con._rated_parts(kin) if kin.rated else (con._parts(kin), None)
                    for con, kin in ((con, kinematics[key]) for con, key in self.items)
                ]
                parts = [part for part, _ in pairs]
                rate_a, rate_b = stack_rates(
                    [None if r is None else r[0] for _, r in pairs],
                    [None if r is None else r[1] for _, r in pairs],
                    [part[1].shape[0] for part in parts],
                    parts[0][1].shape[1],
                )
            else:
                parts = [con._parts(kinematics[key]) for con, key in self.items]
        except KeyError as err:
            raise ValueError(
                f"no kinematics named {err.args[0]!r}; got {sorted(kinematics)}"
            ) from None
        derivatives, a, b = _concatenate(parts)
        key = tuple(part[3] for part in parts)
        degree = self._degrees.get(key)
        if degree is None:  # relative degrees depend only on the kinematics' orders: cache
            degree = np.concatenate(
                [
                    np.full(con.count, r, dtype=np.int64)
                    for (con, _), r in zip(self.items, key, strict=True)
                ]
            )
            self._degrees[key] = degree
        return ConstraintRows.trusted(derivatives, a, b, degree, self.groups, None, rate_a, rate_b)

    def linearize_batch(
        self,
        position: ArrayLike,
        velocity: ArrayLike | None,
        input_map: ArrayLike,
        drift: ArrayLike | None = None,
        order: int = 2,
        constant_map: bool = False,
    ) -> RowBatch:
        """The rows of N calls at once, as a :class:`~.batch.RowBatch` for
        :meth:`~.corrective.CorrectiveControl.filter_batch`: the kinematics of each call
        (:class:`Kinematics`'s arguments with a leading batch axis: ``position``,
        ``velocity``, ``drift`` ``(N, d)``, ``input_map`` ``(N, d, m)``), one constrained
        vector for every primitive, exactly known geometry.

        The rows are those of :meth:`linearize` per call, bit for bit: both run the
        compiled kernels of :mod:`.primitive_rows` over the batch. Every packaged primitive
        has a batched form; a primitive of one's own without one raises ValueError
        (linearize each call and use :meth:`RowBatch.stack`).
        """
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order}")
        p = as_matrix(position, "position", (None, None))
        N, d = p.shape
        A = np.asarray(input_map, dtype=float)
        if A.ndim != 3 or A.shape[:2] != (N, d) or not np.isfinite(A).all():
            raise ValueError(f"input_map must be a finite (N, d, m) = ({N}, {d}, m) array")
        c = np.zeros((N, d)) if drift is None else as_matrix(drift, "drift", (N, d))
        v = None
        if order == 2:
            if velocity is None:
                raise ValueError("order-2 kinematics need a velocity")
            v = as_matrix(velocity, "velocity", (N, d))
        if any(key != "default" for _, key in self.items):
            raise ValueError("linearize_batch takes one kinematics for every primitive")
        kin = Kinematics.trusted(p, v, A, c, order, boolean(constant_map, "constant_map"))
        if self._compiled:
            derivatives, a, b, degree, rate_a, rate_b = self._fill({"default": kin})
            return RowBatch(derivatives, a, b, degree, self.groups, rate_a, rate_b)
        pairs = [con._batch_parts(kin) for con, _ in self.items]
        parts = [part for part, _ in pairs]
        width = max(part[0].shape[-1] for part in parts)
        derivatives = np.concatenate(
            [
                part[0]
                if part[0].shape[-1] == width
                else np.concatenate(
                    (part[0], np.zeros((*part[0].shape[:-1], width - part[0].shape[-1]))),
                    axis=-1,
                )
                for part in parts
            ],
            axis=1,
        )
        a = np.concatenate([part[1] for part in parts], axis=1)
        b = np.concatenate([part[2] for part in parts], axis=1)
        degree = np.concatenate(
            [
                np.full(con.count, part[3], dtype=np.int64)
                for (con, _), part in zip(self.items, parts, strict=True)
            ]
        )
        rate_a = rate_b = None
        if kin.rated:
            rate_a = np.concatenate(
                [
                    np.zeros_like(part[1]) if r is None else r[0]
                    for part, (_, r) in zip(parts, pairs, strict=True)
                ],
                axis=1,
            )
            rate_b = np.concatenate(
                [
                    np.zeros_like(part[2]) if r is None else r[1]
                    for part, (_, r) in zip(parts, pairs, strict=True)
                ],
                axis=1,
            )
        return RowBatch(derivatives, a, b, degree, self.groups, rate_a, rate_b)

    def _fill(self, kinematics: Mapping[str, Kinematics]) -> FilledRows:
        """``(derivatives, a, b, relative degree, rate_a, rate_b)`` of the calls in
        ``kinematics`` (one call, or N with a leading batch axis), every primitive writing
        its rows into its slice (:meth:`CompiledConstraint._fill`). Rates (zero where a and
        b are constant) come with them where a sphere group is along rated kinematics, as
        :meth:`linearize` gives them."""
        if self._fused is not None:
            kin = kinematics.get(self._fused.key)
            if kin is not None:
                return self._fill_fused(kin)
        try:
            kins = [kinematics[key] for _, key in self.items]
        except KeyError as err:
            raise ValueError(
                f"no kinematics named {err.args[0]!r}; got {sorted(kinematics)}"
            ) from None
        arrays = {key: _batch_view(kin) for key, kin in kinematics.items()}
        orders = tuple(kin.order for kin in kins)
        degree = self._degrees.get(orders)
        if degree is None:
            degree = np.concatenate(
                [
                    np.full(con.count, con._degree(kin.order), dtype=np.int64)
                    for (con, *_), kin in zip(self._plan, kins, strict=True)
                ]
            )
            self._degrees[orders] = degree
        calls, _, inputs = next(iter(arrays.values()))[2].shape
        count = self._bounds[-1]
        derivatives = np.empty((calls, count, int(degree.max())))
        a = np.empty((calls, count, inputs))
        b = np.empty((calls, count))
        rated = self._unrated
        rate_a = rate_b = None
        if self._rated_rows:
            rated = [plan[5] and kin.rated for plan, kin in zip(self._plan, kins, strict=True)]
            if any(rated):
                rate_a, rate_b = np.zeros((calls, count, inputs)), np.zeros((calls, count))
        whole = len(self._plan) == 1
        for (con, key, dim, start, stop, _), kin, with_rates in zip(
            self._plan, kins, rated, strict=True
        ):
            rows = arrays[key]
            p, A = rows[0], rows[2]
            if p.shape[1] != dim:
                _check_dim(con, kin, dim)
            if A.shape[2] != inputs:
                raise ValueError(
                    f"kinematics {key!r} maps {A.shape[2]} inputs, others {inputs}: "
                    "every kinematics acts on the same input u"
                )
            if whole:
                con._fill(kin, rows, derivatives, a, b, (rate_a, rate_b) if with_rates else None)
                continue
            con._fill(
                kin,
                rows,
                derivatives[:, start:stop],
                a[:, start:stop],
                b[:, start:stop],
                (rate_a[:, start:stop], rate_b[:, start:stop]) if with_rates else None,  # type: ignore[index]
            )
        return derivatives, a, b, degree, rate_a, rate_b

    def _fill_fused(self, kin: Kinematics) -> FilledRows:
        """:meth:`_fill` of a set on one kinematics with at most one sphere group: every row
        in one call of :func:`~.primitive_rows.set_rows`."""
        fused = cast(_FusedSet, self._fused)
        p, v, A, c = _batch_view(kin)
        if p.shape[1] != fused.dim:
            _check_dim(self.items[0][0], kin, fused.dim)
        degree = self._degrees.get((kin.order,))
        if degree is None:
            degree = np.concatenate(
                [
                    np.full(con.count, con._degree(kin.order), dtype=np.int64)
                    for con, *_ in self._plan
                ]
            )
            self._degrees[(kin.order,)] = degree
        calls, count, inputs = p.shape[0], self._bounds[-1], A.shape[2]
        derivatives = np.empty((calls, count, int(degree.max())))
        a = np.empty((calls, count, inputs))
        b = np.empty((calls, count))
        spheres = fused.spheres
        rated = spheres is not None and kin.rated
        rate_a = np.zeros((calls, count, inputs)) if rated else None
        rate_b = np.zeros((calls, count)) if rated else None
        if spheres is None:
            motion, radii, sign = fused.no_spheres, fused.no_radii, 1.0
        else:
            motion = _per_call(spheres.centers, spheres.velocities, spheres.accelerations)
            radii, sign = spheres.radii, spheres.sign
        linear = fused.linear
        set_rows(
            fused.no_normals if linear is None else linear.normals,
            fused.no_offsets if linear is None else linear.offsets,
            fused.on_velocity,
            fused.linear_at,
            *motion,
            radii,
            sign,
            fused.sphere_at,
            p,
            v,
            A,
            c,
            kin.order,
            derivatives,
            a,
            b,
            rated,
            _NO_RATES_A if rate_a is None else rate_a,
            _NO_RATES_B if rate_b is None else rate_b,
        )
        return derivatives, a, b, degree, rate_a, rate_b

    def _linearize_uncertain(
        self, kinematics: Mapping[str, Kinematics], uncertain: Mapping[str, Bounded | Scenarios]
    ) -> ConstraintRows:
        unknown = set(uncertain) - self._group_names
        if unknown:
            raise ValueError(
                f"uncertain groups {sorted(unknown)} are not constraint groups of this set; "
                f"groups: {sorted(self._group_names)}"
            )
        parts, bounds = [], []
        for con, key in self.items:
            kin = kinematics.get(key)
            if kin is None:
                raise ValueError(f"no kinematics named {key!r}; got {sorted(kinematics)}")
            spec = uncertain.get(con.group)
            if spec is None:
                part, bound = con._parts(kin), None
            elif isinstance(spec, Bounded):
                part, bound = con._bounded_parts(kin, spec.radii(con.count))
            elif isinstance(spec, Scenarios):
                part, bound = con._scenario_parts(kin, spec.for_rows(con)), None
            else:
                raise ValueError(
                    f"uncertain[{con.group!r}] must be Bounded or Scenarios, got {spec!r}"
                )
            parts.append(part)
            bounds.append(bound)
        derivatives, a, b = _concatenate(parts)
        shapes = tuple((part[1].shape[0], part[3]) for part in parts)
        labels = self._uncertain_labels.get(shapes)
        if labels is None:  # row counts and degrees repeat from step to step: cache
            degree = np.concatenate([np.full(n, r, dtype=np.int64) for n, r in shapes])
            groups = np.concatenate(
                [
                    np.full(n, con.group, dtype=object)
                    for (n, _), (con, _) in zip(shapes, self.items, strict=True)
                ]
            )
            labels = self._uncertain_labels[shapes] = (degree, groups)
        degree, groups = labels
        return ConstraintRows.trusted(
            derivatives,
            a,
            b,
            degree,
            groups,
            stack_bounds(
                bounds,
                [part[1].shape[0] for part in parts],
                derivatives.shape[1],
                a.shape[1],
            ),
        )

    def values(self, positions: Mapping[str, PointState] | PointState) -> np.ndarray:
        """h of every constraint from ``(position, velocity)`` per kinematics name."""
        if not isinstance(positions, Mapping):
            positions = {"default": positions}
        return np.concatenate([con.values(*positions[key]) for con, key in self.items])


def _concatenate(parts: Sequence[RowParts]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if len(parts) == 1:
        return parts[0][:3]
    width = max(part[0].shape[1] for part in parts)
    derivatives = np.concatenate(
        [part[0] if part[0].shape[1] == width else _pad(part[0], width) for part in parts]
    )
    return (
        derivatives,
        np.concatenate([part[1] for part in parts]),
        np.concatenate([part[2] for part in parts]),
    )


def _pad(derivatives: np.ndarray, width: int) -> np.ndarray:
    out = np.zeros((derivatives.shape[0], width))
    out[:, : derivatives.shape[1]] = derivatives
    return out


class _FusedSet:
    """The layout of a :class:`ConstraintSet` of at most one linear primitive (half-spaces,
    a box, velocity limits) and at most one sphere group, on one kinematics, for
    :func:`~.primitive_rows.set_rows`: the rows each writes. Their geometry is read from
    the primitives at every call (a moved sphere, a changed bound)."""

    def __init__(self, cons: ConstraintSet) -> None:
        self.key = cons.items[0][1]
        self.dim = cast(CompiledConstraint, cons.items[0][0]).point_dim
        self.linear: HalfSpaces | VelocityLimits | None = None
        self.spheres: Spheres | None = None
        self.sphere_at = 0
        self.on_velocity = np.zeros(0, dtype=bool)
        self.linear_at = np.zeros(0, dtype=np.int64)
        for (con, _), start in zip(cons.items, cons._bounds[:-1], strict=True):
            if isinstance(con, Spheres):
                self.spheres, self.sphere_at = con, int(start)
                continue
            self.linear = cast(HalfSpaces | VelocityLimits, con)
            self.on_velocity = np.full(con.count, isinstance(con, VelocityLimits))
            self.linear_at = np.arange(start, start + con.count, dtype=np.int64)
        self.no_spheres = [np.zeros((1, 0, self.dim))] * 3
        self.no_radii = np.zeros(0)
        self.no_normals, self.no_offsets = np.zeros((0, self.dim)), np.zeros(0)

    @classmethod
    def of(cls, cons: ConstraintSet) -> _FusedSet | None:
        """The layout of ``cons``, or None where it does not apply (several kinematics,
        more than one linear primitive or sphere group, primitives of different dimension,
        a primitive that writes its rows its own way)."""
        keys = {key for _, key in cons.items}
        spheres = sum(isinstance(con, Spheres) for con, _ in cons.items)
        dims = {cast(CompiledConstraint, con).point_dim for con, _ in cons.items}
        if len(keys) != 1 or spheres > 1 or len(cons.items) - spheres > 1 or len(dims) != 1:
            return None
        fills = (HalfSpaces._fill, VelocityLimits._fill, Spheres._fill)
        if not all(getattr(type(con), "_fill", None) in fills for con, _ in cons.items):
            return None
        return cls(cons)


def _compiled(con: Constraint) -> bool:
    """Whether ``con``'s rows all come from :meth:`CompiledConstraint._fill` (a subclass that
    overrides how its rows are made keeps its own methods)."""
    kind = type(con)
    return isinstance(con, CompiledConstraint) and all(
        getattr(kind, name) is getattr(CompiledConstraint, name)
        for name in ("_parts", "_rated_parts", "_batch_parts", "linearize")
    )


def _check_dim(con: Constraint, kin: Kinematics, dim: int) -> None:
    if kin.dim != dim:
        raise ValueError(
            f"{type(con).__name__} is defined in {dim} dimensions but the kinematics have {kin.dim}"
        )


def _broadcast(value: ArrayLike, name: str, count: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    arr = np.full(count, float(arr)) if arr.ndim == 0 else arr.ravel()
    return as_vector(arr, name, count)


def _as_rows(value: ArrayLike, name: str, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        arr = arr.reshape(shape) if arr.size == shape[0] * shape[1] else arr
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {np.asarray(value).shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr
