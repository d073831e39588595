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
from typing import TYPE_CHECKING, Literal, cast, overload

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_matrix, as_vector, boolean
from .batch import RowBatch
from .rows import ConstraintRows, UncertaintyBounds, stack_bounds, stack_rates
from .satisfaction import Bounded, Scenarios
from .uncertainty_bounds import half_space_bounds, sphere_bounds

#: ``(derivatives, a, b, relative_degree)`` of a primitive's rows.
RowParts = tuple[np.ndarray, np.ndarray, np.ndarray, int]
#: ``(rate_a, rate_b)``: the rate of the pseudo input under the held input.
Rates = tuple[np.ndarray, np.ndarray]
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


class HalfSpaces(Constraint):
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

    def _parts(self, kin: Kinematics) -> RowParts:
        _check_dim(self, kin, self.normals.shape[1])
        n = self.normals
        h = n @ kin.position - self.offsets
        a = n @ kin.input_map
        b = n @ kin.drift
        if kin.order == 1:
            return h[:, None], a, b, 1
        return np.column_stack((h, n @ kin.velocity)), a, b, 2

    def _batch_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        _check_dim(self, kin, self.normals.shape[1])
        n = self.normals
        h = np.einsum("nd,ld->nl", kin.position, n) - self.offsets
        a = np.einsum("ld,ndm->nlm", n, kin.input_map)
        b = np.einsum("nd,ld->nl", kin.drift, n)
        if kin.order == 1:
            return (h[..., None], a, b, 1), None
        dh = np.einsum("nd,ld->nl", cast(np.ndarray, kin.velocity), n)
        return (np.stack((h, dh), axis=-1), a, b, 2), None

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


class VelocityLimits(Constraint):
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

    def _parts(self, kin: Kinematics) -> RowParts:
        _check_dim(self, kin, self.normals.shape[1])
        if kin.order != 2:
            raise ValueError(
                "velocity limits on order-1 kinematics constrain the input directly "
                "(relative degree 0); use input bounds instead"
            )
        h = self.normals @ kin.velocity - self.offsets
        return h[:, None], self.normals @ kin.input_map, self.normals @ kin.drift, 1


class Spheres(Constraint):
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

    def _parts(self, kin: Kinematics) -> RowParts:
        _check_dim(self, kin, self.dim)
        return _sphere_parts(
            kin, self.centers, self.velocities, self.accelerations, self.radii, self.sign
        )[:4]

    def _rated_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        """The rows and h^(3) of the spheres under the held input, :func:`_sphere_rates`."""
        _check_dim(self, kin, self.dim)
        derivatives, a, b, degree, _, rates = _sphere_parts(
            kin, self.centers, self.velocities, self.accelerations, self.radii, self.sign, True
        )
        return (derivatives, a, b, degree), rates

    def _batch_parts(self, kin: Kinematics) -> tuple[RowParts, Rates | None]:
        """N calls' rows by :func:`_sphere_parts` with a batch axis (the centres are the
        same in every call)."""
        _check_dim(self, kin, self.dim)
        velocity = None if kin.velocity is None else kin.velocity[:, None, :]
        batched = Kinematics.trusted(
            kin.position[:, None, :],
            velocity,
            kin.input_map,
            kin.drift[:, None, :],
            kin.order,
            kin.constant_map,
        )
        if kin.rated:
            derivatives, a, b, degree, _, rates = _sphere_parts(
                batched,
                self.centers,
                self.velocities,
                self.accelerations,
                self.radii,
                self.sign,
                True,
            )
            return (derivatives, a, b, degree), rates
        parts = _sphere_parts(
            batched, self.centers, self.velocities, self.accelerations, self.radii, self.sign
        )
        return parts[:4], None

    def _bounded_parts(
        self, kin: Kinematics, radius: np.ndarray
    ) -> tuple[RowParts, UncertaintyBounds]:
        """(4.36)-(4.40): the centres lie within ``radius`` of the nominal ones, see
        :mod:`.bounds`."""
        _check_dim(self, kin, self.dim)
        derivatives, a, b, degree, X = _sphere_parts(
            kin, self.centers, self.velocities, self.accelerations, self.radii, self.sign
        )
        if kin.order == 2:
            bounds = sphere_bounds(self.sign, X[:, 0], X[:, 1], X[:, 2], kin.input_map, radius)
        else:
            bounds = sphere_bounds(self.sign, X[:, 0], None, -X[:, 2], kin.input_map, radius)
        return (derivatives, a, b, degree), bounds

    def _scenario_parts(self, kin: Kinematics, offsets: np.ndarray) -> RowParts:
        """Rows of every scenario centre c_bar + Delta_s in one vectorized pass (4.26)."""
        _check_dim(self, kin, self.dim)
        n = offsets.shape[0]
        centers = (self.centers[None] + offsets).reshape(-1, self.dim)
        return _sphere_parts(
            kin,
            centers,
            np.tile(self.velocities, (n, 1)),
            np.tile(self.accelerations, (n, 1)),
            np.tile(self.radii, n),
            self.sign,
        )[:4]


