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
A huge finite action never gives a NaN / inf observation or reward, nor a non-finite number
in a PyBullet call: an input that overflows is not simulated, and a state the float32
observation cannot hold ends the episode with ``physics_diverged`` (:meth:`SafeEnv.step`).

Every env (single- and multi-agent) pickles through :class:`ReplayPickling`: a PyBullet client
cannot travel, so a pickle holds the constructor arguments, the last ``reset`` call and the
actions stepped since, and unpickling builds the env anew (with its own client) and replays
them (docs/envs.md, "Processes, pickling, resources").
"""

from __future__ import annotations

import copy
import functools
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, cast

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from ..control import ConstraintRows
from ..control._validation import nonnegative, positive
from ..control.satisfaction import Bounded, Scenarios
from ..control.uncertainty import UncertaintyModel
from .simulation import Simulation

if TYPE_CHECKING:
    from typing import Self

    from gymnasium import spaces

#: what ``reset`` returns: the observation and the info
ResetResult = tuple[np.ndarray, dict[str, Any]]
#: what ``step`` returns: observation, reward, terminated, truncated, info
StepResult = tuple[np.ndarray, float, bool, bool, dict[str, Any]]


def check_uncertainty(model: object, dim: int, name: str) -> UncertaintyModel | None:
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
    checked = cast(UncertaintyModel, model)  # (it has the members)
    if checked.dim != dim:
        raise ValueError(f"{name} must be {dim}-dimensional, got a {checked.dim}-dimensional model")
    return checked


def check_render_mode(render_mode: str | None, modes: Sequence[str]) -> str | None:
    """``render_mode`` if it is one of ``modes`` or None; ValueError naming the choices."""
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
    return render_mode


def require_positive(allow_zero: bool = False, **values: float) -> None:
    """TypeError / ValueError naming the first constructor argument that is not a finite
    positive (or, with ``allow_zero``, non-negative) number (:mod:`safe_envs.control.
    _validation`)."""
    check = nonnegative if allow_zero else positive
    for name, value in values.items():
        check(value, name)  # TypeError for a non-number (True too), ValueError for the rest


def check_reset_options(name: str, options: Any, accepted: tuple[str, ...]) -> dict[str, Any]:
    """``options`` of ``reset`` as a dict (None: empty): TypeError if it is not a mapping,
    ValueError naming the keys that ``name`` does not take (and those it does)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(f"{name}: reset options must be a dict or None, got {options!r}")
    unknown = sorted(map(str, set(options) - set(accepted)))
    if unknown:
        takes = f"it takes {sorted(accepted)}" if accepted else "it takes none"
        raise ValueError(f"{name}: unknown reset options {unknown}; {takes}")
    return dict(options)


def real_array(value: Any, what: str) -> np.ndarray:
    """``value`` as a float64 array, or TypeError naming ``what`` if it is not made of real
    numbers (a dict, strings, complex numbers, None, other objects): ``np.asarray(...,
    dtype=float)`` would either fail with a message that does not say whose input it was, or
    drop an imaginary part without a word."""
    if isinstance(value, Mapping | str | bytes):
        raise TypeError(f"{what} must be an array of real numbers, got {value!r}")
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{what} must be an array of real numbers, got {value!r}")
    return arr.astype(float)


class _ActionLog:
    """The actions stepped since the last reset, in the order they were applied.

    Float actions of one shape (the single-agent envs) go into one growing float64 array (8
    bytes per number, whatever the policy's dtype: the envs convert to float64 on entry, so
    the replayed action is the applied one); anything else (the multi-agent envs' dicts) is
    kept as a copy per step.
    """

    def __init__(self) -> None:
        self._rows: np.ndarray | None = None
        self._shape: tuple[int, ...] = ()
        self._objects: list[Any] | None = None
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, action: Any) -> None:
        if self._objects is None and not isinstance(action, Mapping):
            arr = np.asarray(action)
            if arr.dtype.kind in "fiub" and (self._count == 0 or arr.shape == self._shape):
                self._append_row(arr)
                return
            if self._count:  # a different kind of action: keep every action as an object
                self._objects = list(self)
        if self._objects is None:
            self._objects = []
        self._objects.append(_copy_action(action))
        self._count += 1

    def _append_row(self, arr: np.ndarray) -> None:
        if self._rows is None or self._count == self._rows.shape[0]:
            grown = np.empty((max(16, 2 * self._count), arr.size))
            if self._rows is not None:
                grown[: self._count] = self._rows[: self._count]
            self._rows = grown
            self._shape = arr.shape
        self._rows[self._count] = arr.reshape(-1)
        self._count += 1

    def __iter__(self) -> Iterator[Any]:
        if self._objects is not None:
            yield from self._objects
        elif self._rows is not None:
            for k in range(self._count):
                yield self._rows[k].reshape(self._shape).copy()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if self._rows is not None:
            state["_rows"] = self._rows[: self._count].copy()  # no unused capacity
        return state


