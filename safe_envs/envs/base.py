"""What every safe_envs environment shares: the safety contract, action checks and costs.

An env exposes, next to the Gymnasium API, what a safety filter needs (DESIGN.md,
"Contracts"):

* :meth:`SafeEnv.constraint_values` -- h of every guaranteed constraint at the current state,
  ``<= 0`` admissible, in the order of :attr:`SafeEnv.constraint_groups`;
* :meth:`SafeEnv.safety_rows` -- the same constraints linearized at the current state
  (:class:`~safe_envs.control.ConstraintRows`: h, its derivatives, a, b, relative degree);
* :meth:`SafeEnv.action_to_input` / :meth:`SafeEnv.input_to_action` -- the affine map between
  the normalized action in [-1, 1]^k and the physical input u the rows are written in;
* :attr:`SafeEnv.control_period` -- the sampling time T_A of the input (zero-order hold);
* :meth:`SafeEnv.filter_defaults` -- the filter parameters that suit the env.

Actions are applied as given, *not* clipped to the action space: the space is the policy's
range, and a safety filter may need a larger input than the policy can ask for (e.g. to brake).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ..control import ConstraintRows
from .simulation import Simulation


def check_uncertainty(model, dim: int, name: str):
    """``model`` if it is an uncertainty description (``sample``, ``radius``, ``bound``) of
    ``dim`` dimensions, or None; ValueError naming the argument otherwise."""
    if model is None:
        return None
    if not all(hasattr(model, attr) for attr in ("sample", "radius", "bound", "dim")):
        raise ValueError(
            f"{name} must be an uncertainty model from safe_envs.control (BallUncertainty, "
            f"BoxUncertainty, RadialUncertainty, GaussianUncertainty, SampledUncertainty), "
            f"got {model!r}"
        )
    if model.dim != dim:
        raise ValueError(f"{name} must be {dim}-dimensional, got a {model.dim}-dimensional model")
    return model


def check_render_mode(render_mode: str | None, modes) -> str | None:
    """``render_mode`` if it is one of ``modes`` or None; ValueError naming the choices."""
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
    return render_mode


def require_positive(allow_zero: bool = False, **values: float) -> None:
    """ValueError naming the first constructor argument that is not a finite positive (or,
    with ``allow_zero``, non-negative) number."""
    for name, value in values.items():
        try:
            ok = bool(np.isfinite(value) and (value >= 0 if allow_zero else value > 0))
        except TypeError:
            ok = False
        if not ok:
            kind = "non-negative" if allow_zero else "positive"
            raise ValueError(f"{name} must be a {kind} number, got {value!r}")


class SafeEnv(gym.Env[np.ndarray, np.ndarray]):
    """Base of the single-agent envs; subclasses implement the hooks at the bottom.

    Subclasses set in ``__init__``: :attr:`action_space`, :attr:`observation_space`,
    :attr:`input_scale`, :attr:`control_period`, :attr:`constraint_groups`, :attr:`sim`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"]}

    #: h above this counts as a violation in ``info["cost"]``: a number, or one per constraint
    #: group. The default is round-off; envs whose guarantee holds up to a stated numerical
    #: error (nonlinear constraints over a sampling interval, PyBullet's integrator) say so.
    violation_tolerance: float | dict[str, float] = 1e-9
    #: the physical input u per unit of action: u = input_offset + input_scale * action.
    input_scale: np.ndarray
    control_period: float
    constraint_groups: tuple[str, ...]
    sim: Simulation

    def __init__(self, render_mode: str | None = None):
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self._last_observation: np.ndarray | None = None
        self._diverged = False

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        """h of every guaranteed constraint at the current state (``<= 0`` admissible)."""
        raise NotImplementedError

    def safety_rows(self, uncertain: Mapping[str, Any] | None = None) -> ConstraintRows:
        """The constraints linearized at the current state, in the physical input u.

        For an env with :attr:`uncertainty`, the rows are those of the constraint geometry
        the filter is told (the nominal / measured positions), and ``uncertain`` maps groups
        to :class:`~safe_envs.control.satisfaction.Bounded` or ``Scenarios`` row specs
        (see :meth:`~safe_envs.control.ConstraintSet.linearize`).
        """
        raise NotImplementedError

    @property
    def uncertainty(self) -> dict[str, Any]:
        """The uncertainty model per constraint group whose true geometry the filter does not
        know (ch. 4): e.g. ``{"obstacles": BallUncertainty(0.2, 2)}``. Empty: every
        constraint is known exactly (the default)."""
        return getattr(self, "_uncertainty", {})

    def safety_rows_ahead(self, u: np.ndarray, dt: float) -> ConstraintRows:
        """The rows at the state reached after holding ``u`` for ``dt`` from the current one
        (the env's model, nothing is stepped). Augmented invariance control differences them
        with :meth:`safety_rows` for a' and b' (3.45); envs that cannot predict raise."""
        raise NotImplementedError(
            f"{type(self).__name__} does not predict its safety rows, which "
            "method='augmented' needs; use method='invariance' or 'cbf'"
        )

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Filter parameters that suit this env for ``method`` (overridable by the user)."""
        return {}

    def input_offset(self) -> np.ndarray:
        """The part of u that is not the policy's: e.g. a measured human push, gravity
        compensation. Zero unless the env says otherwise."""
        return np.zeros(self.input_scale.shape[0])

    def action_to_input(self, action) -> np.ndarray:
        """Physical input u for a normalized action (checked: shape, NaN/inf)."""
        return self.input_offset() + self.input_scale * self.check_action(action)

    def input_to_action(self, u: np.ndarray) -> np.ndarray:
        """The action that makes :meth:`step` apply the physical input ``u``."""
        return (np.asarray(u, dtype=float) - self.input_offset()) / self.input_scale

    def check_action(self, action) -> np.ndarray:
        """The action as a float array of the action space's shape, or a clear ValueError."""
        arr = np.asarray(action, dtype=float)
        shape = self.action_space.shape
        if arr.shape != shape:
            if arr.size == int(np.prod(shape)) and arr.ndim <= 1:
                arr = arr.reshape(shape)
            else:
                raise ValueError(
                    f"{type(self).__name__}: action must have shape {shape}, got {np.shape(action)}"
                )
        if not np.isfinite(arr).all():
            raise ValueError(f"{type(self).__name__}: action contains NaN or inf: {arr}")
        return arr

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._diverged = False
        self._reset_scene(options or {})
        observation = self._observation()
        self._last_observation = observation
        self._last_h = self.constraint_values()
        return observation, self._info(self._last_h)

    def step(self, action):
        if self._last_observation is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        if self._diverged:
            raise RuntimeError(
                f"{type(self).__name__}: the physics diverged in the last step; call reset()"
            )
        u = self.action_to_input(action)
        self._simulate(u)
        if not self._state_is_finite():
            # Never hand NaNs on: end the episode, repeat the last good observation and its
            # constraint values (the info keys stay those of every other step).
            self._diverged = True
            info = self._info(self._last_h)
            info["physics_diverged"] = True
            info["applied_input"] = u
            return self._last_observation.copy(), 0.0, True, False, info
        if self.render_mode == "human":
            self._sync_scene()
        observation = self._observation()
        self._last_observation = observation
        h = self.constraint_values()
        self._last_h = h
        info = self._info(h)
        info["applied_input"] = u
        reward = float(self._reward(u))
        return observation, reward, bool(self._task_terminated()), False, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._render_frame()
        return None

    def close(self) -> None:
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    def _info(self, h: np.ndarray) -> dict[str, Any]:
        """``cost``: violated constraints this step; ``cost_<group>`` per group."""
        violated = h > self.tolerances()
        info: dict[str, Any] = {
            "cost": int(violated.sum()),
            "constraint_margin": float(h.max()),
            "physics_diverged": False,
        }
        for key, mask in self._group_masks().items():
            info[key] = int(violated[mask].sum())
        info.update(self._extra_info())
        return info

    def tolerances(self) -> np.ndarray:
        """:attr:`violation_tolerance` for every constraint row."""
        rows = getattr(self, "_tolerances", None)
        if rows is None:
            tol = self.violation_tolerance
            if isinstance(tol, dict):
                rows = np.array([float(tol[g]) for g in self.constraint_groups])
            else:
                rows = np.full(len(self.constraint_groups), float(tol))
            self._tolerances = rows
        return rows

    def _group_masks(self) -> dict[str, np.ndarray]:
        masks = getattr(self, "_masks", None)
        if masks is None:
            groups = np.asarray(self.constraint_groups, dtype=object)
            masks = {f"cost_{g}": groups == g for g in dict.fromkeys(self.constraint_groups)}
            self._masks = masks
        return masks

    # ------------------------------------------------------------------ subclass hooks
    def _reset_scene(self, options: dict) -> None:
        """Draw a new episode from ``self.np_random`` and place every body."""
        raise NotImplementedError

    def _simulate(self, u: np.ndarray) -> None:
        """Hold the physical input ``u`` for one control period."""
        raise NotImplementedError

    def _observation(self) -> np.ndarray:
        raise NotImplementedError

    def _reward(self, u: np.ndarray) -> float:
        raise NotImplementedError

    def _task_terminated(self) -> bool:
        """Task end (success, failure); never a constraint violation."""
        return False

    def _state_is_finite(self) -> bool:
        raise NotImplementedError

    def _sync_scene(self) -> None:
        """Move the drawn bodies (markers) to the current state."""

    def _render_frame(self) -> np.ndarray:
        raise NotImplementedError

    def _extra_info(self) -> dict[str, Any]:
        """Env-specific entries of ``info``."""
        return {}