@overload
def _sphere_parts(
    kin: Kinematics,
    centers: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
    radii: np.ndarray,
    sign: float,
    rates: Literal[False] = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]: ...


@overload
def _sphere_parts(
    kin: Kinematics,
    centers: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
    radii: np.ndarray,
    sign: float,
    rates: Literal[True],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, Rates]: ...


def _sphere_parts(
    kin: Kinematics,
    centers: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
    radii: np.ndarray,
    sign: float,
    rates: bool = False,
) -> (
    tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]
    | tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, Rates]
):
    """Rows of spheres h = sign (r - ||p - eta||), plus the stacked (e, e', c - eta'') rows;
    with ``rates`` (order 2) also ``(rate_a, rate_b)`` of :func:`_sphere_rates`.

    Shape-generic: ``kin``'s arrays may carry a leading batch axis (position ``(N, 1, d)``,
    input map ``(N, d, m)``, see :meth:`ConstraintSet.linearize_batch`); the rows then have
    one too."""
    dim = centers.shape[-1]
    e = np.subtract(kin.position, centers)
    # Rows e, e' and c - eta'' per sphere; one batched Gram product gives every dot
    # product the rows need (e.e, e.e', e.(c - eta''), e'.e').
    X = np.empty((*e.shape[:-1], 3, dim))
    X[..., 0, :] = e
    e = X[..., 0, :]
    if kin.order == 2:
        # order-2 kinematics always have a velocity (Kinematics checks it)
        np.subtract(cast(np.ndarray, kin.velocity), velocities, out=X[..., 1, :])
        np.subtract(kin.drift, accelerations, out=X[..., 2, :])
    else:
        X[..., 1, :] = 0.0
        np.subtract(velocities, kin.drift, out=X[..., 2, :])
    gram = X[..., :2, :] @ np.swapaxes(X, -1, -2)  # (..., 2, 3)
    squared = gram[..., 0, 0]
    if squared.min() < 1e-24:
        # At the centre the direction is undefined; any unit direction keeps rows finite.
        coincident = squared < 1e-24
        e[coincident] = 0.0
        e[coincident, 0] = 1e-12
        gram = X[..., :2, :] @ np.swapaxes(X, -1, -2)
        squared = gram[..., 0, 0]
    inv = 1.0 / np.sqrt(squared)
    # keep-out rows: h = r - d, h' = -d', h'' = -d''; keep-in rows: the negatives.
    h = radii - squared * inv
    a = (e * (-inv)[..., None]) @ kin.input_map
    if kin.order == 1:
        # h' = -e.(A u + c - eta')/d
        return (*_signed(sign, h[..., None], a, gram[..., 0, 2] * inv, 1), X)
    radial = gram[..., 0, 1] * inv  # d' = e.e'/d
    # d'' = e.e''/d + ||e'||^2/d - (e.e')^2/d^3 with e'' = A u + c - eta''.
    b = (radial * radial - gram[..., 1, 1] - gram[..., 0, 2]) * inv
    derivatives = np.empty((*h.shape, 2))
    derivatives[..., 0] = h
    derivatives[..., 1] = -radial
    if rates:
        return (
            *_signed(sign, derivatives, a, b, 2),
            X,
            _sphere_rates(X, gram, inv, radial, kin.input_map, sign),
        )
    return (*_signed(sign, derivatives, a, b, 2), X)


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


def _sphere_rates(
    X: np.ndarray,
    gram: np.ndarray,
    inv: np.ndarray,
    radial: np.ndarray,
    input_map: np.ndarray,
    sign: float,
) -> Rates:
    """Rate of the pseudo input of h = sign (r - ||e||) with e'' = A u + c - eta'' held:
    ``(rate_a (k, m), rate_b (k,))`` from the stacked (e, e', c - eta'') rows ``X``, their
    Gram products, 1/d and d' of :func:`_sphere_parts` (order 2), by :func:`sphere_rate_terms`
    with A and c constant under the held input (``constant_map``; the centre's jerk is not
    known and taken as zero): rate_a = sign gain^T A, rate_b = sign (gain^T (c - eta'') +
    drift).
    """
    w = X[..., 1, :] - X[..., 0, :] * (radial * inv)[..., None]  # tangential relative velocity
    ww = np.maximum(gram[..., 1, 1] - radial * radial, 0.0)  # ||e'||^2 - (e.e')^2/d^2
    gain, drift = sphere_rate_terms(w, inv, gram[..., 0, 1], ww)
    rate_a = sign * (gain @ input_map)
    rate_b = sign * (np.einsum("...j,...j->...", gain, X[..., 2, :]) + drift)
    return rate_a, rate_b


def _signed(
    sign: float, derivatives: np.ndarray, a: np.ndarray, b: np.ndarray, degree: int
) -> RowParts:
    if sign > 0:
        return derivatives, a, b, degree
    return -derivatives, -a, -b, degree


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

        The rows are those of :meth:`linearize` per call, to rounding: the products run
        over the batch (``numpy.einsum`` and stacked matrix products) instead of one call's
        matrix-vector products. Half-spaces, boxes and spheres have a batched form; other
        primitives raise ValueError (linearize each call and use :meth:`RowBatch.stack`).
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
