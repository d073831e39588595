"""The episodes of the multi-agent evaluations of thesis ch. 5 (sec. 5.3.1, 5.3.2) and of the
extra scenarios, on ``swarm_v0`` under :class:`~safe_envs.wrappers.SharedSafetyFilter`.

Sections (:data:`SECTIONS`), each a set of closed-loop episodes (:class:`Run`):

``swap``
    Sec. 5.3.1, Table 5.1 (T_A = 1 ms, gamma = -20 m/s^2, PD law to the goals): priorities
    (1, 2) and (2, 1) in separate communities (Fig. 5.7b/c: the lower-priority agent evades
    alone) and (2, 1) in one community (the effort shared by the weights (5.6), w = 1/3 and
    2/3). Measured: each agent's largest lateral deviation from its straight line, and on
    the steps where the pair's row is the only condition, the split of the correction along
    the constraint gradient alpha_j^T (u_safe,j - u_nominal,j) and of the condition itself
    alpha_j^T u_safe,j (what (5.4) divides by the weights).
``trap``
    Fig. 5.8a / 5.9, Table 5.2 (T_A = 1 ms, gamma = -20 m/s^2, the constant pushes, the
    layout's fixed priorities of Fig. 5.3) with and without trap handling (Algorithm 2).
``corners``
    Fig. 5.8b / 5.10, Table 5.2 (gamma = -10 sqrt(18) m/s^2; T_A = 1 ms, or Table 5.2's
    0.1 ms with :meth:`Budget.full`), 15 s: violations and whether all agents came to rest.
``circle``
    Antipodal swap of n = 8 and 16 agents, exactly symmetric and with uniform start noise
    of 0.01 m (several seeds), T_A = 1 ms, distributed and centralized sharing.
``corridor``
    Head-on swap of two agents through a corridor too narrow to pass in, T_A = 10 ms:
    centralized, independent, and distributed with priorities (2, 1).
``random``
    Seeded random layouts of n = 12 and 20 agents, T_A = 10 ms (the env's default),
    distributed / centralized / independent: every metric of
    :func:`~safe_envs.multiagent.evaluation.summarize`, the mean distance to the goals after
    2 s, and the gaps of independent and centralized sharing to distributed sharing.

:func:`run_one` is the runner function a sweep maps over runs (processes in :func:`run_all`);
:mod:`.multiagent_tables` turns their results into tables, :mod:`.multiagent_figures` into
the figure, and :mod:`.multiagent` is the command.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..multiagent import swarm_v0
from ..multiagent.evaluation import EpisodeMetrics, run_episode
from ..wrappers import SharedSafetyFilter

SECTIONS = ("swap", "trap", "corners", "circle", "corridor", "random")
#: T_A of Tables 5.1 and 5.2 (Fig. 5.8a) [s]
THESIS_PERIOD = 1e-3
#: swarm_v0's default control period, used for the extra scenarios [s]
ENV_PERIOD = 1e-2
#: gamma of Table 5.1 and of Table 5.2's Fig. 5.8a [m/s^2]
GAMMA = -20.0
#: gamma of Table 5.2's Fig. 5.8b [m/s^2]
GAMMA_CORNERS = -10.0 * float(np.sqrt(18.0))
#: the fixed time at which the random layouts' mean distance to the goals is compared [s]
PROGRESS_TIME = 2.0
#: corridor walls span |x| <= 1 m (swarm_v0's "corridor" layout)
CORRIDOR_HALF_LENGTH = 1.0
#: stored trajectories keep at most about this many samples
PATH_SAMPLES = 2000
#: scenarios whose nominal control is Table 5.2's constant pushes (no goals to reach)
PUSH_SCENARIOS = ("trap", "corners")
_AGENTS = {"swap": 2, "trap": 4, "corners": 6, "corridor": 2}


@dataclass(frozen=True)
class Run:
    """One closed-loop episode: the env, the filter and what to record.

    Attributes:
        section: the section of :data:`SECTIONS` the run belongs to.
        label: the run's row in its section's table.
        scenario: swarm_v0's scenario.
        sharing: ``"distributed"``, ``"centralized"`` or ``"independent"``.
        n: agents (``"circle"``, ``"random"``).
        seed: reset seed (start noise, random layout).
        start_noise: uniform start noise [m].
        control_period: T_A [s].
        duration: episode length until truncation [s].
        gamma: the invariance control parameter [m/s^2].
        priorities: task priorities c_j (None: the layout's).
        communities: ``SharedSafetyFilter``'s ``communities`` (None: one per priority).
        trap_handling: Algorithm 2 on or off.
        keep_path: store the (subsampled) trajectory and trap flags (figures).
        measure_split: measure the split of the pair row's correction (needs unculled rows).
        progress_time: record the mean distance to the goals after this time [s].
    """

    section: str
    label: str
    scenario: str
    sharing: str = "distributed"
    n: int | None = None
    seed: int = 0
    start_noise: float = 0.0
    control_period: float = THESIS_PERIOD
    duration: float = 10.0
    gamma: float = GAMMA
    priorities: tuple[float, ...] | None = None
    communities: str | None = None
    trap_handling: bool = True
    keep_path: bool = False
    measure_split: bool = False
    progress_time: float | None = None

    @property
    def steps(self) -> int:
        return max(1, round(self.duration / self.control_period))

    @property
    def cost(self) -> float:
        """A rough measure of the run's wall time (agent-steps), to schedule long runs first."""
        n = self.n if self.n is not None else _AGENTS.get(self.scenario, 2)
        return float(self.steps * (n + 4))


@dataclass
class RunResult:
    """What :func:`run_one` measured (everything picklable, numpy arrays small).

    Attributes:
        run: the run.
        metrics: :func:`~safe_envs.multiagent.evaluation.run_episode`'s metrics.
        starts, goals, final_position: ``(n, 2)`` [m].
        final_speed: the largest agent speed at the end [m/s].
        trapped_agents: agents trapped (Def. 5.6, with their given communities) at some step.
        lateral_deviation: ``(n,)`` largest distance from the straight start-goal line [m].
        distance_at_progress_time: mean distance to the goals at ``run.progress_time`` [m].
        split: the correction split of the pair row (``run.measure_split``), else None.
        path: ``(k, n, 2)`` subsampled positions (``run.keep_path``), else None.
        trapped_path: ``(k, n)`` trap flags at the same samples, else None.
        arena, radius: the layout's half-width and agent radius [m].
        obstacles: ``(k, 2, 2)`` the layout's rectangles.
        wall_time: seconds the episode took.
    """

    run: Run
    metrics: EpisodeMetrics
    starts: np.ndarray
    goals: np.ndarray
    final_position: np.ndarray
    final_speed: float
    trapped_agents: tuple[int, ...]
    lateral_deviation: np.ndarray
    distance_at_progress_time: float | None
    split: dict | None
    path: np.ndarray | None
    trapped_path: np.ndarray | None
    arena: float
    radius: float
    obstacles: np.ndarray
    wall_time: float


@dataclass(frozen=True)
class Budget:
    """How much of each section to run (the defaults: the script's default mode).

    ``sections`` selects sections; the durations are episode lengths [s].
    """

    sections: tuple[str, ...] = SECTIONS
    swap_duration: float = 6.0
    trap_duration: float = 3.0
    corners_period: float = THESIS_PERIOD
    corners_duration: float = 15.0
    circle_sizes: tuple[int, ...] = (8, 16)
    circle_seeds: int = 5
    circle_noise: float = 0.01
    circle_duration: float = 20.0
    corridor_duration: float = 15.0
    random_sizes: tuple[int, ...] = (12, 20)
    random_seeds: int = 5
    random_duration: float = 20.0

    @classmethod
    def quick(cls) -> Budget:
        """A smoke run of every section: short episodes, one seed, the smaller swarms."""
        return cls(
            trap_duration=1.5,
            corners_duration=1.0,
            circle_sizes=(8,),
            circle_seeds=1,
            circle_duration=2.0,
            corridor_duration=6.0,
            random_sizes=(12,),
            random_seeds=1,
            random_duration=6.0,
        )

    @classmethod
    def full(cls) -> Budget:
        """Table 5.2's T_A = 0.1 ms for the corners, 20 seeds for circle and random layouts."""
        return cls(corners_period=1e-4, circle_seeds=20, random_seeds=20)


def build_runs(budget: Budget) -> list[Run]:
    """The runs of the selected sections, in table order."""
    unknown = set(budget.sections) - set(SECTIONS)
    if unknown:
        raise ValueError(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")
    runs: list[Run] = []
    if "swap" in budget.sections:
        for label, priorities, communities in (
            ("c = (1, 2), separate communities", (1.0, 2.0), None),
            ("c = (2, 1), separate communities", (2.0, 1.0), None),
            ("c = (2, 1), one community", (2.0, 1.0), "shared"),
        ):
            runs.append(
                Run(
                    "swap",
                    label,
                    "swap",
                    duration=budget.swap_duration,
                    priorities=priorities,
                    communities=communities,
                    keep_path=communities is None,
                    measure_split=True,
                )
            )
    if "trap" in budget.sections:
        for handling in (False, True):
            label = "with trap handling" if handling else "without trap handling"
            runs.append(
                Run(
                    "trap",
                    label,
                    "trap",
                    duration=budget.trap_duration,
                    trap_handling=handling,
                    keep_path=True,
                )
            )
    if "corners" in budget.sections:
        runs.append(
            Run(
                "corners",
                f"T_A = {budget.corners_period * 1e3:g} ms",
                "corners",
                control_period=budget.corners_period,
                duration=budget.corners_duration,
                gamma=GAMMA_CORNERS,
                keep_path=True,
            )
        )
    if "circle" in budget.sections:
        for n in budget.circle_sizes:
            for noise in (0.0, budget.circle_noise):
                seeds = range(budget.circle_seeds) if noise > 0 else range(1)
                for sharing in ("distributed", "centralized"):
                    start = f"noise {noise * 100:g} cm" if noise > 0 else "symmetric"
                    for seed in seeds:
                        runs.append(
                            Run(
                                "circle",
                                f"n = {n}, {start}, {sharing}",
                                "circle",
                                sharing=sharing,
                                n=n,
                                seed=seed,
                                start_noise=noise,
                                duration=budget.circle_duration,
                            )
                        )
    if "corridor" in budget.sections:
        corridor: tuple[tuple[str, tuple[float, float] | None], ...] = (
            ("centralized", None),
            ("independent", None),
            ("distributed", (2.0, 1.0)),
        )
        for sharing, fixed in corridor:
            label = sharing + (", c = (2, 1)" if fixed else "")
            runs.append(
                Run(
                    "corridor",
                    label,
                    "corridor",
                    sharing=sharing,
                    control_period=ENV_PERIOD,
                    duration=budget.corridor_duration,
                    priorities=fixed,
                )
            )
    if "random" in budget.sections:
        for n in budget.random_sizes:
            for sharing in ("distributed", "centralized", "independent"):
                for seed in range(budget.random_seeds):
                    runs.append(
                        Run(
                            "random",
                            f"n = {n}, {sharing}",
                            "random",
                            sharing=sharing,
                            n=n,
                            seed=seed,
                            control_period=ENV_PERIOD,
                            duration=budget.random_duration,
                            progress_time=PROGRESS_TIME,
                        )
                    )
    return runs


# ---------------------------------------------------------------------- one episode
@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1 for a moment: PyBullet prints ``argv[0]=`` from C each time
    a client connects, which would interleave the tables."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 to guard
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        with contextlib.suppress(Exception):  # flush C's buffer while it still goes nowhere
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class _Recorder:
    """The env's nominal control as a policy, recording the closed loop as it goes.

    run_episode calls the policy before every step, so each call first looks back at the
    step just taken (the filter's report, the applied input from the change of velocity,
    exact for the double integrator) and then records the state the next step starts from.
    """

    def __init__(self, env: SharedSafetyFilter, run: Run):
        self.env, self.run = env, run
        self.base = env.unwrapped
        n = self.base.n
        self.done = 0  # steps taken so far
        self.stride = max(1, run.steps // PATH_SAMPLES)
        self.trapped = np.zeros(n, dtype=bool)
        self.lateral = np.zeros(n)
        self.path: list[np.ndarray] = []
        self.trapped_path: list[np.ndarray] = []
        self.distance_at: float | None = None
        self.progress_step = (
            None if run.progress_time is None else round(run.progress_time / run.control_period)
        )
        self.correction_sum = np.zeros(2)
        self.allocation_sum = np.zeros(2)
        self.shares: list[float] = []
        self.split_agents: np.ndarray | None = None
        self.starts: np.ndarray | None = None
        self._velocity = self._u_nominal = self._rows = None

    def __call__(self, _observations: dict) -> dict:
        base = self.base
        if self.done == 0:
            self.starts = base.position.copy()
            self._sample(np.zeros(base.n, dtype=bool))
        else:
            self._look_back()
        if self.progress_step is not None and self.done == self.progress_step:
            self.distance_at = self._mean_distance()
        self._velocity = base.velocity.copy()
        self._u_nominal = base.nominal_inputs()
        self._rows = base.safety_rows() if self.run.measure_split else None
        self.done += 1
        return base.input_to_action(self._u_nominal)

    def finish(self) -> None:
        """Look back at the last step (no policy call follows it)."""
        if self.done:
            self._look_back(last=True)
        if self.progress_step is not None and self.distance_at is None:
            self.distance_at = self._mean_distance()  # all arrived before progress_time

    def _mean_distance(self) -> float:
        base = self.base
        return float(np.linalg.norm(base.goals - base.position, axis=1).mean())

    def _sample(self, trapped: np.ndarray) -> None:
        if self.run.keep_path:
            self.path.append(self.base.position.copy())
            self.trapped_path.append(trapped.copy())

    def _look_back(self, last: bool = False) -> None:
        base, report = self.base, self.env.last_report
        assert report is not None and self.starts is not None  # after the first step
        trapped = np.asarray(report.trapped_before, dtype=bool)
        self.trapped |= trapped
        self.lateral = np.maximum(self.lateral, _lateral(base.position, self.starts, base.goals))
        if last or self.done % self.stride == 0:
            self._sample(trapped)
        if self._rows is None:
            return
        active = np.flatnonzero(report.active)
        if active.shape[0] != 1 or self._rows.groups[active[0]] != "agents":
            return
        i = active[0]
        applied = (base.velocity - self._velocity) / base.control_period
        agents, blocks = self._rows.agents[i], self._rows.a[i]
        correction = np.array(
            [blocks[k] @ (applied[j] - self._u_nominal[j]) for k, j in enumerate(agents)]
        )
        allocation = np.array([blocks[k] @ applied[j] for k, j in enumerate(agents)])
        self.split_agents = agents.copy()
        self.correction_sum += correction
        self.allocation_sum += allocation
        total = correction.sum()
        if abs(total) > 1e-9:
            self.shares.append(float(correction[0] / total))

    def split(self) -> dict | None:
        if not self.run.measure_split:
            return None
        steps = len(self.shares)
        if self.split_agents is None:
            return {"steps": 0}
        order = np.argsort(self.split_agents)  # report agent 1, agent 2 in thesis numbering
        correction = self.correction_sum[order]
        allocation = self.allocation_sum[order]
        shares = np.array(self.shares)
        first = shares if self.split_agents[0] < self.split_agents[1] else 1.0 - shares
        return {
            "steps": steps,
            "correction": (correction / correction.sum()).tolist(),
            "correction_median_share_agent_1": float(np.median(first)) if steps else None,
            "allocation": (allocation / allocation.sum()).tolist(),
        }


def _lateral(p: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(n,)`` distance of each agent from the straight line from its start to its goal
    (from its start where the two coincide)."""
    line = goals - starts
    length = np.linalg.norm(line, axis=1)
    rel = p - starts
    cross = np.abs(line[:, 0] * rel[:, 1] - line[:, 1] * rel[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(length > 1e-12, cross / length, np.linalg.norm(rel, axis=1))


def run_one(run: Run) -> RunResult:
    """Run one episode of ``run`` and measure it (the sweep's runner function)."""
    start = time.perf_counter()
    with _quiet_stdout():
        base = swarm_v0.parallel_env(
            scenario=run.scenario,
            n=run.n,
            priorities=run.priorities,
            start_noise=run.start_noise,
            control_period=run.control_period,
            max_cycles=run.steps,
        )
    env = SharedSafetyFilter(
        base,
        sharing=run.sharing,
        communities=run.communities,
        trap_handling=run.trap_handling,
        cull=not run.measure_split,  # the split is read off the unculled rows
        record_time=True,
        gamma=run.gamma,
    )
    try:
        recorder = _Recorder(env, run)
        metrics = run_episode(env, recorder, seed=run.seed)
        recorder.finish()
        assert recorder.starts is not None  # the episode has run
        velocity = np.linalg.norm(base.velocity, axis=1)
        return RunResult(
            run=run,
            metrics=metrics,
            starts=recorder.starts,
            goals=base.goals.copy(),
            final_position=base.position.copy(),
            final_speed=float(velocity.max()),
            trapped_agents=tuple(int(j) for j in np.flatnonzero(recorder.trapped)),
            lateral_deviation=recorder.lateral,
            distance_at_progress_time=recorder.distance_at,
            split=recorder.split(),
            path=np.array(recorder.path) if run.keep_path else None,
            trapped_path=np.array(recorder.trapped_path) if run.keep_path else None,
            arena=float(base.layout.arena),
            radius=float(base.radius),
            obstacles=np.asarray(base.obstacles).copy(),
            wall_time=time.perf_counter() - start,
        )
    finally:
        env.close()


def run_all(runs: Sequence[Run], workers: int = 1) -> list[RunResult]:
    """Map :func:`run_one` over the runs (in ``workers`` processes), results in run order."""
    if workers <= 1 or len(runs) <= 1:
        return [run_one(run) for run in runs]
    order = sorted(range(len(runs)), key=lambda i: -runs[i].cost)  # longest first
    with ProcessPoolExecutor(max_workers=min(workers, len(runs))) as pool:
        done = list(pool.map(run_one, [runs[i] for i in order]))
    results: list[RunResult | None] = [None] * len(runs)
    for i, result in zip(order, done, strict=True):
        results[i] = result
    return results  # type: ignore[return-value]


# ---------------------------------------------------------------------- summaries