def _copy_action(action: Any) -> Any:
    """A copy the policy cannot change afterwards (it may reuse its arrays)."""
    if isinstance(action, Mapping):
        return {
            k: v.copy() if type(v) is np.ndarray else _copy_action(v) for k, v in action.items()
        }
    if isinstance(action, np.ndarray):
        return action.copy()
    return copy.deepcopy(action)


class _History:
    """What an env was asked since it was built: the last reset and the actions since."""

    def __init__(self) -> None:
        self.reset: tuple[Any, Any, dict[str, Any]] | None = None  # seed, options, RNG states
        self.actions = _ActionLog()
        self.proposals = _ActionLog()  # the policy's own action of each step (a filter's input)
        self.busy = False  # inside a recorded call (super() chains record once)

    def __getstate__(self) -> dict[str, Any]:
        return {"reset": self.reset, "actions": self.actions, "proposals": self.proposals}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state, busy=False)


def _generators(env: Any) -> dict[str, np.random.Generator]:
    """The env's own numpy Generators (attributes holding one; gym's ``_np_random`` among them)."""
    return {k: v for k, v in vars(env).items() if isinstance(v, np.random.Generator)}


def _generator_states(env: Any) -> dict[str, Mapping[str, Any]]:
    return {k: copy.deepcopy(g.bit_generator.state) for k, g in _generators(env).items()}


def _set_generator_states(env: Any, states: Mapping[str, Mapping[str, Any]]) -> None:
    """Put each Generator into its saved state, in place where the env has one of the same
    kind (other objects, such as a simulated human, may hold the same Generator)."""
    own = _generators(env)
    for name, state in states.items():
        generator = own.get(name)
        if generator is None or type(generator.bit_generator).__name__ != state["bit_generator"]:
            bit_generator = getattr(np.random, state["bit_generator"])()
            generator = np.random.Generator(bit_generator)
            setattr(env, name, generator)
        generator.bit_generator.state = copy.deepcopy(state)


def _recorded(method: Callable, kind: str) -> Callable:
    """``reset`` / ``step`` that note the call in the env's history (see ReplayPickling)."""

    @functools.wraps(method)
    def recorded(self: Any, *args: Any, **kwargs: Any) -> Any:
        history = self.__dict__.get("_history")
        if history is None or history.busy:
            return method(self, *args, **kwargs)
        if kind == "reset":
            seed = kwargs.get("seed", args[0] if args else None)
            options = copy.deepcopy(kwargs.get("options", args[1] if len(args) > 1 else None))
            # gym.Env makes its Generator on first use; make it now, as reset would, so that
            # its state is part of the record.
            getattr(self, "np_random", None)
            states = _generator_states(self)
        # The policy's own action behind a filter (ApprovedActions): part of what the step
        # observes and rewards, so the replay proposes it again.
        proposal = self.__dict__.get("_proposed_action")
        history.busy = True
        try:
            result = method(self, *args, **kwargs)
        finally:
            history.busy = False
        if kind == "reset":
            history.reset = (seed, options, states)
            history.actions = _ActionLog()
            history.proposals = _ActionLog()
        else:
            action = args[0] if args else next(iter(kwargs.values()))
            history.actions.append(action)
            history.proposals.append(action if proposal is None else proposal)
        return result

    # a function takes any attribute; functools.wraps' typed result does not declare this one
    recorded.__wrapped_for_replay__ = True  # type: ignore[attr-defined]
    return recorded


