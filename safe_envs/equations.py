"""Where each thesis equation lives: the registry behind docs/equations.md.

Every numbered item of the thesis that the package computes -- equations "(3.74)",
definitions, assumptions the code relies on, lemmas, theorems, corollaries, remarks, examples,
Algorithms 1 and 2 -- is declared in :data:`IMPLEMENTED` with the functions, classes, methods
("safe_envs.module:Qualname") or modules ("safe_envs.module") that implement it. Items the
package cites without computing them (guarantees of laws implemented elsewhere, properties the
code relies on, illustrations) are declared in :data:`CITED_NOT_IMPLEMENTED` with the reason.
Both are written by hand. :func:`scan_package` finds the citations in the package's
docstrings, comments and strings, and tests/test_equations.py requires that every target
resolves, that each target's own text (:func:`target_text`) cites its item, that every
citation in the package is declared, and that docs/equations.md is what :func:`render`
prints::

    python -m safe_envs.equations                            # print the page
    python -m safe_envs.equations --write docs/equations.md  # write it

Citations are normalized to the thesis's spelling: "(3.74)", "eq. 3.74" and "Eq. (3.74)" are
"(3.74)"; ranges expand ("(3.10)-(3.13)", "Defs. 5.2-5.5"); "Thm. 3.5" is "Theorem 3.5",
"Def. 5.7" is "Definition 5.7". Tables and figures are results of the reproductions, not
items: they are not scanned.
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib
import inspect
import io
import re
import sys
import textwrap
import tokenize
import types
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

PACKAGE_ROOT = Path(__file__).resolve().parent
#: The page this module writes, relative to the repository root.
PAGE = "docs/equations.md"
COMMAND = "python -m safe_envs.equations --write docs/equations.md"

# ---------------------------------------------------------------------------------------------
# Citations: how the package spells them, and their one normal form

#: An equation number: chapters 2-5 and the appendix number their equations from 1.
_EQUATION = r"(?:[2-5]|A)\.[1-9]\d?"
#: A numbered item: "3.5", a corollary's "4.2.1", an algorithm's "1".
_NUMBER = r"(?:(?:[1-6]|A)\.[1-9]\d?(?:\.[1-9])?|[1-9])"
_DASH = r"(?:\u2013|\u2014|-|\bto\b)"  # en dash, em dash, hyphen, "to"
_JOIN = rf"\s*(?:,|/|&|\band\b|\bor\b|{_DASH})\s*"
#: A number ends where no digit (after an optional dot) or letter follows: "Theorem 3.5."
#: is Theorem 3.5, "eq. 3.745" is no equation.
_END = r"(?!\.?\d|\w)"

#: How the package spells each kind of numbered item -> the thesis's name for it.
ITEM_KINDS: dict[str, str] = {
    **dict.fromkeys(("Theorem", "Theorems", "Thm.", "Thm"), "Theorem"),
    **dict.fromkeys(("Lemma", "Lemmas", "Lem."), "Lemma"),
    **dict.fromkeys(("Corollary", "Corollaries", "Cor."), "Corollary"),
    **dict.fromkeys(("Definition", "Definitions", "Def.", "Defs."), "Definition"),
    **dict.fromkeys(("Remark", "Remarks", "Rem."), "Remark"),
    **dict.fromkeys(("Assumption", "Assumptions"), "Assumption"),
    **dict.fromkeys(("Example", "Examples", "Ex."), "Example"),
    **dict.fromkeys(("Algorithm", "Algorithms", "Alg.", "Algs."), "Algorithm"),
}
#: The order of the kinds on the page, after the equations of a section.
_KIND_ORDER = (
    "Definition",
    "Assumption",
    "Lemma",
    "Theorem",
    "Corollary",
    "Remark",
    "Example",
    "Algorithm",
)
_KIND = "|".join(re.escape(k) for k in sorted(ITEM_KINDS, key=len, reverse=True))
_ITEM = re.compile(
    rf"(?<![\w.])(?P<kind>{_KIND})(?!\w)\s*"
    rf"(?P<numbers>{_NUMBER}{_END}(?:{_JOIN}{_NUMBER}{_END})*)"
)
_PREFIXED_EQUATIONS = re.compile(
    rf"(?<!\w)(?i:eqs?|equations?)(?!\w)\.?\s*"
    rf"(?P<numbers>\(?{_EQUATION}{_END}\)?(?:{_JOIN}\(?{_EQUATION}{_END}\)?)*)"
)
_PARENTHESIZED_EQUATIONS = re.compile(
    rf"\((?P<first>{_EQUATION})(?:\)\s*{_DASH}\s*\(|\s*{_DASH}\s*)(?P<last>{_EQUATION})\)"
    rf"|\((?P<single>{_EQUATION})\)"
)
_LIST_PART = re.compile(rf"(?P<number>{_NUMBER})|(?P<dash>{_DASH})")
#: The longest range that is expanded ("(3.10)-(3.13)" is four equations).
_MAX_RANGE = 12


def _expand(first: str, last: str) -> list[str]:
    """The numbers from ``first`` to ``last`` when both differ only in their last part."""
    head, _, start = first.rpartition(".")
    last_head, _, stop = last.rpartition(".")
    if head != last_head or not 0 < int(stop) - int(start) <= _MAX_RANGE:
        return [first, last]
    prefix = f"{head}." if head else ""
    return [f"{prefix}{n}" for n in range(int(start), int(stop) + 1)]


def _numbers(text: str) -> list[str]:
    """The numbers of a list such as "2.4-2.6, 3.1 and 3.2", ranges expanded."""
    numbers: list[str] = []
    pending_range = False
    for part in _LIST_PART.finditer(text):
        if part.group("dash"):
            pending_range = bool(numbers)
            continue
        number = part.group("number")
        if pending_range:
            numbers[-1:] = _expand(numbers[-1], number)
        else:
            numbers.append(number)
        pending_range = False
    return numbers


def _equation(number: str) -> str:
    return f"({number})"


def find_citations(text: str) -> list[str]:
    """The thesis items that ``text`` cites, in normal form, in order, each once.

    Equations are found in parentheses ("(3.74)", "(3.10)-(3.13)") or after "eq." /
    "eqs." / "equation" ("eq. 3.74"); a bare number is not an equation (it may be a section, a
    value). Items need their kind ("Theorem 3.5", "Thm. 3.5", "Assumptions 2.4-2.6").
    """
    found: dict[str, None] = {}
    for match in _PARENTHESIZED_EQUATIONS.finditer(text):
        if match.group("single"):
            found[_equation(match.group("single"))] = None
        else:
            for number in _expand(match.group("first"), match.group("last")):
                found[_equation(number)] = None
    for match in _PREFIXED_EQUATIONS.finditer(text):
        for number in _numbers(match.group("numbers")):
            found[_equation(number)] = None
    for match in _ITEM.finditer(text):
        kind = ITEM_KINDS[match.group("kind")]
        for number in _numbers(match.group("numbers")):
            if (kind == "Algorithm") == ("." not in number):  # "Algorithm 1", "Theorem 3.5"
                found[f"{kind} {number}"] = None
    return list(found)


def normalize(citation: str) -> str:
    """One citation in its normal form: "eq. 3.74" and "3.74" -> "(3.74)", "Thm. 3.5" ->
    "Theorem 3.5". Raises ValueError when ``citation`` is not exactly one item."""
    text = citation.strip()
    if re.fullmatch(_EQUATION, text):
        return _equation(text)
    items = find_citations(text)
    if len(items) != 1:
        raise ValueError(f"{citation!r} is not one thesis item (found {items})")
    return items[0]


def _sort_key(item: str) -> tuple[int, tuple[int, ...]]:
    """Equations first, then the named items in :data:`_KIND_ORDER`; by number within each."""
    if item.startswith("("):
        kind, number = -1, item[1:-1]
    else:
        name, number = item.split(" ")
        kind = _KIND_ORDER.index(name)
    return kind, tuple(100 if part == "A" else int(part) for part in number.split("."))


# ---------------------------------------------------------------------------------------------
# Scanning the package


@dataclass(frozen=True)
class Citation:
    """One citation of a thesis item: the item, the file (relative to the package's parent
    directory, e.g. "safe_envs/control/barrier.py") and the line."""

    item: str
    path: str
    line: int


def _texts(source: str) -> Iterator[tuple[int, str]]:
    """(first line, text) of every comment and string literal of a Python source."""
    text_tokens = {tokenize.COMMENT, tokenize.STRING}
    fstring_middle = getattr(tokenize, "FSTRING_MIDDLE", None)  # Python >= 3.12
    if fstring_middle is not None:
        text_tokens.add(fstring_middle)
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type in text_tokens:
            yield token.start[0], token.string


def scan_source(source: str, path: str) -> list[Citation]:
    """The citations in the comments and strings of one Python source, one per item and line."""
    citations: dict[Citation, None] = {}
    for first_line, text in _texts(source):
        in_text: set[str] = set()
        for offset, line in enumerate(text.split("\n")):
            for item in find_citations(line):
                citations[Citation(item, path, first_line + offset)] = None
                in_text.add(item)
        # An item split over two lines ("Theorem\n3.5") is cited where its text starts.
        for item in find_citations(" ".join(text.split())):
            if item not in in_text:
                citations[Citation(item, path, first_line)] = None
    return list(citations)


def package_files(root: Path = PACKAGE_ROOT) -> list[Path]:
    """Every Python file of the package but this one (whose strings name every item), sorted."""
    this = Path(__file__).resolve()
    return sorted(file for file in root.rglob("*.py") if file.resolve() != this)


def scan_package(root: Path = PACKAGE_ROOT) -> list[Citation]:
    """Every citation in every Python file under ``root`` (the package by default)."""
    citations: list[Citation] = []
    for file in package_files(root):
        relative = file.relative_to(root.parent).as_posix()
        citations.extend(scan_source(file.read_text(encoding="utf-8"), relative))
    return citations


# ---------------------------------------------------------------------------------------------
# The registry


@dataclass(frozen=True)
class Implementation:
    """A thesis item the package computes: its section, what it is, and the targets --
    "safe_envs.module:Qualname" for a function, class or method, "safe_envs.module" for a
    module -- whose own text cites it (see :func:`target_text`)."""

    section: str
    what: str
    targets: tuple[str, ...]


@dataclass(frozen=True)
class CitedOnly:
    """A thesis item the package cites without computing it, and why."""

    section: str
    what: str
    reason: str


#: Chapter titles of the thesis.
CHAPTERS: dict[str, str] = {
    "2": "Problem Setting",
    "3": "Control Methods for Guaranteed Constraint Satisfaction",
    "4": "Satisfaction of Constraints with Uncertain Parameters",
    "5": "Sharing Control in Multi-Agent Systems",
}
#: Titles of the sections the registry's items come from.
SECTIONS: dict[str, str] = {
    "2.1": "System",
    "2.2": "Constraints",
    "2.2.1": "Input/Output-linearization",
    "2.2.2": "Uncertain Parameters",
    "2.3": "Task-oriented Control",
    "3.1.1": "Input/Output-linearization",
    "3.1.2": "Prediction of the Constraint Output",
    "3.1.3": "Invariance Functions and Invariant Set",
    "3.1.4": "Corrective Control for the Input/Output-linearized System",
    "3.1.5": "Corrective Control",
    "3.1.6": "Control Properties",
    "3.2.1": "Augmented Invariance Control",
    "3.2.2": "Control in Sampled Time",
    "3.3.1": "Alternative Constraint Definition",
    "3.3.2": "Control Barrier Functions",
    "3.3.4": "Corrective Control",
    "3.4.1": "Experimental Evaluation: Setup",
    "3.5": "Discussion",
    "4.1": "Robust Constraint Satisfaction",
    "4.1.1": "Robust Invariance Control",
    "4.1.2": "Robust CBF-based Control",
    "4.2": "Probabilistic Constraint Satisfaction",
    "4.2.1": "Probabilistic Invariance Control",
    "4.2.2": "Probabilistic CBF-based Control",
    "4.3": "Scenario-based Constraint Satisfaction",
    "4.3.1": "Scenario Invariance Control",
    "4.3.2": "Scenario CBF-based Control",
    "4.4": "Combination of Approaches",
    "4.5.1": "Numerical Example: System and Constraints",
    "4.5.2": "Numerical Example: Control Derivation",
    "5.1": "Shared Constraint Satisfaction",
    "5.1.1": "Centralized Implementation",
    "5.1.2": "Distributed Implementation",
    "5.2.2": "Priority Community Assignment",
    "5.2.3": "Priority Share Assignment",
    "5.3.1": "Agents in Different Priority Communities",
    "5.3.3": "Experimental Evaluation",
}

#: The modules of the targets, each named once: a module that moves is one edit here.
ROWS = "safe_envs.control.rows"
CONSTRAINTS = "safe_envs.control.constraints"
PRIMITIVE_ROWS = "safe_envs.control.primitive_rows"
INVARIANCE = "safe_envs.control.invariance"
PROJECTION = "safe_envs.control.projection"
CORRECTIVE = "safe_envs.control.corrective"
KERNEL = "safe_envs.control.kernel"
REPORT = "safe_envs.control.report"
BOUNDEDNESS = "safe_envs.control.boundedness"
AUGMENTED = "safe_envs.control.augmented"
SAMPLED = "safe_envs.control.sampled"
HIGH_DEGREE = "safe_envs.control.high_degree"
HELD_BARRIER = "safe_envs.control.held_barrier"
ALGORITHM1 = "safe_envs.control.algorithm1"
SAMPLED_BARRIER = "safe_envs.control.sampled_barrier"
BARRIER = "safe_envs.control.barrier"
BOUNDS = "safe_envs.control.uncertainty_bounds"
UNCERTAINTY = "safe_envs.control.uncertainty"
SATISFACTION = "safe_envs.control.satisfaction"
AGENT_ROWS = "safe_envs.control.shared.agent_rows"
SHARING = "safe_envs.control.shared.communities"
SHARED = "safe_envs.control.shared.control"
CENTRALIZED = "safe_envs.control.shared.centralized"
DISTRIBUTED = "safe_envs.control.shared.distributed"
STATE = "safe_envs.control.shared.state"
PLANAR = "safe_envs.control.shared.planar"
TRAPS = "safe_envs.control.shared.traps"
PRIORITIES = "safe_envs.control.shared.priorities"
MODELS = "safe_envs.models"
GENERIC = "safe_envs.models.generic"
POINT_MASS = "safe_envs.models.point_mass"
IIWA = "safe_envs.envs.iiwa"
REACH_TORQUE = "safe_envs.envs.reach_torque"
POINT_MASS_ENV = "safe_envs.envs.point_mass"
SWARM = "safe_envs.multiagent.swarm_v0"
DUAL_ARM = "safe_envs.multiagent.dual_arm_v0"
NOMINAL = "safe_envs.agents.nominal"
EXAMPLES = "safe_envs.experiments.examples"
PENDULUM = "safe_envs.experiments.pendulum"
CHATTERING = "safe_envs.experiments.chattering"
UNCERTAIN_SPHERES = "safe_envs.experiments.uncertain_spheres"

IMPLEMENTED: dict[str, Implementation] = {
    "(2.1)": Implementation("2.1", "control-affine system x' = f(x) + G(x) u", (MODELS,)),
    "(2.4)": Implementation(
        "2.1",
        "robot dynamics M(q) q'' + C(q, q') q' + g(q) = tau",
        (
            f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",
            f"{IIWA}:IiwaArm.mass_matrix",
        ),
    ),
    "(2.5)": Implementation(
        "2.1",
        "robot dynamics as a control-affine system in x = (q, q')",
        (f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",),
    ),
    "(2.6)": Implementation(
        "2.2",
        "linear constraint h = eta_a^T x - eta_b",
        (f"{CONSTRAINTS}:HalfSpaces", f"{PRIMITIVE_ROWS}:linear_rows"),
    ),
    "(2.9)": Implementation(
        "2.2",
        "spherical constraint, outside admissible: h = eta_r - ||x - eta_m||",
        (f"{CONSTRAINTS}:Spheres",),
    ),
    "(2.10)": Implementation(
        "2.2",
        "spherical constraint, inside admissible: h = ||x - eta_m|| - eta_r",
        (f"{CONSTRAINTS}:Spheres",),
    ),
    "(2.14)": Implementation(
        "2.2.1",
        "I/O-linearization z_i = y_c,i^(r_i) = a_c,i^T u + b_c,i (Lie derivatives)",
        (GENERIC,),
    ),
    "(2.17)": Implementation(
        "2.2.2",
        "uncertain constraint parameters x_eta = x_eta_bar + Delta_eta",
        (UNCERTAINTY,),
    ),
    "(2.19)": Implementation(
        "2.3",
        "input error e_u = u_c - u",
        (f"{ROWS}:ConstraintRows.with_input_error",),
    ),
    "(2.21)": Implementation(
        "2.3",
        "task-space position p = f_p(q)",
        (f"{CONSTRAINTS}:Kinematics.task_space",),
    ),
    "(2.22)": Implementation(
        "2.3",
        "task-space velocity p' = J(q) q'",
        (
            f"{CONSTRAINTS}:Kinematics.task_space",
            f"{IIWA}:IiwaArm.jacobian",
        ),
    ),
    "(2.24)": Implementation(
        "2.3",
        "Cartesian impedance control tau_no",
        (
            f"{NOMINAL}:ReachTorqueImpedance",
            f"{NOMINAL}:ReachImpedance",
        ),
    ),
    "Definition 2.1": Implementation(
        "2.2",
        "constraint function y_c = h_c(x, eta): < 0 adheres, = 0 on, > 0 violates",
        (
            f"{GENERIC}:ControlAffineModel",
            f"{ROWS}:ConstraintRows.h",
        ),
    ),
    "(3.1)": Implementation(
        "3.1.1",
        "I/O-linearization of constraint i: z_i = h^(r_i) = a_c,i^T u + b_c,i",
        (
            f"{ROWS}:ConstraintRows",
            CONSTRAINTS,
            GENERIC,
        ),
    ),
    "(3.2)": Implementation(
        "3.1.1",
        "a_c,i of a velocity constraint (r_i = 1) of a robot",
        (
            f"{CONSTRAINTS}:VelocityLimits",
            f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",
        ),
    ),
    "(3.3)": Implementation(
        "3.1.1",
        "b_c,i of a velocity constraint (r_i = 1) of a robot",
        (
            f"{CONSTRAINTS}:VelocityLimits",
            f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",
        ),
    ),
    "(3.4)": Implementation(
        "3.1.1",
        "a_c,i of a position constraint (r_i = 2) of a robot",
        (
            f"{CONSTRAINTS}:JointPositionLimits",
            f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",
        ),
    ),
    "(3.5)": Implementation(
        "3.1.1",
        "b_c,i of a position constraint (r_i = 2) of a robot",
        (
            f"{CONSTRAINTS}:JointPositionLimits",
            f"{CONSTRAINTS}:Kinematics.from_joint_dynamics",
        ),
    ),
    "(3.8)": Implementation(
        "3.1.2",
        "the constraint output after dt: Taylor part of the chain plus the integrated z_i",
        (f"{HIGH_DEGREE}:output_peak",),
    ),
    "(3.9)": Implementation(
        "3.1.2",
        "prediction y_c,i(t + dt) under constant z_i",
        (f"{HIGH_DEGREE}:output_peak",),
    ),
    "(3.10)": Implementation(
        "3.1.3",
        "invariance function Phi_i = max_{dt >= 0} p_i(gamma_i, dt)",
        (f"{INVARIANCE}:invariance_function",),
    ),
    "(3.11)": Implementation(
        "3.1.3",
        "prediction polynomial p_i(gamma_i, dt) under z_i = gamma_i",
        (
            f"{INVARIANCE}:prediction_polynomial",
            f"{INVARIANCE}:invariance_function",
        ),
    ),
    "(3.12)": Implementation(
        "3.1.3",
        "invariance function for r_i = 1: Phi_i = h_c,i",
        (
            f"{INVARIANCE}:invariance_function",
            f"{KERNEL}:invariance_value",
        ),
    ),
    "(3.13)": Implementation(
        "3.1.3",
        "invariance function for r_i = 2: h - h'^2 / (2 gamma) while h' > 0",
        (
            f"{INVARIANCE}:invariance_function",
            f"{KERNEL}:invariance_value",
        ),
    ),
    "(3.16)": Implementation(
        "3.1.4",
        "corrective pseudo input z_c,i (gamma_i, 0 or z_no,i by the sets N_a ... N_d)",
        (
            f"{INVARIANCE}:corrective_pseudo_input",
            f"{KERNEL}:corrective_value",
        ),
    ),
    "(3.17)": Implementation(
        "3.1.4",
        "set N_a,i: Phi_i > 0 and the free motion does not fall",
        (
            f"{INVARIANCE}:corrective_pseudo_input",
            f"{INVARIANCE}:free_motion_sign",
        ),
    ),
    "(3.18)": Implementation(
        "3.1.4",
        "set N_b,i: Phi_i(gamma_i) = 0 and Phi_i(0) > 0",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.19)": Implementation(
        "3.1.4",
        "set N_c,i: Phi_i(gamma_i) = 0 and Phi_i(0) <= 0",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.20)": Implementation(
        "3.1.4",
        "set N_d,i: Phi_i > 0 and the free motion falls",
        (
            f"{INVARIANCE}:corrective_pseudo_input",
            f"{INVARIANCE}:free_motion_sign",
        ),
    ),
    "(3.21)": Implementation(
        "3.1.4",
        "z_c,i for r_i = 1",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.22)": Implementation(
        "3.1.4",
        "z_c,i for r_i = 2",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.23)": Implementation(
        "3.1.4",
        "set N_1a,i: h > 0 (r_i = 1)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.24)": Implementation(
        "3.1.4",
        "set N_1c,i: h = 0 (r_i = 1)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.25)": Implementation(
        "3.1.4",
        "set N_2a,i: h > h'^2 / (2 gamma), h' >= 0 (r_i = 2)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.26)": Implementation(
        "3.1.4",
        "set N_2b,i: h = h'^2 / (2 gamma), h' > 0 (r_i = 2)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.27)": Implementation(
        "3.1.4",
        "set N_2c,i: h = 0, h' = 0 (r_i = 2)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.28)": Implementation(
        "3.1.4",
        "set N_2d,i: h > 0, h' < 0 (r_i = 2, coasting)",
        (f"{INVARIANCE}:corrective_pseudo_input",),
    ),
    "(3.29)": Implementation(
        "3.1.5",
        "active set B_act = {i : Phi_i >= 0}",
        (
            f"{CORRECTIVE}:CorrectiveControl._continuous",
            f"{KERNEL}:_filter_one",
        ),
    ),
    "(3.31)": Implementation(
        "3.1.5",
        "corrective control: argmin C(u, u_no) s.t. a_c,i^T u + b_c,i <= z_c,i on B_act",
        (
            PROJECTION,
            f"{CORRECTIVE}:CorrectiveControl.filter",
        ),
    ),
    "(3.32)": Implementation("3.1.5", "cost C = ||u - u_no||^2", (f"{PROJECTION}:Projector",)),
    "(3.33)": Implementation(
        "3.1.5",
        "weighted cost C = ||W^-1 (u - u_no)||^2",
        (f"{PROJECTION}:Projector",),
    ),
    "(3.34)": Implementation(
        "3.1.5",
        "set M of admissible inputs of the active conditions",
        (PROJECTION,),
    ),
    "(3.35)": Implementation(
        "3.1.5",
        "conditions M_eq that hold with equality at u_c",
        (PROJECTION,),
    ),
    "(3.36)": Implementation("3.1.5", "conditions M_in that hold strictly at u_c", (PROJECTION,)),
    "(3.37)": Implementation(
        "3.1.5",
        "maximal linearly independent subset I of M_eq",
        (f"{PROJECTION}:Projector._analytic",),
    ),
    "(3.38)": Implementation(
        "3.1.5",
        "analytic solution u_c = W (A_I W)^+ (z_I - b_I) + (I - ...) u_no",
        (
            f"{PROJECTION}:Projector._analytic",
            f"{KERNEL}:project",
        ),
    ),
    "(3.39)": Implementation(
        "3.1.6",
        "corrective control with the boundedness condition V' <= -alpha (V - V_max)",
        (
            BOUNDEDNESS,
            f"{CORRECTIVE}:CorrectiveControl._fixed_conditions",
        ),
    ),
    "Theorem 3.2": Implementation(
        "3.1.6",
        "entry into the invariant set in finite time (reentry_time_bound bounds the time)",
        (f"{INVARIANCE}:reentry_time_bound",),
    ),
    "Theorem 3.3": Implementation(
        "3.1.6",
        "boundedness of the states under a Lyapunov condition",
        (
            f"{BOUNDEDNESS}:BoundednessCondition",
            f"{BOUNDEDNESS}:LyapunovRate.from_tracking_error",
        ),
    ),
    "Example 3.1": Implementation(
        "3.1.1",
        "constraints of a torque-controlled robot (r = 1 velocity, r = 2 position)",
        (
            f"{CONSTRAINTS}:Kinematics.task_space",
            f"{REACH_TORQUE}:SafeReachTorqueEnv",
        ),
    ),
    "Example 3.6": Implementation(
        "3.1.6",
        "decoupled integrators, nominal u = (-0.1 x1, x1 - 0.1 x2), moving bound",
        (
            f"{EXAMPLES}:nominal_control",
            f"{EXAMPLES}:run_example",
        ),
    ),
    "Example 3.7": Implementation(
        "3.1.6",
        "the same with nominal u = (-0.1 x1, -0.1 x2)",
        (
            f"{EXAMPLES}:nominal_control",
            f"{EXAMPLES}:run_example",
        ),
    ),
    "(3.42)": Implementation(
        "3.2.1",
        "single integrator augmentation chi' = u_a, u = chi",
        (AUGMENTED,),
    ),
    "(3.43)": Implementation(
        "3.2.1",
        "augmented system x~' = f~(x~) + G~(x~) u_a",
        (f"{PENDULUM}:run_pendulum",),
    ),
    "(3.44)": Implementation(
        "3.2.1",
        "f~ and G~ of the augmented system",
        (f"{PENDULUM}:run_pendulum",),
    ),
    "(3.45)": Implementation(
        "3.2.1",
        "I/O-linearization of the augmented system: y^(r_a,i) = a~_i^T u_a + b~_i",
        (f"{AUGMENTED}:augment_rows",),
    ),
    "(3.46)": Implementation(
        "3.2.1",
        "augmented corrective control: the projection over u_a",
        (AUGMENTED,),
    ),
    "(3.47)": Implementation(
        "3.2.1",
        "augmented nominal control u_no,a (v = 1: u_no' - k0 (u - u_no))",
        (f"{AUGMENTED}:AugmentedInvarianceControl.nominal_rate",),
    ),
    "(3.48)": Implementation("3.2.1", "augmented control of the pendulum (one row)", (PENDULUM,)),
    "Lemma 3.4": Implementation(
        "3.2.1",
        "relative degree r_i + v of the augmented rows",
        (AUGMENTED,),
    ),
    "Lemma 3.5": Implementation(
        "3.2.1",
        "nominal input error e_no -> 0 for a Hurwitz k0 (v = 1: k0 > 0)",
        (f"{AUGMENTED}:AugmentedInvarianceControl.__init__",),
    ),
    "Example 3.8": Implementation(
        "3.2.1",
        "augmentation by a single integrator (v = 1)",
        (f"{AUGMENTED}:AugmentedInvarianceControl",),
    ),
    "(3.52)": Implementation(
        "3.2.2",
        "extended active set B_act,chat = {i : Phi_i^max(z_i) >= 0}",
        (
            f"{ALGORITHM1}:grow_maximum_active_set",
            f"{KERNEL}:_filter_one",
        ),
    ),
    "(3.53)": Implementation(
        "3.2.2",
        "sampled corrective pseudo input z_c,i[k]",
        (f"{ALGORITHM1}:sampled_pseudo_input",),
    ),
    "(3.54)": Implementation(
        "3.2.2",
        "set N_e,i: Phi_i[k] < 0, Phi_i^max >= 0 (about to become active)",
        (f"{ALGORITHM1}:sampled_pseudo_input",),
    ),
    "(3.55)": Implementation(
        "3.2.2",
        "adapted parameter gamma_hat_i with Phi_i^max(gamma_hat_i) = 0",
        (
            f"{SAMPLED}:adapted_gamma",
            f"{KERNEL}:adapted_value",
            f"{HIGH_DEGREE}:adapted_gamma_row",
        ),
    ),
    "(3.57)": Implementation(
        "3.2.2",
        "sampled corrective control: the projection over B_max",
        (
            f"{ALGORITHM1}:grow_maximum_active_set",
            f"{CORRECTIVE}:CorrectiveControl._sampled",
            f"{SHARED}:SharedCorrectiveControl._sampled",
        ),
    ),
    "(3.58)": Implementation(
        "3.2.2",
        "chain at t_k + T_A under held z_i: y^(r-1)[k+1] = y^(r-1)[k] + T_A z_i[k]",
        (
            f"{SAMPLED}:propagate_chain",
            f"{HELD_BARRIER}:excess_and_peak",
            f"{HIGH_DEGREE}:propagated",
        ),
    ),
    "(3.59)": Implementation(
        "3.2.2",
        "chain at t_k + T_A under held z_i: the lower derivatives",
        (
            f"{SAMPLED}:propagate_chain",
            f"{HELD_BARRIER}:excess_and_peak",
        ),
    ),
    "(3.60)": Implementation(
        "3.2.2",
        "y[k+1] for r = 2",
        (f"{SAMPLED}:max_invariance_over_interval",),
    ),
    "(3.61)": Implementation(
        "3.2.2",
        "y'[k+1] for r = 2",
        (f"{SAMPLED}:max_invariance_over_interval",),
    ),
    "(3.62)": Implementation(
        "3.2.2",
        "Phi_i[k+1] for r = 2",
        (f"{SAMPLED}:max_invariance_over_interval",),
    ),
    "Lemma 3.6": Implementation(
        "3.2.2",
        "upper bound Phi_i^max of the invariance function over a sampling interval",
        (
            f"{SAMPLED}:max_invariance_over_interval",
            f"{KERNEL}:interval_peak",
        ),
    ),
    "Lemma 3.7": Implementation(
        "3.2.2",
        "a_c,i, b_c,i stay in bounded sets S_a, S_b over a sampling interval",
        (
            f"{CONSTRAINTS}:sphere_rate_terms",
            f"{PRIMITIVE_ROWS}:sphere_rows",
            f"{CORRECTIVE}:CorrectiveControl._sampled",
            f"{SHARED}:SharedCorrectiveControl._sampled",
            f"{AUGMENTED}:augmented_pseudo_input_rates",
        ),
    ),
    "Theorem 3.5": Implementation(
        "3.2.2",
        "invariance in sampled systems (3.57) with Algorithm 1",
        (f"{CORRECTIVE}:CorrectiveControl._sampled",),
    ),
    "Assumption 3.6": Implementation(
        "3.2.2",
        "the pseudo input z is constant over a sampling interval",
        (
            SAMPLED,
            SAMPLED_BARRIER,
            f"{CONSTRAINTS}:Kinematics",
        ),
    ),
    "Algorithm 1": Implementation(
        "3.2.2",
        "corrective control in sampled systems: grow B_max until it holds B_act,chat",
        (
            f"{ALGORITHM1}:grow_maximum_active_set",
            f"{CORRECTIVE}:CorrectiveControl._sampled",
            f"{SHARED}:SharedCorrectiveControl._sampled",
            f"{KERNEL}:_filter_one",
        ),
    ),
    "(3.63)": Implementation(
        "3.2.2",
        "Cartesian mass M_p p'' = u",
        (f"{POINT_MASS}:CartesianMass",),
    ),
    "(3.64)": Implementation(
        "3.2.2",
        "PD nominal control u_no = D_p (y_des' - y') + K_p (y_des - y)",
        (f"{CHATTERING}:nominal",),
    ),
    "(3.65)": Implementation("3.3.1", "CBF output y_B = -h_c", (BARRIER,)),
    "(3.70)": Implementation("3.3.2", "B' = a_B^T u + b_B, linear in u", (BARRIER,)),
    "(3.71)": Implementation(
        "3.3.2",
        "barrier for r = 1: B = -ln(y_B / (1 + y_B))",
        (f"{BARRIER}:barrier_value",),
    ),
    "(3.72)": Implementation(
        "3.3.2",
        "barrier for r = 2: (3.71) + zeta_a zeta_b y_B'^2 / (1 + zeta_b y_B'^2)",
        (f"{BARRIER}:barrier_value",),
    ),
    "(3.74)": Implementation(
        "3.3.4",
        "CBF-based control: argmin ||u - u_no||^2 s.t. a_B^T u + b_B <= mu / B",
        (
            f"{BARRIER}:barrier_conditions",
            f"{CORRECTIVE}:CorrectiveControl._fixed_conditions",
            PROJECTION,
            f"{KERNEL}:_filter_one",
        ),
    ),
    "(3.75)": Implementation(
        "3.4.1",
        "impedance control of the virtual mass (reference first, misprint fixed)",
        (f"{NOMINAL}:ReachImpedance",),
    ),
    "(3.76)": Implementation(
        "3.4.1",
        "box constraint, lower bound: y = eta_min - p_des",
        (f"{CONSTRAINTS}:Box",),
    ),
    "(3.77)": Implementation(
        "3.4.1",
        "box constraint, upper bound: y = p_des - eta_max",
        (f"{CONSTRAINTS}:Box",),
    ),
    "(3.78)": Implementation(
        "3.4.1",
        "y' of a lower box bound",
        (f"{CONSTRAINTS}:HalfSpaces", f"{PRIMITIVE_ROWS}:linear_rows"),
    ),
    "(3.79)": Implementation(
        "3.4.1",
        "y' of an upper box bound",
        (f"{CONSTRAINTS}:HalfSpaces", f"{PRIMITIVE_ROWS}:linear_rows"),
    ),
    "(3.80)": Implementation(
        "3.4.1",
        "y'' of a lower box bound",
        (f"{CONSTRAINTS}:HalfSpaces", f"{PRIMITIVE_ROWS}:linear_rows"),
    ),
    "(3.81)": Implementation(
        "3.4.1",
        "y'' of an upper box bound",
        (f"{CONSTRAINTS}:HalfSpaces", f"{PRIMITIVE_ROWS}:linear_rows"),
    ),
    "(3.82)": Implementation(
        "3.4.1",
        "virtual mass p_des'' = M_p^-1 tau",
        (f"{POINT_MASS}:CartesianMass.kinematics",),
    ),
    "(3.83)": Implementation(
        "3.4.1",
        "sphere around a moving centre: y = eta_r - ||p_des - eta_m||",
        (f"{CONSTRAINTS}:Spheres", f"{PRIMITIVE_ROWS}:sphere_rows"),
    ),
    "(3.84)": Implementation(
        "3.4.1", "y' of the sphere", (f"{CONSTRAINTS}:Spheres", f"{PRIMITIVE_ROWS}:sphere_rows")
    ),
    "(3.85)": Implementation(
        "3.4.1", "y'' of the sphere", (f"{CONSTRAINTS}:Spheres", f"{PRIMITIVE_ROWS}:sphere_rows")
    ),
    "Remark 3.15": Implementation(
        "3.5",
        "invariance control and CBF-based control combined, chosen per constraint",
        (
            CORRECTIVE,
            f"{CORRECTIVE}:CorrectiveControl._sampled",
            f"{ALGORITHM1}:grow_maximum_active_set",
        ),
    ),
    "Assumption 4.1": Implementation(
        "4.1",
        "bounded uncertainty Delta_eta in D_rob",
        (
            f"{UNCERTAINTY}:BallUncertainty",
            f"{SATISFACTION}:Robust.rows",
        ),
    ),
    "Definition 4.1": Implementation("4.1", "robust satisfaction", (f"{SATISFACTION}:Robust",)),
    "(4.4)": Implementation(
        "4.1",
        "uncertainty Delta_h of the constraint value",
        (
            f"{ROWS}:UncertaintyBounds",
            BOUNDS,
        ),
    ),
    "(4.5)": Implementation(
        "4.1",
        "uncertainty Delta_h' of its derivative",
        (
            f"{ROWS}:UncertaintyBounds",
            BOUNDS,
        ),
    ),
    "(4.6)": Implementation(
        "4.1",
        "uncertainty Delta_a of a_c,i",
        (
            f"{ROWS}:UncertaintyBounds",
            BOUNDS,
        ),
    ),
    "(4.7)": Implementation(
        "4.1",
        "uncertainty Delta_b of b_c,i",
        (
            f"{ROWS}:UncertaintyBounds",
            BOUNDS,
        ),
    ),
    "(4.13)": Implementation(
        "4.1",
        "bounds Delta^min <= Delta <= Delta^max of the uncertainties",
        (
            f"{ROWS}:UncertaintyBounds",
            BOUNDS,
        ),
    ),
    "Lemma 4.1": Implementation(
        "4.1",
        "bounded uncertainties of h, a, b on a bounded D_rob",
        (
            BOUNDS,
            f"{CONSTRAINTS}:Constraint._bounded_parts",
            f"{BARRIER}:uncertain_barrier_conditions",
        ),
    ),
    "(4.14)": Implementation("4.1.1", "robust invariance function Phi_rob,i", (CORRECTIVE,)),
    "(4.15)": Implementation(
        "4.1.1",
        "worst-case prediction p_i^max on D_rob",
        (f"{CORRECTIVE}:_worst_instance",),
    ),
    "Definition 4.3": Implementation(
        "4.1.1",
        "set of active robust constraints (Phi_rob,i >= 0)",
        (CORRECTIVE,),
    ),
    "(4.17)": Implementation(
        "4.1.1",
        "robust invariance control: a^T u + |Delta_a|^max^T |u| + b + Delta_b^max <= z_c",
        (
            f"{CORRECTIVE}:_worst_instance",
            f"{CORRECTIVE}:Conditions",
            PROJECTION,
        ),
    ),
    "Theorem 4.2": Implementation(
        "4.1.1",
        "robust satisfaction by robust invariance control (4.17)",
        (f"{SATISFACTION}:Robust",),
    ),
    "(4.18)": Implementation(
        "4.1.2",
        "robust CBF-based control",
        (f"{BARRIER}:uncertain_barrier_conditions",),
    ),
    "Theorem 4.3": Implementation(
        "4.1.2",
        "robust satisfaction by robust CBF-based control (4.18)",
        (f"{SATISFACTION}:Robust",),
    ),
    "Assumption 4.2": Implementation(
        "4.2",
        "Delta_eta lies in a known bounded set D_p with probability p_i",
        (
            UNCERTAINTY,
            BOUNDS,
        ),
    ),
    "Definition 4.4": Implementation("4.2", "p_i-satisfaction", (f"{SATISFACTION}:Probabilistic",)),
    "Lemma 4.2": Implementation(
        "4.2",
        "bounds of the uncertainties on D_p",
        (
            BOUNDS,
            f"{ROWS}:UncertaintyBounds",
        ),
    ),
    "(4.20)": Implementation(
        "4.2.1",
        "p_i-invariance function Phi_pr,i: (4.14) on D_p with the bounds of Lemma 4.2 (the "
        "filter computes it as the robust one; FilterReport.values holds it)",
        (f"{REPORT}:FilterReport",),
    ),
    "Definition 4.5": Implementation(
        "4.2.1",
        "set of active probabilistic constraints (Phi_pr,i >= 0)",
        (CORRECTIVE,),
    ),
    "(4.24)": Implementation(
        "4.2.1",
        "probabilistic invariance control: (4.17) on D_p",
        (
            f"{CORRECTIVE}:Conditions",
            PROJECTION,
        ),
    ),
    "Theorem 4.5": Implementation(
        "4.2.1",
        "p_i-satisfaction by probabilistic invariance control (4.24)",
        (f"{SATISFACTION}:Probabilistic",),
    ),
    "(4.25)": Implementation(
        "4.2.2",
        "probabilistic CBF-based control: (4.18) on D_p",
        (f"{BARRIER}:uncertain_barrier_conditions",),
    ),
    "Theorem 4.6": Implementation(
        "4.2.2",
        "p_i-satisfaction by probabilistic CBF-based control (4.25)",
        (f"{SATISFACTION}:Probabilistic",),
    ),
    "Assumption 4.3": Implementation(
        "4.3",
        "a set of uncertainty samples (scenarios)",
        (f"{UNCERTAINTY}:SampledUncertainty",),
    ),
    "Definition 4.6": Implementation(
        "4.3",
        "(p_i, beta_i)-satisfaction",
        (
            f"{SATISFACTION}:Scenario",
            f"{UNCERTAINTY}:scenario_count",
        ),
    ),
    "(4.26)": Implementation(
        "4.3.1",
        "scenario invariance control: one condition per scenario",
        (
            f"{CONSTRAINTS}:Spheres._scenario_parts",
            CORRECTIVE,
        ),
    ),
    "Theorem 4.8": Implementation(
        "4.3.1",
        "(p_i, beta_i)-satisfaction by scenario invariance control from N_i scenarios",
        (
            f"{SATISFACTION}:Scenario",
            f"{UNCERTAINTY}:scenario_count",
        ),
    ),
    "(4.27)": Implementation(
        "4.3.2",
        "scenario CBF-based control: one condition per scenario",
        (CORRECTIVE,),
    ),
    "Theorem 4.9": Implementation(
        "4.3.2",
        "(p_i, beta_i)-satisfaction by scenario CBF-based control from N_i scenarios",
        (
            f"{SATISFACTION}:Scenario",
            f"{UNCERTAINTY}:scenario_count",
        ),
    ),
    "Theorem 4.10": Implementation(
        "4.4",
        "any combination of satisfaction types and methods in one optimization",
        (
            CORRECTIVE,
            SATISFACTION,
        ),
    ),
    "(4.29)": Implementation(
        "4.5.1",
        "disc constraints h_i = (r_x + r_i) - ||p - c_i||",
        (
            f"{POINT_MASS_ENV}:SafePointMassEnv",
            UNCERTAIN_SPHERES,
        ),
    ),
    "(4.30)": Implementation(
        "4.5.1",
        "uncertain centre c_i = c_bar_i + Delta_c_i",
        (f"{UNCERTAINTY}:RadialUncertainty",),
    ),
    "(4.31)": Implementation(
        "4.5.1",
        "direction of the centre error",
        (
            f"{UNCERTAINTY}:RadialUncertainty",
            f"{UNCERTAIN_SPHERES}:uncertainty_model",
        ),
    ),
    "(4.32)": Implementation(
        "4.5.1",
        "radius of the centre error Delta_c = Delta_r^alpha r_max",
        (
            f"{UNCERTAINTY}:RadialUncertainty",
            f"{UNCERTAIN_SPHERES}:uncertainty_model",
        ),
    ),
    "(4.33)": Implementation(
        "4.5.1",
        "P(Delta_c <= r_pr) = p_pr",
        (f"{UNCERTAINTY}:RadialUncertainty",),
    ),
    "(4.34)": Implementation(
        "4.5.1",
        "radius of D_p: r_pr = p_pr^alpha r_max",
        (f"{UNCERTAINTY}:RadialUncertainty.radius",),
    ),
    "(4.36)": Implementation(
        "4.5.2",
        "a_c,i of a disc",
        (
            BOUNDS,
            f"{CONSTRAINTS}:Spheres._bounded_parts",
        ),
    ),
    "(4.37)": Implementation(
        "4.5.2",
        "b_c,i of a disc (its last term's sign misprinted)",
        (
            BOUNDS,
            f"{CONSTRAINTS}:Spheres._bounded_parts",
        ),
    ),
    "(4.38)": Implementation(
        "4.5.2",
        "||a_c,i|| = ||a_bar_c,i|| = 1",
        (
            BOUNDS,
            f"{CONSTRAINTS}:Spheres._bounded_parts",
        ),
    ),
    "(4.39)": Implementation(
        "4.5.2",
        "a_c,i as the rotated nominal direction",
        (
            BOUNDS,
            f"{CONSTRAINTS}:Spheres._bounded_parts",
        ),
    ),
    "(4.40)": Implementation(
        "4.5.2",
        "largest angle phi^max = asin(Delta_c / ||p - c_bar||)",
        (
            BOUNDS,
            f"{BOUNDS}:sphere_bounds",
            f"{CONSTRAINTS}:Spheres._bounded_parts",
        ),
    ),
    "Assumption 5.1": Implementation(
        "5.1",
        "the same relative degree r_i for every agent",
        (f"{AGENT_ROWS}:AgentRows",),
    ),
    "(5.1)": Implementation(
        "5.1.1",
        "stacked multi-agent system, G = diag(G_j)",
        (f"{CENTRALIZED}:centralized",),
    ),
    "(5.2)": Implementation(
        "5.1.1",
        "stacked condition a_i^T u + b_i = sum_j alpha_ij^T u_j + b_i",
        (
            f"{AGENT_ROWS}:AgentRows",
            f"{AGENT_ROWS}:AgentRows.stacked_a",
            f"{CENTRALIZED}:centralized",
        ),
    ),
    "Definition 5.1": Implementation(
        "5.1.2",
        "priority c_j in ]0, c_max]",
        (f"{SHARING}:check_priorities",),
    ),
    "Definition 5.2": Implementation(
        "5.1.2",
        "agent priority community P_j: s_j < c <= s_j+1",
        (f"{SHARING}:priority_communities",),
    ),
    "Definition 5.3": Implementation(
        "5.1.2",
        "minimal active priority community of a constraint (affected agents)",
        (
            f"{SHARING}:affected_agents",
            f"{SHARING}:active_agents",
        ),
    ),
    "Definition 5.4": Implementation(
        "5.1.2",
        "set of active agents A_i",
        (f"{SHARING}:active_agents",),
    ),
    "Definition 5.5": Implementation("5.1.2", "set of inactive agents J_i", (SHARING,)),
    "(5.3)": Implementation(
        "5.1.2",
        "distributed corrective control: one projection per agent",
        (
            SHARED,
            PLANAR,
        ),
    ),
    "(5.4)": Implementation(
        "5.1.2",
        "agent j's condition alpha_ij^T u_j + w_ij (sum_{J_i} alpha_ik^T u_k + b_i) <= w_ij d_i",
        (
            f"{SHARING}:distributed_conditions",
            f"{DISTRIBUTED}:distributed",
        ),
    ),
    "(5.5)": Implementation(
        "5.1.2",
        "the weights of A_i sum to 1",
        (
            f"{SHARING}:sharing_weights",
            f"{SHARING}:distributed_conditions",
        ),
    ),
    "(5.6)": Implementation(
        "5.1.2",
        "weights w_ij = (1/c_j) / sum_{k in A_i} 1/c_k",
        (f"{SHARING}:sharing_weights",),
    ),
    "Theorem 5.1": Implementation(
        "5.1.2",
        "shared constraint satisfaction by the distributed projections (5.3)-(5.4)",
        (
            SHARING,
            SHARED,
        ),
    ),
    "Remark 5.2": Implementation(
        "5.1.2",
        "an environmental constraint is carried by its one agent",
        (
            SHARING,
            AGENT_ROWS,
        ),
    ),
    "Corollary 5.1.2": Implementation(
        "5.1.2",
        "the inputs of inactive agents enter the conditions of the active ones",
        (f"{SHARING}:distributed_conditions",),
    ),
    "Definition 5.6": Implementation(
        "5.2.2",
        "trapped agent: its projection (5.3) is infeasible",
        (
            f"{TRAPS}:TrapCertificate",
            f"{TRAPS}:TrapState",
        ),
    ),
    "(5.7)": Implementation(
        "5.2.2",
        "an agent's conditions M_j = {u_j : alpha_ij^T u_j <= beta_ij}",
        (
            f"{TRAPS}:trap_certificate",
            f"{TRAPS}:detect_traps",
        ),
    ),
    "Theorem 5.2": Implementation(
        "5.2.2",
        "Farkas' lemma: A_j u_j <= beta_j has no solution iff a certificate z exists",
        (
            f"{TRAPS}:trap_certificate",
            f"{STATE}:_trap",
        ),
    ),
    "Definition 5.7": Implementation(
        "5.2.2",
        "nearly active constraint: Phi_th <= Phi_i <= 0",
        (
            f"{TRAPS}:nearly_active",
            f"{PRIORITIES}:nearly_active_count",
        ),
    ),
    "Definition 5.8": Implementation(
        "5.2.2",
        "emergency community: agents joined by nearly active inter-agent constraints, one trapped",
        (f"{TRAPS}:emergency_communities",),
    ),
    "Algorithm 2": Implementation(
        "5.2.2",
        "priority community (PC) assignment",
        (
            f"{TRAPS}:assign_communities",
            f"{DISTRIBUTED}:with_trap_handling",
        ),
    ),
    "(5.9)": Implementation(
        "5.2.3",
        "priority shares c_j = sum_i omega_i c_j,i",
        (
            f"{PRIORITIES}:priority_shares",
            f"{PRIORITIES}:PriorityWeights",
        ),
    ),
    "(5.10)": Implementation(
        "5.3.1",
        "inter-agent disc constraint y = 2 r_ag - ||p_1 - p_2||",
        (f"{SWARM}:SwarmParallelEnv.safety_rows",),
    ),
    "(5.11)": Implementation(
        "5.3.3",
        "virtual dynamics of each arm (Cartesian form M_p p_des'' = u)",
        (DUAL_ARM,),
    ),
    "(5.12)": Implementation(
        "5.3.3",
        "inter-arm sphere y = r_sph - ||p_l,des - p_r,des||",
        (f"{DUAL_ARM}:DualArmParallelEnv.constraint_values",),
    ),
}

CITED_NOT_IMPLEMENTED: dict[str, CitedOnly] = {
    "(3.6)": CitedOnly(
        "3.1.2",
        "integration of the highest chain derivative",
        "a step of the prediction; the code evaluates its closed form (3.9)",
    ),
    "(3.7)": CitedOnly(
        "3.1.2",
        "integration of the next lower chain derivative",
        "a step of the prediction; the code evaluates its closed form (3.9)",
    ),
    "Theorem 3.1": CitedOnly(
        "3.1.6",
        "positive invariance of the invariant set (3.14) under (3.31)",
        "a guarantee of the control law (3.16) with (3.31), which is implemented",
    ),
    "Assumption 3.1": CitedOnly(
        "3.1.5",
        "the admissible input set is non-empty",
        "not assumed: empty conditions give feasible=False and a reported fallback",
    ),
    "Lemma 3.3": CitedOnly(
        "3.1.5",
        "(3.31) is strictly convex for a strictly convex cost",
        "a property the projection relies on",
    ),
    "(3.69)": CitedOnly(
        "3.3.2",
        "CBF property: inf_u [B' - mu / B] <= 0",
        "the definition of a CBF; coasting_deceleration cites it to explain input limits",
    ),
    "Remark 3.11": CitedOnly(
        "3.3.2",
        "CBFs for r_i > 2 from the literature",
        "not implemented: barrier_conditions refuses r > 2 and names this remark",
    ),
    "Corollary 4.2.1": CitedOnly(
        "4.1.1",
        "(4.17) is convex",
        "a property the projection of the robust conditions relies on",
    ),
    "Example 5.1": CitedOnly(
        "5.2.2",
        "a trap of 8 agents resolved by Algorithm 2",
        "an illustration; assign_communities cites it to argue it is Algorithm 2 exactly",
    ),
}


# ---------------------------------------------------------------------------------------------
# Targets: where they live and what they say


def split_target(target: str) -> tuple[str, str]:
    """("safe_envs.module", "Qualname") of a target; the qualname is "" for a module."""
    module, _, qualname = target.partition(":")
    return module, qualname


def resolve(target: str) -> object:
    """The module, class, function or method a target names.

    Raises ImportError (naming the module) or AttributeError (naming the qualname and the
    module it was looked up in) when the target is stale.
    """
    module_name, qualname = split_target(target)
    try:
        obj: object = importlib.import_module(module_name)
    except ImportError as err:
        raise ImportError(f"{target}: module {module_name} cannot be imported ({err})") from err
    for part in filter(None, qualname.split(".")):
        try:
            obj = inspect.getattr_static(obj, part)
        except AttributeError:
            raise AttributeError(f"{target}: {module_name} has no {qualname}") from None
        obj = _underlying(obj)
    return obj


def _underlying(obj: object) -> object:
    """The function behind a property, staticmethod or classmethod."""
    if isinstance(obj, property):
        return obj.fget
    if isinstance(obj, (staticmethod, classmethod)):
        return obj.__func__
    return obj


def target_text(target: str) -> str:
    """The text in which a target must cite its item: a module's docstring; a function's
    docstring, comments and strings; a class's docstring and the comments and strings of its
    body outside its methods and nested classes (those are targets of their own)."""
    obj = resolve(target)
    if inspect.ismodule(obj):
        return obj.__doc__ or ""
    # A compiled function (numba's dispatcher) is read from the Python function it compiles.
    source = cast("type | types.FunctionType", getattr(obj, "py_func", obj))
    lines, first = inspect.getsourcelines(source)
    last = first + len(lines) - 1
    path = inspect.getsourcefile(source)
    if path is None:
        raise TypeError(f"{target}: no source file")
    skip: list[tuple[int, int]] = []
    if inspect.isclass(obj):
        node = next(
            node
            for node in ast.walk(_tree(path))
            if isinstance(node, ast.ClassDef)
            and node.name == obj.__name__
            and first <= node.lineno <= last
        )  # inspect found the class in this file at these lines, so ast finds it too
        for child in node.body:
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                start = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                skip.append((start, child.end_lineno or child.lineno))
    return "\n".join(
        text
        for line, text in _file_texts(path)
        if first <= line <= last and not any(start <= line <= end for start, end in skip)
    )


@functools.cache
def _tree(path: str) -> ast.Module:
    return ast.parse(Path(path).read_text(encoding="utf-8"))


@functools.cache
def _file_texts(path: str) -> tuple[tuple[int, str], ...]:
    return tuple(_texts(Path(path).read_text(encoding="utf-8")))


def cites(text: str, item: str) -> bool:
    """Whether ``text`` cites ``item`` on one line or across a line break."""
    return any(item in find_citations(part) for part in text.split("\n")) or item in (
        find_citations(" ".join(text.split()))
    )


def module_path(module: str, root: Path = PACKAGE_ROOT) -> str:
    """A module's file relative to the package's parent directory, e.g.
    "safe_envs/control/barrier.py" (a package's __init__.py), without importing it."""
    parts = module.split(".")
    base = root.parent.joinpath(*parts)
    relative = (
        Path(*parts) / "__init__.py" if base.is_dir() else Path(*parts[:-1], parts[-1] + ".py")
    )
    return relative.as_posix()


# ---------------------------------------------------------------------------------------------
# The page


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _link(path: str, label: str) -> str:
    return f"[{label}](../{path})"


def _chapter(section: str) -> str:
    return section.split(".")[0]


def _group(items: Mapping[str, Implementation | CitedOnly]) -> dict[str, list[str]]:
    """Item keys by section, sections in thesis order, items in :func:`_sort_key` order."""
    by_section: dict[str, list[str]] = defaultdict(list)
    for item in sorted(items, key=_sort_key):
        by_section[items[item].section].append(item)
    order = sorted(by_section, key=lambda s: tuple(int(p) for p in s.split(".")))
    return {section: by_section[section] for section in order}


def render(citations: Sequence[Citation] | None = None) -> str:
    """docs/equations.md: every registered item by chapter and section, with the targets that
    implement it and the other package files that cite it; then the items cited only."""
    if citations is None:
        citations = scan_package()
    files: dict[str, set[str]] = defaultdict(set)
    for citation in citations:
        files[citation.item].add(citation.path)
    all_files = {c.path for c in citations}
    intro = [
        f"Generated by `{COMMAND}` from the registry in "
        "[`safe_envs/equations.py`](../safe_envs/equations.py): edit the registry, not this page. "
        "`tests/test_equations.py` fails when a target no longer exists or no longer cites its "
        "item, when the package cites an item that is not registered, and when this page is not "
        "what the command prints.",
        f"The package cites {len(files)} thesis items in {len(all_files)} files. "
        f"{len(IMPLEMENTED)} are implemented: each is listed under the section of the thesis "
        "that states it, with the functions, classes, methods or modules that compute it. "
        f"{len(CITED_NOT_IMPLEMENTED)} are cited but not computed "
        '([last section](#cited-not-implemented)). An item is an equation, "(3.74)", or a '
        "definition, assumption, lemma, theorem, corollary, remark, example or algorithm; tables "
        'and figures are results of the reproductions and are not listed. "Also cited in" '
        "names the other files of the package whose docstrings, comments or messages cite it.",
    ]
    lines = ["# Where each thesis equation lives"]
    for paragraph in intro:
        lines += ["", textwrap.fill(paragraph, 100, break_long_words=False, break_on_hyphens=False)]
    chapter = None
    for section, items in _group(IMPLEMENTED).items():
        if _chapter(section) != chapter:
            chapter = _chapter(section)
            lines += ["", f"## Chapter {chapter}: {CHAPTERS[chapter]}"]
        lines += [
            "",
            f"### {section} {SECTIONS[section]}",
            "",
            "| item | what | implemented by | also cited in |",
            "|---|---|---|---|",
        ]
        for item in items:
            entry = IMPLEMENTED[item]
            homes = {module_path(split_target(t)[0]) for t in entry.targets}
            targets = "<br>".join(
                _link(module_path(split_target(t)[0]), f"`{t}`") for t in entry.targets
            )
            others = ", ".join(
                _link(path, path.removeprefix("safe_envs/"))
                for path in sorted(files.get(item, set()) - homes)
            )
            lines.append(f"| {item} | {_cell(entry.what)} | {targets} | {others or '-'} |")
    lines += [
        "",
        "## Cited, not implemented",
        "",
        "| item | section | what | why not | cited in |",
        "|---|---|---|---|---|",
    ]
    for items in _group(CITED_NOT_IMPLEMENTED).values():
        for item in items:
            cited = CITED_NOT_IMPLEMENTED[item]
            cited_in = ", ".join(
                _link(path, path.removeprefix("safe_envs/")) for path in sorted(files.get(item, ()))
            )
            lines.append(
                f"| {item} | {cited.section} | {_cell(cited.what)} | {_cell(cited.reason)} "
                f"| {cited_in or '-'} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print docs/equations.md, or write it with ``--write PATH``."""
    parser = argparse.ArgumentParser(
        prog="python -m safe_envs.equations",
        description="Render the map from thesis equations to the code that implements them.",
    )
    parser.add_argument("--write", metavar="PATH", help=f"write the page to PATH (e.g. {PAGE})")
    args = parser.parse_args(argv)
    page = render()
    if args.write:
        Path(args.write).write_text(page, encoding="utf-8")
    else:
        sys.stdout.write(page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
