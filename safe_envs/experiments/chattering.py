"""Chattering study of thesis sec. 3.2.2 (Table 3.2, Fig. 3.9).

A Cartesian mass M_p p'' = u (3.63), M_p = 15 kg I_3, follows a circular reference in the
p1-p2 plane with the PD law (3.64), u_no = D_p (p'_des - p') + K_p (p_des - p), K_p = 600 N/m,
D_p = 80 Ns/m. The reference leaves the admissible set, which is bounded by p1 >= 0.57 m,
p2 >= 0.13 m, p1 <= 0.70 m and one of the three tilted planes of Table 3.2. Two filters are
compared, both run at T_A = 1 ms with a zero-order hold on the input:

* ``sampled``: the sampled-time method of sec. 3.2.2 (extended active set (3.52), adapted
  gamma (3.53)-(3.55), Algorithm 1), ``CorrectiveControl(..., sampling_time=1e-3)``;
* ``continuous``: continuous-time invariance control of sec. 3.1 evaluated only at the
  sampling instants (``sampling_time=None``), the "standard" controller of Fig. 3.9.

Choices the thesis leaves open (documented here and in the printed header):

* Dimension: the plant is 3-D as in Table 3.2 (M_p, K_p, D_p are 3 x 3); p3 is unconstrained
  and its reference is constant, so p3 stays at its initial value and the third input is never
  corrected -- the study is exactly the planar one of Fig. 3.9, with the thesis's matrices.
* Reference (Fig. 3.9 is missing from the text): a circle in the p1-p2 plane,
  p_des(t) = c + R [cos(w t), sin(w t), 0] with centre c = (0.65, 0.25, 0) m, radius
  R = 0.2 m and period 4 s (w = pi/2 rad/s), i.e. 15 revolutions in the 60 s of Table 3.2.
  It exceeds every bound: p1 spans [0.45, 0.85] m (0.12 m below 0.57, 0.15 m above 0.70),
  p2 spans [0.05, 0.45] m (0.08 m below 0.13), and the tilted planes reach h = +0.073 m
  (0.86 p1 + p2 - 1), +0.05 m (p2 - 0.4) and +0.397 m (-2 p1 + p2 + 1) on it. Only 6 % of
  the circle is admissible with the first plane and none of it with the other two, so the
  state starts at rest at the centre c, which is admissible (h <= -0.05 m for every bound)
  for all three planes; the first fraction of a second is the PD transient to the circle.
* Tilted planes are used as printed in Table 3.2, with unnormalized normals: h is in metres,
  but for the third plane h/sqrt(5) is the Euclidean distance.

Reported per run: the maximum constraint violation max_t max_i h_i in metres, taken over the
continuous-time trajectory (the exact maximum of each inter-sample parabola, not only at the
sampling instants), the number of active/inactive switches (steps at which
``report.intervened`` changes), the steps with corrective action (``report.intervened``),
the steps with a non-empty active set, infeasible filter calls and the median wall time of
one ``CorrectiveControl.filter`` call.

Usage: ``safe-envs reproduce chattering`` or ``python scripts/reproduce_chattering.py``, with
``[--duration 60] [--plane 1 2 3] [--out results/chattering] [--figure PATH | --no-figure]``
(about 40 s on 2 cores). Written to ``--out``: ``table.md`` (the printed tables), ``table.json``
(the numbers) and ``figure.png``, like Fig. 3.9: full trajectories and a zoom of the upper right
corner. The figure needs matplotlib, which is not a dependency; without it a note is printed
and the figure skipped.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes

from ..control import ConstraintSet, CorrectiveControl, HalfSpaces
from ..models import CartesianMass
from .reporting import (
    FIGURE_FILE,
    add_out_argument,
    markdown_table,
    pyplot,
    save_figure,
    write_tables,
)

# Table 3.2.
SAMPLING_TIME = 1e-3  # T_A [s]
DURATION = 60.0  # T_end [s]
MASS = 15.0  # M_p = 15 kg I_3
STIFFNESS = 600.0  # K_p = 600 N/m I_3
DAMPING = 80.0  # D_p = 80 Ns/m I_3
GAMMA = -18.0  # gamma [m/s^2]
P1_MIN, P2_MIN, P1_MAX = 0.57, 0.13, 0.70

# The three tilted planes y_c = n^T p - o <= 0 of Table 3.2 (p3 component zero).
PLANES = {
    1: ([0.86, 1.0, 0.0], 1.0),  # +0.86 p1 + p2 - 1.0
    2: ([0.0, 1.0, 0.0], 0.4),  # +0.00 p1 + p2 - 0.4
    3: ([-2.0, 1.0, 0.0], -1.0),  # -2.00 p1 + p2 + 1.0
}
PLANE_LABELS = {1: "0.86 p1 + p2 - 1.0", 2: "p2 - 0.4", 3: "-2 p1 + p2 + 1.0"}

# Reference circle (not given in the thesis; see the module docstring).
CENTRE = np.array([0.65, 0.25, 0.0])
RADIUS = 0.2
PERIOD = 4.0

METHODS = ("sampled", "continuous")
ZOOM = 2e-3  # [m] side of the corner zoom (below / left of the corner)


def constraints(plane: int) -> HalfSpaces:
    """p1 >= 0.57, p2 >= 0.13, p1 <= 0.70 and tilted plane ``plane`` (1, 2 or 3)."""
    normal, offset = PLANES[plane]
    normals = [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], normal]
    offsets = [-P1_MIN, -P2_MIN, P1_MAX, offset]
    return HalfSpaces(normals, offsets, group=f"plane_{plane}")


def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
    """p_des(t) and p'_des(t) of the circular reference."""
    w = 2.0 * np.pi / PERIOD
    c, s = np.cos(w * t), np.sin(w * t)
    return (
        CENTRE + RADIUS * np.array([c, s, 0.0]),
        RADIUS * w * np.array([-s, c, 0.0]),
    )


