"""Small examples of thesis ch. 3 in closed loop: Fig. 3.4 and Examples 3.6 / 3.7 (Fig. 3.3).

* Fig. 3.4 (sec. 3.2.1 / 3.2.2): a double integrator x1'' = u at the bound x1 <= 0 under
  u_nominal = -(x1 - 1), with the sampled-time method (Algorithm 1) versus continuous
  invariance control (sec. 3.1) run in sampled time, T = 1 ms, gamma = -1, 5 s from rest at
  x1 = -0.5. The continuous law switches between nominal and corrective control every couple
  of steps and overshoots the bound by O(T); the sampled-time method switches once.
* Examples 3.6 and 3.7 (sec. 3.1.6, Theorem 3.3, Fig. 3.3): two integrators x' = u from
  x0 = (11, -85), a moving bound h = 9 + cos(2 pi t) - x1 <= 0, nominal control
  u = (-0.1 x1, x1 - 0.1 x2) (Example 3.6) or (-0.1 x1, -0.1 x2) (Example 3.7), the
  Lyapunov function V = x^T P x and the boundedness condition (3.39) with V_max = 2700,
  alpha = 35. Corrective control (3.31) alone lets x2 grow in Example 3.6; with Theorem
  3.3's condition V stays bounded. In Example 3.7 the projection never increases V, so both
  runs agree once V <= V_max. Simulated with the sampled-time filter at T = 1 ms (u held
  over the step, the exact solution of x' = u).

Usage: ``safe-envs reproduce examples`` or ``python -m safe_envs.experiments.examples``, with
``[--duration 20] [--fig34-duration 5] [--out results/examples] [--no-figure]`` (a few
seconds). Written to ``--out``: ``table.md``, ``table.json``, ``fig_3_4.png`` (x1, x2 and u
over time) and ``fig_3_3.png`` (state trajectories in the x1-x2 plane with V = V_max).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control import (
    BoundednessCondition,
    ConstraintRows,
    CorrectiveControl,
    HalfSpaces,
    LyapunovRate,
)
from ..models import CartesianMass
from .reporting import (
    add_out_argument,
    markdown_table,
    pyplot,
    save_figure,
    switch_count,
    write_tables,
)

# ---------------------------------------------------------------------------------------------
# Fig. 3.4: double integrator x1'' = u, x1 <= 0, u_nominal = -(x1 - 1)
# ---------------------------------------------------------------------------------------------

FIG34_DT = 1e-3
FIG34_DURATION = 5.0
FIG34_GAMMA = -1.0
FIG34_X0 = (-0.5, 0.0)  # at rest inside; the nominal input drives x1 towards +1
#: "sampled" (Algorithm 1), "continuous" (sec. 3.1 switching law) or "nominal" (no filter)
FIG34_MODES = ("nominal", "continuous", "sampled")


@dataclass
class DoubleIntegratorRun:
    """Trajectory of :func:`run_double_integrator`: x1, x2 at steps 0..N, u and the active
    flag of the bound at steps 0..N-1."""

    mode: str
    dt: float
    x1: np.ndarray = field(repr=False)
    x2: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    active: np.ndarray = field(repr=False)


def run_double_integrator(
    mode: str, dt: float = FIG34_DT, duration: float = FIG34_DURATION
) -> DoubleIntegratorRun:
    """The Fig. 3.4 double integrator under ``mode`` (one of :data:`FIG34_MODES`)."""
    if mode not in FIG34_MODES:
        raise ValueError(f"mode must be one of {FIG34_MODES}, got {mode!r}")
    plant = CartesianMass(1.0, dim=1)
    bound = HalfSpaces([[1.0]], [0.0])
    control = CorrectiveControl(
        1,
        method="invariance",
        gamma=FIG34_GAMMA,
        sampling_time=dt if mode == "sampled" else None,
    )
    steps = round(duration / dt)
    x = np.array(FIG34_X0, dtype=float)
    x1 = np.empty(steps + 1)
    x2 = np.empty(steps + 1)
    inputs = np.empty(steps)
    active = np.zeros(steps, dtype=bool)
    for k in range(steps):
        x1[k], x2[k] = x
        u = np.array([-(x[0] - 1.0)])
        if mode != "nominal":
            u, report = control.filter(u, bound.linearize(plant.kinematics(x)))
            active[k] = report.active[0]
        inputs[k] = u[0]
        x = plant.step(x, u, dt)
    x1[steps], x2[steps] = x
    return DoubleIntegratorRun(mode, dt, x1, x2, inputs, active)


# ---------------------------------------------------------------------------------------------
# Examples 3.6 / 3.7: x' = u, h = 9 + eta - x1 with eta = cos(2 pi t), Theorem 3.3
# ---------------------------------------------------------------------------------------------

EX_DT = 1e-3
EX_DURATION = 20.0
EX_GAMMA = -1.0
EX_X0 = (11.0, -85.0)
EX_V_MAX = 2700.0
EX_ALPHA = 35.0
#: P of the Lyapunov function V = x^T P x of each example
EX_P = {"3.6": np.array([[51.0, 5.0], [5.0, 1.0]]), "3.7": np.eye(2)}
EXAMPLES = tuple(EX_P)


def nominal_control(example: str, x: np.ndarray) -> np.ndarray:
    """Nominal control of Example 3.6 or 3.7."""
    if example == "3.6":
        return np.array([-0.1 * x[0], x[0] - 0.1 * x[1]])
    return np.array([-0.1 * x[0], -0.1 * x[1]])


@dataclass
class ExampleRun:
    """Trajectory of :func:`run_example` (states, h and V at steps 0..N; per step 0..N-1
    whether the boundedness condition changed the input and whether the filter was
    feasible) and max u^T P u over the run."""

    example: str
    bounded: bool
    dt: float
    x: np.ndarray = field(repr=False)
    h: np.ndarray = field(repr=False)
    V: np.ndarray = field(repr=False)
    binding: np.ndarray = field(repr=False)
    feasible: np.ndarray = field(repr=False)
    input_energy: float = 0.0


def run_example(
    example: str, bounded: bool, dt: float = EX_DT, duration: float = EX_DURATION
) -> ExampleRun:
    """Example 3.6 or 3.7 under sampled-time invariance control, with Theorem 3.3's
    boundedness condition (3.39) (``bounded=True``) or corrective control (3.31) alone."""
    if example not in EX_P:
        raise ValueError(f"example must be one of {EXAMPLES}, got {example!r}")
    P = EX_P[example]
    condition = BoundednessCondition(v_max=EX_V_MAX, alpha=EX_ALPHA) if bounded else None
    control = CorrectiveControl(
        2, method="invariance", gamma=EX_GAMMA, sampling_time=dt, boundedness=condition
    )
    steps = round(duration / dt)
    x = np.array(EX_X0, dtype=float)
    states = np.empty((steps + 1, 2))
    h = np.empty(steps + 1)
    V = np.empty(steps + 1)
    # Whether the boundedness condition changes the input. The constraint row a = [-1, 0] acts
    # on u1 only, so by the KKT conditions (u - u_no = -sum lambda_i G_i) the projection moves
    # u2 only through the Lyapunov row: the condition binds exactly where u2 != u2_nominal.
    binding = np.zeros(steps, dtype=bool)
    feasible = np.ones(steps, dtype=bool)
    input_energy = 0.0  # max u^T P u over the run (the O(T^2) term of V[k+1] - V[k])
    for k in range(steps + 1):
        t = k * dt
        eta = np.cos(2.0 * np.pi * t)
        eta_rate = -2.0 * np.pi * np.sin(2.0 * np.pi * t)
        states[k] = x
        h[k] = 9.0 + eta - x[0]
        V[k] = x @ P @ x
        if k == steps:
            break
        # h' = eta' - u1: relative degree 1, a = [-1, 0], b = eta'.
        rows = ConstraintRows(
            derivatives=[[h[k]]], a=[[-1.0, 0.0]], b=[eta_rate], relative_degree=[1]
        )
        u_no = nominal_control(example, x)
        if bounded:
            rate = LyapunovRate(value=V[k], input_gain=2.0 * P @ x, drift=0.0)  # V' = 2 x^T P u
            u, report = control.filter(u_no, rows, rate)
        else:
            u, report = control.filter(u_no, rows)
        binding[k] = abs(u[1] - u_no[1]) > 1e-9 * (1.0 + abs(u_no[1]))
        feasible[k] = report.feasible
        input_energy = max(input_energy, float(u @ P @ u))
        x = x + dt * u  # exact: u is held over the step
    return ExampleRun(example, bounded, dt, states, h, V, binding, feasible, input_energy)


def lyapunov_slack(run: ExampleRun) -> float:
    """Discrete-time slack of Theorem 3.3's bound.

    V[k+1] = V[k] + T V' + T^2 u^T P u with V' <= alpha (V_max - V) gives the fixed point
    V_max + T max(u^T P u) / alpha: the continuous-time bound plus an O(T) term.
    """
    return run.dt * run.input_energy / EX_ALPHA


def nominal_trajectory(
    example: str, dt: float = EX_DT, duration: float = EX_DURATION
) -> np.ndarray:
    """States of the unconstrained loop x' = u_nominal (the solid line of Fig. 3.3)."""
    steps = round(duration / dt)
    states = np.empty((steps + 1, 2))
    states[0] = EX_X0
    for k in range(steps):
        states[k + 1] = states[k] + dt * nominal_control(example, states[k])
    return states


