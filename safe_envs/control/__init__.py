"""The thesis's control methods, framework-free (numpy, scipy, qpsolvers, numba only).

constraints -> rows -> conditions -> projection:

* :mod:`.constraints` -- primitives (half-spaces, boxes, spheres with moving centres, joint and
  velocity limits) linearized along a :class:`Kinematics` into :class:`ConstraintRows`;
* :mod:`.invariance`, :mod:`.sampled`, :mod:`.barrier` -- the conditions of invariance control
  (sec. 3.1), its sampled-time variant (sec. 3.2.2) and CBF-based control (sec. 3.3);
* :mod:`.projection` -- the projection (3.31)/(3.38) with QP backends and fallbacks;
* :class:`CorrectiveControl` -- all of it behind one ``filter(u_nominal, rows)`` call, and
  ``filter_batch`` for N calls on a :class:`RowBatch`; the common calls run in the compiled
  kernel of :mod:`.kernel`;
* :class:`AugmentedInvarianceControl` -- augmented invariance control (sec. 3.2.1);
* :mod:`.uncertainty`, :mod:`.satisfaction`, :mod:`.uncertainty_bounds` -- uncertain
  constraint parameters (ch. 4): models, robust / probabilistic / scenario satisfaction, the
  bounds of Lemma 4.1;
* :mod:`.shared` -- shared constraint satisfaction of several agents (ch. 5): priority
  communities, active agents, weights (5.6), the per-agent conditions (5.4), traps, and
  :class:`~.shared.SharedCorrectiveControl`.
"""

from .augmented import AugmentedInvarianceControl
from .batch import BatchReport, RowBatch
from .boundedness import BoundednessCondition, LyapunovRate
from .constraints import (
    Box,
    Constraint,
    ConstraintSet,
    HalfSpaces,
    JointPositionLimits,
    Kinematics,
    Spheres,
    VelocityLimits,
)
from .corrective import CorrectiveControl
from .errors import SafeEnvsError, SolverNotFound
from .invariance import corrective_pseudo_input, invariance_function
from .projection import Projection, Projector
from .report import FilterReport
from .rows import ConstraintRows, UncertaintyBounds
from .satisfaction import Bounded, Probabilistic, Robust, Scenario, Scenarios
from .uncertainty import (
    BallUncertainty,
    BoxUncertainty,
    GaussianUncertainty,
    RadialUncertainty,
    SampledUncertainty,
    scenario_count,
)

__all__ = [
    "AugmentedInvarianceControl",
    "BallUncertainty",
    "BatchReport",
    "Bounded",
    "BoundednessCondition",
    "Box",
    "BoxUncertainty",
    "Constraint",
    "ConstraintRows",
    "ConstraintSet",
    "CorrectiveControl",
    "FilterReport",
    "GaussianUncertainty",
    "HalfSpaces",
    "JointPositionLimits",
    "Kinematics",
    "LyapunovRate",
    "Probabilistic",
    "Projection",
    "Projector",
    "RadialUncertainty",
    "Robust",
    "RowBatch",
    "SafeEnvsError",
    "SampledUncertainty",
    "Scenario",
    "Scenarios",
    "SolverNotFound",
    "Spheres",
    "UncertaintyBounds",
    "VelocityLimits",
    "corrective_pseudo_input",
    "invariance_function",
    "scenario_count",
]