def nominal(p: np.ndarray, v: np.ndarray, p_des: np.ndarray, v_des: np.ndarray) -> np.ndarray:
    """PD nominal control (3.64)."""
    return DAMPING * (v_des - v) + STIFFNESS * (p_des - p)


def interval_maximum(h: np.ndarray, dh: np.ndarray, ddh: np.ndarray, dt: float) -> np.ndarray:
    """Exact max over [0, dt] of h + dh s + ddh s^2 / 2 (constant ddh over the step)."""
    end = h + dh * dt + 0.5 * ddh * dt * dt
    peak = np.maximum(h, end)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = (dh > 0) & (ddh < 0) & (-dh / ddh < dt)
        apex = np.where(inside, h - dh * dh / (2.0 * ddh), -np.inf)
    return np.maximum(peak, apex)


@dataclass
class ChatteringResult:
    """Outcome of one run of :func:`run_chattering`."""

    plane: int
    method: str
    duration: float
    max_violation: float  # max over continuous time of max_i h_i [m]
    switches: int  # steps at which report.intervened changes
    corrective_steps: int  # steps with report.intervened
    active_steps: int  # steps with report.active_count > 0
    active_switches: int  # steps at which (report.active_count > 0) changes
    infeasible_steps: int  # steps with report.feasible False
    median_filter_time: float  # [s] per CorrectiveControl.filter call
    times: np.ndarray = field(repr=False)
    positions: np.ndarray = field(repr=False)  # (steps + 1, 3)
    references: np.ndarray = field(repr=False)  # (steps + 1, 3)
    max_h: np.ndarray = field(repr=False)  # (steps,) inter-sample max of max_i h_i

    def numbers(self) -> dict:
        """The scalar results, JSON-ready (the trajectories are left out)."""
        return {
            "plane": self.plane,
            "method": self.method,
            "duration_s": self.duration,
            "max_violation_m": self.max_violation,
            "switches": self.switches,
            "corrective_steps": self.corrective_steps,
            "active_steps": self.active_steps,
            "active_switches": self.active_switches,
            "infeasible_steps": self.infeasible_steps,
            "median_filter_time_s": self.median_filter_time,
        }

    def cells(self) -> list[str]:
        """One row of the printed table (columns :data:`COLUMNS`)."""
        return [
            self.method,
            f"{self.max_violation:+.3e}",
            str(self.switches),
            str(self.corrective_steps),
            str(self.active_steps),
            str(self.infeasible_steps),
            f"{1e6 * self.median_filter_time:.1f}",
        ]