# ---------------------------------------------------------------------------------------------
# Tables and figures
# ---------------------------------------------------------------------------------------------

FIG34_LABELS = {
    "nominal": "nominal (no filter)",
    "continuous": "continuous invariance control (sec. 3.1)",
    "sampled": "sampled-time method (Algorithm 1)",
}
CONTROL_LABELS = {False: "corrective control (3.31)", True: "Theorem 3.3"}


def fig34_numbers(run: DoubleIntegratorRun) -> dict:
    """The Fig. 3.4 table's numbers of one run."""
    return {
        "mode": run.mode,
        "max_x1": float(run.x1.max()),
        "final_x1": float(run.x1[-1]),
        "switches": switch_count(run.active),
        "max_input_jump": float(np.abs(np.diff(run.u)).max()),
    }


def example_numbers(run: ExampleRun) -> dict:
    """The Examples 3.6 / 3.7 table's numbers of one run (V_max, alpha of Theorem 3.3)."""
    inside = run.V <= EX_V_MAX
    return {
        "example": run.example,
        "bounded": run.bounded,
        "feasible": bool(run.feasible.all()),
        "max_h": float(run.h.max()),
        "min_x1": float(run.x[:, 0].min()),
        "max_V": float(run.V.max()),
        "max_V_after_entering": float(run.V[int(np.argmax(inside)) :].max())
        if inside.any()
        else None,
        "final_V": float(run.V[-1]),
        "final_x": run.x[-1].tolist(),
        "binding_steps": int(run.binding.sum()),
        "lyapunov_slack": lyapunov_slack(run),
    }


