"""Augmented versus standard invariance control on the pendulum, thesis sec. 3.2.1
(Table 3.1, Fig. 3.6, Example 3.8).

The theta-subsystem of :class:`~safe_envs.models.CartPole` (Table 3.1's parameters) starts at
rest at theta = -5 deg under PD control u = -kP theta - kD theta' towards upright, with the
velocity bound theta' <= theta'_max, theta'_max = 1 deg/s switched to 1.5 deg/s at t = 1 s.
Compared: standard invariance control (sec. 3.1, gamma = -0.1, relative degree 1), which
switches between nominal and corrective input every few steps, and augmented invariance
control (3.43)-(3.48) with the single integrator chi' = u_a of Example 3.8 (gamma = -10,
k0 = 1 and 5 in the augmented nominal law (3.47)), whose input u = chi is continuous.

Choices the text leaves open or that the model forces:

* kP: CartPole has the correct sign of the g cos(theta) term (see its docstring), which turns
  the effective gravity stiffness from (M - m) g = 8.83 N into (M + m) g = 10.79 N, so Table
  3.1's kP = 10 N no longer stabilizes the upright pendulum; kP = 10 + 2 m g gives the
  closed-loop linearization of the printed model with kP = 10 (:func:`stiffness`).
* chi(0) = u_nominal(x0): with chi(0) = 0 and k0 = 1 the pendulum falls before chi catches up;
  starting at the nominal input gives e_no(0) = 0 in (3.47) / Lemma 3.5.
* The integrator chi' = u_a is simulated as part of the continuous augmented system (3.43),
  u_a held over the step, so the plant sees u = chi ramping within the step; this is the
  system the sampled-time conditions on the augmented rows predict. (Holding chi[k] over the
  step instead breaks that prediction by T^2/2 a u_a per step, an O(T) overshoot;
  ``AugmentedInvarianceControl.step`` returns the ramp's mean for plants with a zero-order
  hold.)
* Step size: the thesis integrates with forward Euler at 1e-5 s; here the plant is integrated
  with classical Runge-Kutta at T = 2e-4 s (``--dt``), which keeps the three runs at a few
  seconds.

Usage: ``safe-envs reproduce pendulum`` or ``python -m safe_envs.experiments.pendulum``, with
``[--dt 2e-4] [--duration 3] [--out results/pendulum] [--figure PATH | --no-figure]`` (about
10 s on 2 cores). Written to ``--out``: ``table.md`` (Table 3.1's parameters and the results),
``table.json`` and ``figure.png`` (like Fig. 3.6: theta' and its bound, theta, u).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control import AugmentedInvarianceControl, ConstraintRows, CorrectiveControl
from ..control.augmented import augment_rows
from ..models import CartPole, ControlAffineModel
from .reporting import (
    FIGURE_FILE,
    add_out_argument,
    markdown_table,
    pyplot,
    save_figure,
    switch_count,
    write_tables,
)

DEG = np.pi / 180.0
DT = 2e-4  # the thesis uses 1e-5 s; 2e-4 s keeps the three runs at a few seconds
DURATION = 3.0
SWITCH_TIME = 1.0
X0 = (0.0, 0.0, -5.0 * DEG, 0.0)  # [s, s', theta, theta']
KD = 1.0
GAMMA_STANDARD = -0.1
GAMMA_AUGMENTED = -10.0
#: theta'_max before and after SWITCH_TIME [rad/s] (Table 3.1)
BOUNDS = (1.0 * DEG, 1.5 * DEG)
AUGMENTED = ("k0=1", "k0=5")
MODES = ("standard", *AUGMENTED)


def velocity_bound(t: float) -> float:
    """theta'_max of Table 3.1: 1 deg/s, switched to 1.5 deg/s at t = 1 s."""
    return BOUNDS[0] if t < SWITCH_TIME else BOUNDS[1]


def stiffness(plant: CartPole) -> float:
    """Stiffness that gives CartPole the linearization of the thesis's pendulum with kP = 10.

    The thesis's pendulum (sec. 3.2.1) linearizes to l M theta'' = (M - m) g theta + u; the
    CartPole model (the correct derivation, see its docstring) to (M + m) g theta + u. With
    kP = 10 N < (M + m) g = 10.79 N the printed PD gains do not stabilize the CartPole;
    kP = 10 + 2 m g gives both the same closed-loop linearization.
    """
    return 10.0 + 2.0 * plant.m * plant.g