def _equal(a: Any, b: Any) -> bool:
    """Same type, shape and values (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype != b.dtype or a.shape != b.shape:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    return type(a) is type(b) and (a == b or (a != a and b != b))


class ReplayPickling:
    """Pickling (and ``copy.deepcopy``) for envs that own a PyBullet client.

    A client cannot be pickled, and its physics state cannot be read back exactly through
    PyBullet's API (motor and solver state are not part of it). So a pickle holds how the env
    came to be where it is, which is exact and small:

    * the constructor arguments (captured in ``__new__``, so no subclass has to pass them on);
    * the last ``reset`` call (seed, options and the state of the env's numpy Generators just
      before it) and every action stepped since (8 bytes per number for the single-agent
      envs), recorded by ``reset`` / ``step`` of every subclass;
    * the current state of the Generators, the gymnasium Spaces held by the env (their
      sampling RNG), and the attributes in :attr:`_carried_attributes` (``spec``, set by
      ``gym.make``).

    Unpickling builds the env with the same arguments (a new client, which the copy's
    ``close()`` releases), restores the Generators, repeats the reset and the actions, and
    then checks the result: the constraint values, every number and array the env holds
    directly and the Generator states must equal those at pickling time, or a RuntimeWarning
    says that the env was changed outside reset / step. Because PyBullet is
    deterministic, the copy then continues exactly as the original would. The cost of an
    unpickle is one construction plus the steps since the last reset. A closed env unpickles
    as a closed env.
    """

    #: instance attributes copied as they are (besides Generators and Spaces)
    _carried_attributes: ClassVar[tuple[str, ...]] = ("spec", "_np_random_seed")

    if TYPE_CHECKING:  # given by the env class this is mixed into

        def constraint_values(self) -> np.ndarray: ...

        def close(self) -> None: ...

        def reset(
            self, *, seed: int | None = None, options: dict[str, Any] | None = None
        ) -> Any: ...

        def step(self, action: Any) -> Any: ...

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        self = super().__new__(cls)
        self.__dict__["_construction"] = (args, kwargs)
        self.__dict__["_history"] = _History()
        return self

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for kind in ("reset", "step"):
            method = cls.__dict__.get(kind)
            if callable(method) and not getattr(method, "__wrapped_for_replay__", False):
                setattr(cls, kind, _recorded(method, kind))

    def _is_closed(self) -> bool:
        sim = self.__dict__.get("sim")
        return sim is None or bool(getattr(sim, "closed", False))

    def _fingerprint(self) -> dict[str, Any]:
        """What a replay must reproduce: the constraint values and every number or array held
        directly by the env (positions, velocities, time, step counters, ...)."""
        out: dict[str, Any] = {
            k: np.array(v) if isinstance(v, np.ndarray) else v
            for k, v in vars(self).items()
            if isinstance(v, np.ndarray | np.generic | float | int) and k != "_np_random_seed"
        }
        out["constraint_values()"] = np.asarray(self.constraint_values(), dtype=float).copy()
        return out

    def __getstate__(self) -> dict[str, Any]:
        history = self.__dict__["_history"]
        if history.busy:
            raise RuntimeError(f"{type(self).__name__} cannot be pickled inside reset() or step()")
        closed = self._is_closed()
        if not closed:
            # Make gym.Env's Generator now (as the first unseeded reset would), so that the
            # copy draws the same numbers.
            getattr(self, "np_random", None)
        values = vars(self)
        return {
            "construction": self.__dict__["_construction"],
            "closed": closed,
            "history": history,
            "generators": _generator_states(self),
            "spaces": {k: v for k, v in values.items() if isinstance(v, gym.spaces.Space)},
            "carried": {k: values[k] for k in self._carried_attributes if k in values},
            "fingerprint": (None if closed or history.reset is None else self._fingerprint()),
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        args, kwargs = state["construction"]
        self.__dict__["_construction"] = (args, kwargs)
        self.__dict__["_history"] = _History()
        type(self).__init__(self, *args, **kwargs)
        self.__dict__.update(state["carried"])
        if state["closed"]:
            self.close()
            return
        history = state["history"]
        if history.reset is not None:
            seed, options, before = history.reset
            _set_generator_states(self, before)
            self.reset(seed=seed, options=copy.deepcopy(options))
            for action, proposal in zip(history.actions, history.proposals, strict=True):
                self.__dict__["_proposed_action"] = proposal
                self.step(action)
        replayed = _generator_states(self)
        _set_generator_states(self, state["generators"])
        self.__dict__.update(state["spaces"])
        expected = state["fingerprint"]
        if expected is None:
            return
        found = self._fingerprint()
        same = replayed == state["generators"] and all(
            _equal(found[k], v) for k, v in expected.items() if k in found
        )
        if not same:
            warnings.warn(
                f"{type(self).__name__}: replaying the last reset and the "
                f"{len(history.actions)} actions since did not reproduce the pickled state "
                "(was the env changed outside reset() and step()?); the copy has the pickled "
                "configuration and RNG state but not the same physical state",
                RuntimeWarning,
                stacklevel=2,
            )


class ApprovedActions:
    """The hook through which a safety filter tells its env which action it made safe.

    Just before stepping, ``SafetyFilter`` / ``SharedSafetyFilter`` call
    :meth:`approve_action`; from the first approval on, the env's ``step`` admits only that
    action, once (:class:`~safe_envs.wrappers.stack.ActionGuard`): another action (a wrapper
    between filter and env changed it) or a second step (a wrapper repeats actions, or the
    env is stepped around the filter) raises :class:`~safe_envs.wrappers.stack.
    UnapprovedActionError` before anything is simulated. An env no filter approved for
    steps as before. The guard is not pickled: a copy is an env without a filter until its
    own filter approves.
    """

    def approve_action(self, action: Any, stack: Any, proposed: Any = None) -> None:
        """``action`` is the one the next ``step`` must apply; ``stack`` (a
        :class:`~safe_envs.wrappers.stack.FilterStack`) names the filter and the wrappers
        between it and the env, for the error. ``proposed``: the policy's own (nominal)
        action that the filter corrected into ``action``, in action units; the env charges
        its action penalty on it and observes the correction (:meth:`_take_proposal`)."""
        guard = self.__dict__.get("_action_guard")
        if guard is None:
            from ..wrappers.stack import ActionGuard  # the wrappers import this module

            guard = self.__dict__["_action_guard"] = ActionGuard()
        guard.approve(action, stack)
        self.__dict__["_proposed_action"] = proposed

    def _take_proposal(self, applied: Any) -> Any:
        """The policy's own action of the coming step: what its filter was proposed, or the
        applied action itself when no filter stands in between (then nothing was corrected).
        Taken once: the next step needs a new approval."""
        proposed = self.__dict__.pop("_proposed_action", None)
        return applied if proposed is None else proposed

    def _admit_action(self, action: Any) -> None:
        """The env's ``step`` calls this before it simulates anything (see the class)."""
        guard = self.__dict__.get("_action_guard")
        if guard is not None:
            guard.admit(action)