COLUMNS = ("method", "max h [m]", "switches", "corrective", "active", "infeas", "med [us]")
LEGEND = (
    "max h: continuous-time maximum of max_i h_i (> 0 is a violation); switches: steps at which "
    "corrective action turns on or off; corrective: steps with corrective action; active: steps "
    "with a non-empty active set; infeas: infeasible filter calls; med: median "
    "CorrectiveControl.filter time"
)


def run_chattering(
    plane: int, sampled: bool, duration: float = DURATION, dt: float = SAMPLING_TIME
) -> ChatteringResult:
    """Simulate the Table 3.2 setup with tilted plane ``plane`` for ``duration`` seconds.

    ``sampled=True`` uses the sampled-time method of sec. 3.2.2, ``False`` continuous
    invariance control evaluated at the sampling instants.
    """
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane}")
    plant = CartesianMass(MASS, dim=3)
    cset = ConstraintSet([constraints(plane)])
    control = CorrectiveControl(
        3, method="invariance", gamma=GAMMA, sampling_time=dt if sampled else None
    )
    steps = round(duration / dt)
    x = np.concatenate((CENTRE, np.zeros(3)))
    times = dt * np.arange(steps + 1)
    positions = np.empty((steps + 1, 3))
    references = np.empty((steps + 1, 3))
    max_h = np.empty(steps)
    intervened = np.empty(steps, dtype=bool)
    active = np.empty(steps, dtype=bool)
    feasible = np.empty(steps, dtype=bool)
    filter_times = np.empty(steps)
    clock = time.perf_counter
    for k in range(steps):
        p, v = x[:3], x[3:]
        p_des, v_des = reference(times[k])
        positions[k], references[k] = p, p_des
        rows = cset.linearize(plant.kinematics(x))
        u_no = nominal(p, v, p_des, v_des)
        start = clock()
        u, report = control.filter(u_no, rows)
        filter_times[k] = clock() - start
        intervened[k] = report.intervened
        active[k] = report.active_count > 0
        feasible[k] = report.feasible
        # h'' = a u + b is constant over the step for half-spaces on a point mass, so the
        # inter-sample maximum of each h_i is that of a parabola.
        ddh = rows.a @ u + rows.b
        max_h[k] = interval_maximum(rows.h, rows.derivatives[:, 1], ddh, dt).max()
        x = plant.step(x, u, dt)
    positions[steps] = x[:3]
    references[steps] = reference(times[steps])[0]
    return ChatteringResult(
        plane=plane,
        method="sampled" if sampled else "continuous",
        duration=steps * dt,
        max_violation=float(max_h.max()),
        switches=int(np.count_nonzero(np.diff(intervened))),
        corrective_steps=int(intervened.sum()),
        active_steps=int(active.sum()),
        active_switches=int(np.count_nonzero(np.diff(active))),
        infeasible_steps=int((~feasible).sum()),
        median_filter_time=float(np.median(filter_times)),
        times=times,
        positions=positions,
        references=references,
        max_h=max_h,
    )


def _boundary_lines(
    ax: Axes, plane: int, xlim: tuple[float, float], ylim: tuple[float, float]
) -> None:
    p1 = np.linspace(*xlim, 2)
    style: dict[str, Any] = {"color": "k", "linestyle": "--", "linewidth": 0.8}
    ax.axvline(P1_MIN, **style)
    ax.axvline(P1_MAX, **style)
    ax.axhline(P2_MIN, **style)
    (n1, n2, _), offset = PLANES[plane]
    ax.plot(p1, (offset - n1 * p1) / n2, **style)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)