def theta_closed_loop_eigenvalues(plant: CartPole, kp: float) -> np.ndarray:
    """Eigenvalues of the linearized (theta, theta') loop under u = -kp theta - kD theta'."""

    def rate(theta_state: np.ndarray) -> np.ndarray:
        x = np.array([0.0, 0.0, theta_state[0], theta_state[1]])
        u = np.array([-kp * x[2] - KD * x[3]])
        return (plant.f(x) + plant.G(x) @ u)[2:]

    eps = 1e-7
    jac = np.column_stack([(rate(eps * e) - rate(-eps * e)) / (2.0 * eps) for e in np.eye(2)])
    return np.linalg.eigvals(jac)


def direction_rate(func: Callable[[np.ndarray], float], x: np.ndarray, v: np.ndarray) -> float:
    """d/ds func(x + s v) at s = 0 by a central difference (the Lie derivative L_v func)."""
    s = 1e-6
    return (func(x + s * v) - func(x - s * v)) / (2.0 * s)


@dataclass
class PendulumRun:
    """Trajectory of :func:`run_pendulum`, sampled at steps 0..N-1.

    ``row_errors`` (augmented modes): largest difference, at ten steps, between the
    augmented rows of :func:`~safe_envs.control.augmented.augment_rows` and the numerical
    Lie derivatives of the augmented model; ``chi_drift``: |chi simulated - chi of the
    filter's integrator| at the end.
    """

    mode: str
    dt: float
    theta: np.ndarray = field(repr=False)
    rate: np.ndarray = field(repr=False)
    bound: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    active: np.ndarray = field(repr=False)
    row_errors: np.ndarray | None = field(default=None, repr=False)
    chi_drift: float | None = None