def _copied_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of an info dict whose arrays the caller cannot change."""
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in info.items()}


class SafeEnv(ApprovedActions, ReplayPickling, gym.Env[np.ndarray, np.ndarray]):
    """Base of the single-agent envs; subclasses implement the hooks at the bottom.

    Subclasses set in ``__init__``: :attr:`action_space`, :attr:`observation_space`,
    :attr:`input_scale`, :attr:`control_period`, :attr:`constraint_groups`, :attr:`sim`.

    Every ``info`` (of ``reset`` and of each step: the same keys) has ``cost`` (the
    constraints violated at the state reached, an int: Safety-Gymnasium's convention),
    ``cost_<group>`` per constraint group, ``episode_cost`` (the sum of ``cost`` over the
    steps since ``reset``, 0 at reset; on the last step the episode's cost, which
    ``Monitor(env, info_keywords=("episode_cost",))`` logs), ``constraint_margin`` (max h),
    ``physics_diverged``, ``applied_input`` (the physical input u held over the step; zeros
    at reset, where none has been applied) and the env's own keys (:meth:`_extra_info`).

    Behind a safety filter the env knows the policy's own action of each step (the filter's
    input, :meth:`ApprovedActions.approve_action`): :attr:`policy_action` is it (the applied
    action when no filter stands in between) and :attr:`last_correction` the applied action
    minus it (zeros at reset and without a filter), both in action units. Rewards charge
    their action penalties on :attr:`policy_action`, never on the filter's correction, and
    observations may show :attr:`last_correction` and :meth:`time_left`.
    """

    # an instance variable of gymnasium.Env (so no ClassVar here)
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"]}  # noqa: RUF012

    #: h above this counts as a violation in ``info["cost"]``: a number, or one per constraint
    #: group. The default is round-off; envs whose guarantee holds up to a stated numerical
    #: error (nonlinear constraints over a sampling interval, PyBullet's integrator) say so.
    violation_tolerance: float | dict[str, float] = 1e-9
    #: the largest nominal action component |a_i| a safety filter takes by default (its
    #: ``max_action``): ten times the policy's range, within which the filters were measured
    #: to keep the constraints under saturated hostile policies
    max_nominal_action: ClassVar[float] = 10.0
    #: the physical input u per unit of action: u = input_offset + input_scale * action.
    input_scale: np.ndarray
    control_period: float
    constraint_groups: tuple[str, ...]
    sim: Simulation
    action_space: spaces.Box
    observation_space: spaces.Box

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self._last_observation: np.ndarray | None = None
        self._last_info: dict[str, Any] = {}
        self._diverged = False
        self._episode_cost = 0
        self._elapsed_steps = 0
        self.policy_action: np.ndarray | None = None
        self.last_correction: np.ndarray | None = None

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        """h of every guaranteed constraint at the current state (``<= 0`` admissible)."""
        raise NotImplementedError

    def safety_rows(
        self, uncertain: Mapping[str, Bounded | Scenarios] | None = None
    ) -> ConstraintRows:
        """The constraints linearized at the current state, in the physical input u.

        For an env with :attr:`uncertainty`, the rows are those of the constraint geometry
        the filter is told (the nominal / measured positions), and ``uncertain`` maps groups
        to :class:`~safe_envs.control.satisfaction.Bounded` or ``Scenarios`` row specs
        (see :meth:`~safe_envs.control.ConstraintSet.linearize`).
        """
        raise NotImplementedError

    @property
    def uncertainty(self) -> dict[str, UncertaintyModel]:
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

    def action_to_input(self, action: ArrayLike) -> np.ndarray:
        """Physical input u for a normalized action (checked: type, shape, NaN/inf).

        A finite action may still give a u that is not finite (1e308 times the input
        scale): u is returned as it is (no overflow warning), and :meth:`step` ends the
        episode with ``physics_diverged`` instead of simulating it.
        """
        action = self.check_action(action)
        with np.errstate(over="ignore", invalid="ignore"):
            return self.input_offset() + self.input_scale * action

    def input_to_action(self, u: np.ndarray) -> np.ndarray:
        """The action that makes :meth:`step` apply the physical input ``u``."""
        return (np.asarray(u, dtype=float) - self.input_offset()) / self.input_scale

    def check_action(self, action: ArrayLike) -> np.ndarray:
        """The action as a float array of the action space's shape; TypeError for anything
        but real numbers (a dict, strings, complex numbers), ValueError for a wrong shape,
        NaN or inf, each naming the env."""
        arr = real_array(action, f"{type(self).__name__}: the action")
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
    #: the keys ``reset(options=...)`` takes (others: ValueError naming them)
    reset_options: ClassVar[tuple[str, ...]] = ()

    @property
    def diverged(self) -> bool:
        """Whether the last step ended the episode with ``physics_diverged`` (the next
        ``step`` raises until ``reset``)."""
        return self._diverged

    def check_open(self) -> None:
        """RuntimeError naming the env once ``close()`` released its PyBullet client."""
        if self._is_closed():
            raise RuntimeError(
                f"{type(self).__name__}: the env is closed (close() released its PyBullet "
                "client); make a new env"
            )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> ResetResult:
        self.check_open()
        options = check_reset_options(type(self).__name__, options, self.reset_options)
        super().reset(seed=seed)
        self._diverged = False
        self._elapsed_steps = 0
        self.__dict__.pop("_proposed_action", None)
        self.policy_action = np.zeros(self.action_space.shape)
        self.last_correction = np.zeros(self.action_space.shape)
        self._reset_scene(options)
        observation = self._observation()
        self._last_observation = observation
        self._last_h = self.constraint_values()
        info = self._info(self._last_h)
        # No step yet: nothing counted, nothing applied (the keys of every step's info).
        self._episode_cost = type(info["cost"])(0)
        info["episode_cost"] = self._episode_cost
        self._last_info = _copied_info(info)
        info["applied_input"] = np.zeros(self.input_scale.shape[0])
        return observation, info

    def step(self, action: ArrayLike) -> StepResult:
        self.check_open()
        if self._last_observation is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        if self._diverged:
            raise RuntimeError(
                f"{type(self).__name__}: the physics diverged in the last step; call reset()"
            )
        self._admit_action(action)  # behind a filter: the action it approved, once
        applied = self.check_action(action)
        proposed = self._take_proposal(applied)
        self.policy_action = applied if proposed is applied else self.check_action(proposed)
        self.last_correction = applied - self.policy_action
        self._elapsed_steps += 1
        u = self.action_to_input(applied)
        if not np.isfinite(u).all():
            # An input that overflowed (a huge finite action) is never simulated: nothing
            # non-finite goes into PyBullet, and the state stays the last one.
            return self._diverged_step(u)
        # Overflow is checked below: a state too large for the float32 observation, or h or
        # the reward no longer finite, ends the episode as a NaN state does.
        with np.errstate(over="ignore", invalid="ignore"):
            self._simulate(u)
            if not self._state_is_finite():
                return self._diverged_step(u)
            observation = self._observation()
            h = self.constraint_values()
            info = self._info(h)
            reward = float(self._reward(u))
        if not (np.isfinite(observation).all() and np.isfinite(h).all() and np.isfinite(reward)):
            return self._diverged_step(u)
        if self.render_mode == "human":
            self._sync_scene()
        self._last_observation = observation
        self._last_h = h
        self._count_episode_cost(info)
        self._last_info = _copied_info(info)
        info["applied_input"] = u
        return observation, reward, bool(self._task_terminated()), False, info

    def episode_steps(self) -> int:
        """The episode's length in steps that :meth:`time_left` counts down: the horizon
        this class is registered with (``gymnasium.make``'s ``TimeLimit``). An env cannot
        see the ``TimeLimit`` around it, so ``gymnasium.make(id, max_episode_steps=N)``
        shortens the episodes without changing what the observation says is left."""
        from .._registration import registered_horizon  # the package imports this module

        return registered_horizon(type(self))

    def time_left(self) -> float:
        """The fraction of the episode still to run: 1 at reset, 0 at the last step."""
        return max(0.0, 1.0 - self._elapsed_steps / self.episode_steps())

    def _diverged_step(self, u: np.ndarray) -> StepResult:
        """End the episode: the last finite observation and its info again (the info keys
        stay those of every other step), ``physics_diverged`` set, zero reward; the next
        step asks for ``reset()``. Never a NaN or inf observation."""
        self._diverged = True
        info = _copied_info(self._last_info)
        info["physics_diverged"] = True
        self._count_episode_cost(info)  # the repeated cost is this step's, and counts
        info["applied_input"] = u
        last = cast(np.ndarray, self._last_observation)  # (step checked it)
        return last.copy(), 0.0, True, False, info

    def render(self) -> np.ndarray | None:
        self.check_open()
        if self.render_mode == "rgb_array":
            return self._render_frame()
        return None

    def close(self) -> None:
        """Release the PyBullet client (idempotent); ``reset`` / ``step`` / ``render``
        afterwards raise a RuntimeError naming the env."""
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    def _count_episode_cost(self, info: dict[str, Any]) -> None:
        """Add this step's ``info["cost"]`` to the episode's and put the running sum into
        ``info["episode_cost"]``: on the episode's last step it is the episode's cost, the
        value SB3's ``Monitor(info_keywords=("episode_cost",))`` logs (it reads the keywords
        from the final step's info only)."""
        self._episode_cost = self._episode_cost + info["cost"]
        info["episode_cost"] = self._episode_cost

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
    def _reset_scene(self, options: dict[str, Any]) -> None:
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