def write_figure(results: dict[tuple[int, str], ChatteringResult], path: str | Path) -> bool:
    """Fig. 3.9-like figure: trajectories + bounds, and a zoom of the upper right corner."""
    plt = pyplot()
    if plt is None:
        return False
    planes = sorted({plane for plane, _ in results})
    fig, axes = plt.subplots(2, len(planes), figsize=(4.5 * len(planes), 8.5), squeeze=False)
    styles = {"continuous": ("tab:red", ":"), "sampled": ("tab:blue", "-")}
    for col, plane in enumerate(planes):
        any_result = next(r for (pl, _), r in results.items() if pl == plane)
        (n1, n2, _), offset = PLANES[plane]
        corner = np.array([P1_MAX, (offset - n1 * P1_MAX) / n2])
        for row, (xlim, ylim) in enumerate(
            (
                ((0.40, 0.90), (0.0, 0.50)),
                (
                    (corner[0] - ZOOM, corner[0] + ZOOM / 4),
                    (corner[1] - ZOOM, corner[1] + ZOOM / 4),
                ),
            )
        ):
            ax = axes[row][col]
            ref = any_result.references
            ax.plot(ref[:, 0], ref[:, 1], color="0.6", linestyle="-.", linewidth=0.8, label="ref")
            for method in METHODS:
                res = results.get((plane, method))
                if res is None:
                    continue
                color, ls = styles[method]
                ax.plot(
                    res.positions[:, 0],
                    res.positions[:, 1],
                    color=color,
                    linestyle=ls,
                    linewidth=1.0,
                    label=method,
                    zorder=3 if method == "sampled" else 2,
                )
                ax.plot(*res.positions[0, :2], "o", mfc="none", color=color)
                ax.plot(*res.positions[-1, :2], "o", color=color)
            _boundary_lines(ax, plane, xlim, ylim)
            ax.set_xlabel("p1 [m]")
            ax.set_ylabel("p2 [m]")
            ax.set_aspect("equal")
            title = f"plane {plane}: {PLANE_LABELS[plane]} <= 0"
            ax.set_title(title if row == 0 else f"upper right corner, plane {plane}")
        axes[0][col].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=150)
    return True


def plane_title(plane: int) -> str:
    """Heading of one plane's table."""
    return f"plane {plane}: {PLANE_LABELS[plane]} <= 0, with p1 >= 0.57, p2 >= 0.13, p1 <= 0.70"


def main(argv: list[str] | None = None) -> int:
    """Run the study of Table 3.2 for the chosen planes; print and write tables and figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=DURATION, help="T_end [s] (60)")
    parser.add_argument("--plane", type=int, nargs="+", default=sorted(PLANES), choices=[1, 2, 3])
    add_out_argument(parser, "chattering")
    parser.add_argument("--figure", default=None, help="figure path (default: OUT/figure.png)")
    parser.add_argument("--no-figure", action="store_true", help="skip the figure")
    args = parser.parse_args(argv)

    parts = [
        "# Chattering study (thesis sec. 3.2.2, Table 3.2, Fig. 3.9)",
        f"Table 3.2: M_p = {MASS} kg, K_p = {STIFFNESS} N/m, D_p = {DAMPING} Ns/m, "
        f"gamma = {GAMMA} m/s^2, T_A = {SAMPLING_TIME} s, T_end = {args.duration} s",
        f"reference: circle centre ({CENTRE[0]}, {CENTRE[1]}) m, radius {RADIUS} m, "
        f"period {PERIOD} s; start at rest at the centre",
    ]
    print("\n".join(parts[1:]))
    results = {}
    for plane in args.plane:
        for method in METHODS:
            results[plane, method] = run_chattering(
                plane, sampled=method == "sampled", duration=args.duration
            )
        table = markdown_table(COLUMNS, [results[plane, m].cells() for m in METHODS])
        section = f"{plane_title(plane)}\n\n{table}"
        print(f"\n{section}")
        parts.append(section)
    print(f"\n{LEGEND}")
    parts.append(LEGEND)
    data = {
        "parameters": {
            "mass_kg": MASS,
            "stiffness_N_per_m": STIFFNESS,
            "damping_Ns_per_m": DAMPING,
            "gamma_m_per_s2": GAMMA,
            "sampling_time_s": SAMPLING_TIME,
            "duration_s": args.duration,
            "reference": {"centre_m": CENTRE[:2], "radius_m": RADIUS, "period_s": PERIOD},
            "planes": {str(k): PLANE_LABELS[k] for k in args.plane},
        },
        "results": [r.numbers() for r in results.values()],
    }
    write_tables(args.out, "\n\n".join(parts), data)
    if not args.no_figure:
        write_figure(results, args.figure or args.out / FIGURE_FILE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