def run_pendulum(mode: str, dt: float = DT, duration: float = DURATION) -> PendulumRun:
    """mode: "standard" (sec. 3.1, gamma = -0.1) or "k0=<k0>" (augmented, gamma = -10)."""
    if mode != "standard" and not mode.startswith("k0="):
        raise ValueError(f"mode must be 'standard' or 'k0=<value>', got {mode!r}")
    plant = CartPole()
    kp = stiffness(plant)
    steps = round(duration / dt)
    theta = np.empty(steps)
    theta_rate = np.empty(steps)
    bounds = np.empty(steps)
    inputs = np.empty(steps)
    active = np.zeros(steps, dtype=bool)
    row_errors = []
    x = np.array(X0, dtype=float)

    if mode == "standard":
        control = CorrectiveControl(1, method="invariance", gamma=GAMMA_STANDARD)
        for k in range(steps):
            bound = velocity_bound(k * dt)
            f, G = plant.f(x), plant.G(x)
            # y = theta' - theta'_max, y' = f_4 + G_4 u: relative degree 1.
            rows = ConstraintRows([[x[3] - bound]], [[G[3, 0]]], [f[3]], [1])
            u, report = control.filter(np.array([-kp * x[2] - KD * x[3]]), rows)
            theta[k], theta_rate[k], bounds[k], inputs[k] = x[2], x[3], bound, u[0]
            active[k] = report.active[0]
            x = plant.step(x, u, dt)
        return PendulumRun(mode, dt, theta, theta_rate, bounds, inputs, active)

    # Augmented system (3.43)-(3.44) with the single integrator of Example 3.8: state
    # [x, chi], f~ = [f(x) + G(x) chi, 0], G~ = [0; 1], simulated as one continuous system
    # with u_a held over the step, so u = chi is continuous (piecewise linear).
    k0 = float(mode.split("=")[1])
    current = {"bound": velocity_bound(0.0)}
    g_aug = np.zeros((5, 1))
    g_aug[4, 0] = 1.0
    augmented = ControlAffineModel(
        f=lambda z: np.concatenate((plant.f(z[:4]) + plant.G(z[:4])[:, 0] * z[4], [0.0])),
        G=lambda z: g_aug,
        constraints=[lambda z: z[3] - current["bound"]],
        relative_degree=[2],
    )
    u0 = -kp * x[2] - KD * x[3]
    # chi starts at the nominal input, so e_no = u - u_no starts at 0 (Lemma 3.5).
    augmented_control = AugmentedInvarianceControl(
        1, k0=k0, sampling_time=dt, gamma=GAMMA_AUGMENTED, initial_input=[u0]
    )
    z = np.concatenate((x, [u0]))
    check_every = max(steps // 10, 1)
    for k in range(steps):
        current["bound"] = bound = velocity_bound(k * dt)
        x, chi = z[:4], augmented_control.input
        f, G = plant.f(x), plant.G(x)
        x_rate = f + G @ chi
        rows = ConstraintRows([[x[3] - bound]], [[G[3, 0]]], [f[3]], [1])
        # (3.45): the augmented rows need a' and b' along the augmented drift.
        a_rate = direction_rate(lambda y: plant.G(y)[3, 0], x, x_rate)
        b_rate = direction_rate(lambda y: plant.f(y)[3], x, x_rate)
        rows_aug = augment_rows(rows, chi, [[a_rate]], [b_rate])
        if k % check_every == 0:
            # Cross-check against the model's numerical Lie derivatives of the augmented system.
            ref = augmented.rows(z)
            row_errors.append(
                max(
                    np.abs(ref.derivatives - rows_aug.derivatives).max(),
                    np.abs(ref.a - rows_aug.a).max(),
                    np.abs(ref.b - rows_aug.b).max(),
                )
            )
        u_no = np.array([-kp * x[2] - KD * x[3]])
        u_no_rate = np.array([-kp * x_rate[2] - KD * x_rate[3]])
        chi_now = augmented_control.input
        _, report = augmented_control.step(u_no, u_no_rate, rows_aug)
        u_a = augmented_control.rate
        theta[k], theta_rate[k], bounds[k], inputs[k] = x[2], x[3], bound, chi_now[0]
        active[k] = report.active[0]
        z = augmented.step(z, u_a, dt)
    return PendulumRun(
        mode,
        dt,
        theta,
        theta_rate,
        bounds,
        inputs,
        active,
        row_errors=np.array(row_errors),
        chi_drift=abs(z[4] - augmented_control.input[0]),
    )


# ---------------------------------------------------------------------------------------------
# Tables and figure
# ---------------------------------------------------------------------------------------------

LABELS = {
    "standard": "standard (sec. 3.1)",
    "k0=1": "augmented, k0 = 1",
    "k0=5": "augmented, k0 = 5",
}


def parameters(dt: float) -> dict:
    """Table 3.1's parameters as used here (kP adjusted, see :func:`stiffness`)."""
    plant = CartPole()
    return {
        "pole_mass_kg": plant.m,
        "cart_mass_kg": plant.M,
        "length_m": plant.l,
        "gravity_m_per_s2": plant.g,
        "kP_N": stiffness(plant),
        "kD_Ns": KD,
        "gamma_standard": GAMMA_STANDARD,
        "gamma_augmented": GAMMA_AUGMENTED,
        "theta_rate_max_deg_per_s": [b / DEG for b in BOUNDS],
        "switch_time_s": SWITCH_TIME,
        "theta0_deg": X0[2] / DEG,
        "dt_s": dt,
    }


def run_numbers(run: PendulumRun) -> dict:
    """The result table's numbers of one run."""
    excess = run.rate - run.bound
    before = run.bound == BOUNDS[0]
    return {
        "mode": run.mode,
        "max_excess_rad_per_s": float(excess.max()),
        "max_excess_before_switch_rad_per_s": float(excess[before].max()),
        "max_excess_after_switch_rad_per_s": float(excess[~before].max()),
        "final_theta_deg": float(run.theta[-1] / DEG),
        "max_input_jump_N": float(np.abs(np.diff(run.u)).max()),
        "switches": switch_count(run.active),
        "max_row_error": None if run.row_errors is None else float(run.row_errors.max()),
    }


def format_tables(params: dict, rows: list[dict], duration: float) -> str:
    """Table 3.1's parameters and the results table (markdown)."""
    units = {
        "pole_mass_kg": ("m", "kg"),
        "cart_mass_kg": ("M", "kg"),
        "length_m": ("l", "m"),
        "gravity_m_per_s2": ("g", "m/s^2"),
        "kP_N": ("kP (10 + 2 m g)", "N"),
        "kD_Ns": ("kD", "Ns"),
        "gamma_standard": ("gamma, standard", ""),
        "gamma_augmented": ("gamma, augmented", ""),
        "theta_rate_max_deg_per_s": ("theta'_max before / after t = 1 s", "deg/s"),
        "theta0_deg": ("theta(0)", "deg"),
        "dt_s": ("T (thesis: 1e-5)", "s"),
    }
    param_rows = []
    for key, (name, unit) in units.items():
        value = params[key]
        text = " / ".join(f"{v:g}" for v in value) if isinstance(value, list) else f"{value:g}"
        param_rows.append([name, text, unit])
    results = markdown_table(
        [
            "control",
            "max theta' - theta'_max [rad/s]",
            "before / after switch",
            "theta(end) [deg]",
            "max u jump [N]",
            "switches",
            "row error",
        ],
        [
            [
                LABELS.get(r["mode"], r["mode"]),
                f"{r['max_excess_rad_per_s']:+.1e}",
                f"{r['max_excess_before_switch_rad_per_s']:+.1e} / "
                f"{r['max_excess_after_switch_rad_per_s']:+.1e}",
                f"{r['final_theta_deg']:.2f}",
                f"{r['max_input_jump_N']:.1e}",
                str(r["switches"]),
                "n/a" if r["max_row_error"] is None else f"{r['max_row_error']:.1e}",
            ]
            for r in rows
        ],
    )
    return "\n\n".join(
        [
            "Table 3.1: model and controller parameters",
            markdown_table(["parameter", "value", "unit"], param_rows),
            f"Results over {duration:g} s: theta' - theta'_max > 0 is a violation; switches: "
            "active <-> inactive transitions of the constraint; row error: augmented rows vs "
            "the model's numerical Lie derivatives",
            results,
        ]
    )


def write_figure(runs: dict[str, PendulumRun], path: str | Path) -> bool:
    """Fig. 3.6-like: theta' - theta'_max, theta' with its bound, theta and u over time."""
    plt = pyplot()
    if plt is None:
        return False
    fig, axes = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    styles = {"standard": ("tab:red", "-"), "k0=1": ("tab:green", "--"), "k0=5": ("tab:blue", ":")}
    for mode, run in runs.items():
        colour, ls = styles.get(mode, ("k", "-"))
        t = run.dt * np.arange(len(run.theta))
        label = LABELS.get(mode, mode)
        axes[0].plot(t, (run.rate - run.bound) / DEG, ls, color=colour, lw=1.0, label=label)
        axes[1].plot(t, run.rate / DEG, ls, color=colour, lw=1.0)
        axes[2].plot(t, run.theta / DEG, ls, color=colour, lw=1.0)
        axes[3].plot(t, run.u, ls, color=colour, lw=0.8)
    some = next(iter(runs.values()))
    t = some.dt * np.arange(len(some.bound))
    axes[1].plot(t, some.bound / DEG, color="k", lw=0.8, label="theta'_max")
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("theta' - theta'_max [deg/s]")
    axes[1].set_ylabel("theta' [deg/s]")
    axes[2].set_ylabel("theta [deg]")
    axes[3].set_ylabel("u [N]")
    axes[3].set_xlabel("t [s]")
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    fig.suptitle("Fig. 3.6: pendulum, standard vs augmented invariance control", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return True


def main(argv: list[str] | None = None) -> int:
    """Run the three controllers of Fig. 3.6; print and write the tables and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dt", type=float, default=DT, help="step [s] (2e-4; thesis 1e-5)")
    parser.add_argument("--duration", type=float, default=DURATION, help="t_end [s] (3)")
    add_out_argument(parser, "pendulum")
    parser.add_argument("--figure", default=None, help="figure path (default: OUT/figure.png)")
    parser.add_argument("--no-figure", action="store_true", help="skip the figure")
    args = parser.parse_args(argv)
    if not 0 < args.dt < args.duration:
        parser.error("need 0 < dt < duration")
    if args.duration <= SWITCH_TIME:
        parser.error(f"duration must exceed the bound's switch time {SWITCH_TIME} s")

    runs = {mode: run_pendulum(mode, dt=args.dt, duration=args.duration) for mode in MODES}
    params = parameters(args.dt)
    rows = [run_numbers(r) for r in runs.values()]
    tables = format_tables(params, rows, args.duration)
    print(tables)
    write_tables(
        args.out,
        "# Pendulum, augmented vs standard invariance control (thesis sec. 3.2.1)\n\n" + tables,
        {"parameters": params, "duration_s": args.duration, "runs": rows},
    )
    if not args.no_figure:
        write_figure(runs, args.figure or args.out / FIGURE_FILE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