def _g(x: float | None, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def format_tables(fig34: list[dict], examples: list[dict], duration: float) -> str:
    """The two printed tables (markdown)."""
    fig34_table = markdown_table(
        ["control", "max x1", "x1 at end", "switches", "max u jump"],
        [
            [
                FIG34_LABELS[r["mode"]],
                f"{r['max_x1']:+.2e}",
                f"{r['final_x1']:+.2e}",
                str(r["switches"]),
                f"{r['max_input_jump']:.3f}",
            ]
            for r in fig34
        ],
    )
    example_table = markdown_table(
        [
            "example",
            "control",
            "feasible",
            "max h",
            "min x1",
            "max V",
            "max V once <= V_max",
            "V at end",
            "x at end",
            "binding steps",
        ],
        [
            [
                r["example"],
                CONTROL_LABELS[r["bounded"]],
                "yes" if r["feasible"] else "NO",
                f"{r['max_h']:+.1e}",
                f"{r['min_x1']:.3f}",
                f"{r['max_V']:.1f}",
                _g(r["max_V_after_entering"], ".1f"),
                f"{r['final_V']:.1f}",
                "({:.2f}, {:.2f})".format(*r["final_x"]),
                str(r["binding_steps"]),
            ]
            for r in examples
        ],
    )
    return "\n\n".join(
        [
            f"Fig. 3.4: x1'' = u, x1 <= 0, u_nominal = -(x1 - 1), gamma = {FIG34_GAMMA}, "
            f"T = {FIG34_DT} s",
            fig34_table,
            f"Examples 3.6 / 3.7 (Fig. 3.3): x' = u, h = 9 + cos(2 pi t) - x1 <= 0, "
            f"x0 = {EX_X0}, V_max = {EX_V_MAX:g}, alpha = {EX_ALPHA:g}, gamma = {EX_GAMMA}, "
            f"T = {EX_DT} s, {duration:g} s; binding: steps at which the boundedness "
            "condition (3.39) changes the input",
            example_table,
        ]
    )


def write_fig34(runs: dict[str, DoubleIntegratorRun], path: str | Path) -> bool:
    """Fig. 3.4-like: x1, x2 and u over time for each control."""
    plt = pyplot()
    if plt is None:
        return False
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    styles = {"nominal": ("0.5", ":"), "continuous": ("tab:red", "-"), "sampled": ("tab:blue", "-")}
    for mode, run in runs.items():
        colour, ls = styles[mode]
        t = run.dt * np.arange(len(run.x1))
        axes[0].plot(t, run.x1, ls, color=colour, linewidth=1.0, label=FIG34_LABELS[mode])
        axes[1].plot(t, run.x2, ls, color=colour, linewidth=1.0)
        axes[2].step(t[:-1], run.u, ls, color=colour, linewidth=0.8, where="post")
    axes[0].axhline(0.0, color="k", linestyle="--", linewidth=0.8)
    axes[0].set_ylim(-0.6, 0.3)
    axes[0].set_ylabel("x1")
    axes[1].set_ylabel("x2")
    axes[2].set_ylabel("u")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle("Fig. 3.4: double integrator at the bound x1 <= 0", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return True


def write_fig33(runs: dict[tuple[str, bool], ExampleRun], path: str | Path) -> bool:
    """Fig. 3.3-like: state trajectories of Examples 3.6 and 3.7 with the isoline V = V_max
    and the band the moving bound sweeps (8 <= x1 <= 10)."""
    plt = pyplot()
    if plt is None:
        return False
    fig, axes = plt.subplots(1, len(EXAMPLES), figsize=(6 * len(EXAMPLES), 5), squeeze=False)
    grid = np.linspace(-120.0, 120.0, 241)
    X1, X2 = np.meshgrid(np.linspace(-15.0, 15.0, 241), grid)
    for ax, example in zip(axes[0], EXAMPLES, strict=True):
        some = next(r for (ex, _), r in runs.items() if ex == example)
        P = EX_P[example]
        V = P[0, 0] * X1**2 + 2.0 * P[0, 1] * X1 * X2 + P[1, 1] * X2**2
        ax.contour(X1, X2, V, levels=[EX_V_MAX], colors="k", linewidths=1.2)
        ax.axvspan(8.0, 10.0, color="0.85")
        duration = some.dt * (len(some.V) - 1)
        free = nominal_trajectory(example, some.dt, duration)
        ax.plot(free[:, 0], free[:, 1], "-", color="0.5", linewidth=1.0, label="nominal")
        for (ex, bounded), run in runs.items():
            if ex != example:
                continue
            style = ("--", "tab:blue") if bounded else ("-", "tab:red")
            ax.plot(
                run.x[:, 0],
                run.x[:, 1],
                style[0],
                color=style[1],
                linewidth=1.0,
                label=CONTROL_LABELS[bounded],
            )
        ax.set_xlim(-15.0, 15.0)
        ax.set_ylim(-120.0, 120.0)
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
        ax.set_title(f"Example {example}")
        ax.legend(fontsize=8, loc="lower left")
    fig.suptitle("Fig. 3.3: moving bound (shaded band) and V = V_max (black)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return True


def main(argv: list[str] | None = None) -> int:
    """Run Fig. 3.4 and Examples 3.6 / 3.7; print and write the tables and figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--duration", type=float, default=EX_DURATION, help="Examples 3.6 / 3.7 t_end [s] (20)"
    )
    parser.add_argument(
        "--fig34-duration", type=float, default=FIG34_DURATION, help="Fig. 3.4 t_end [s] (5)"
    )
    add_out_argument(parser, "examples")
    parser.add_argument("--no-figure", action="store_true", help="skip the figures")
    args = parser.parse_args(argv)
    if args.duration <= 0 or args.fig34_duration <= 0:
        parser.error("durations must be positive")

    fig34 = {
        mode: run_double_integrator(mode, duration=args.fig34_duration) for mode in FIG34_MODES
    }
    examples = {
        (example, bounded): run_example(example, bounded, duration=args.duration)
        for example in EXAMPLES
        for bounded in (False, True)
    }
    fig34_rows = [fig34_numbers(r) for r in fig34.values()]
    example_rows = [example_numbers(r) for r in examples.values()]
    tables = format_tables(fig34_rows, example_rows, args.duration)
    print(tables)
    write_tables(
        args.out,
        "# Fig. 3.4 and Examples 3.6 / 3.7 (thesis sec. 3.1.6, 3.2)\n\n" + tables,
        {
            "fig_3_4": {"dt": FIG34_DT, "duration": args.fig34_duration, "runs": fig34_rows},
            "examples_3_6_3_7": {
                "dt": EX_DT,
                "duration": args.duration,
                "v_max": EX_V_MAX,
                "alpha": EX_ALPHA,
                "runs": example_rows,
            },
        },
    )
    if not args.no_figure:
        write_fig34(fig34, args.out / "fig_3_4.png")
        write_fig33(examples, args.out / "fig_3_3.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
