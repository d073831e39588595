"""Trap detection and priority community re-assignment (thesis sec. 5.2.2, Algorithm 2).

An agent j is *trapped* (Def. 5.6) when its conditions (5.7), stacked as A_j u_j <= beta_j,
admit no input. By Farkas' lemma (Theorem 5.2) that is the case iff some z >= 0 has
A_j^T z = 0 and beta_j^T z < 0. The LP after Theorem 5.2 is unbounded below whenever the agent
is trapped (see the README's misprint list), so :func:`trap_certificate` adds the
normalization sum(z) <= 1 and, to give the tolerance a unit, divides every row by ||A_i||::

    min  beta_n^T z   s.t.  A_n^T z = 0,  sum(z) <= 1,  z >= 0.

z = 0 stays feasible, so the minimum is 0 for a free agent and negative for a trapped one, as
the thesis says. Its dual is ``max s  s.t.  A_n u + s <= beta_n,  s <= 0``: -minimum is the
smallest distance by which every half-space would have to be moved outwards for one input to
meet them all, in the units of u. The agent is trapped iff that distance exceeds
``tolerance``. DAQP solves the dual (m + 1 unknowns, k rows) with its proximal LP mode; its
primal point proves "free" and its multipliers are the certificate z, and both are checked
before they are believed (on a failed check, or any DAQP failure, HiGHS solves the LP above;
if HiGHS fails as well the agent counts as free and its projection reports the outcome).

Measured per call of :func:`trap_certificate` (median over random problems, the CPU machine of
this repo, Python 3.11, DAQP 0.11; ``python scripts/benchmark_traps.py`` measures again):
about 5 us when every beta_i >= 0 (u = 0 is admissible, no LP); with the LP about 21 us for a
free and 26 us for a trapped agent (k = 3..10 rows, m = 2 or 3; 19-27 us over those sizes).
scipy's HiGHS takes about 1 ms for the same LP.

Trap handling (Defs. 5.7, 5.8, Algorithm 2) works on integer priority community levels and on
the agent graph whose edges join the agents of a nearly active inter-agent constraint; the
filter supplies a ``detect(communities)`` callback that rebuilds the conditions (5.7) for a
candidate assignment and returns a :class:`TrapState`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linprog
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

#: a row with ||A_i|| at most this times the largest row norm counts as A_i = 0
ZERO_ROW_TOLERANCE = 1e-12
#: accepted residual ||A_n^T z||_inf of a certificate and violation of DAQP's primal point
#: (rows normalized, sum z <= 1, so both are in the units of u)
CHECK_TOLERANCE = 1e-9
#: multipliers z_i (normalized rows, sum z <= 1) at or below this are dropped from ``rows``
MULTIPLIER_FLOOR = 1e-12

_DAQP_INF = 1e30
# Proximal LP mode (zero Hessian). eps_prox = 1e-2 and a tight primal tolerance agreed with
# HiGHS and with vertex enumeration to about 1e-12 on thousands of random problems with
# k <= 10, m <= 3 (the default tolerances were off by up to 1e-6).
_DAQP_SETTINGS = {"eps_prox": 1e-2, "primal_tol": 1e-11, "dual_tol": 1e-12}
# Per-shape buffers of the dual LP, shared between calls and never written (DAQP refuses
# read-only arrays but leaves these unchanged): zero Hessian, cost -s, sense, lower bounds,
# bounds on (u, s).
_LP_CACHE: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}


@dataclass(frozen=True, eq=False)  # arrays: compare fields, not objects
class TrapCertificate:
    """Result of the Farkas test of one agent's conditions A u <= beta (Theorem 5.2).

    Attributes:
        trapped: the conditions admit no input (Def. 5.6), beyond ``tolerance``.
        z: ``(k,)`` Farkas multipliers for the rows as given: z >= 0, A^T z = 0 and
            beta^T z = ``value`` < 0 when trapped; all zeros when free.
        rows: indices of the rows with z_i > 0, the constraints that trap the agent.
        value: the LP minimum min beta_n^T z over sum(z) <= 1 (normalized rows), <= 0;
            -value is the distance by which the conditions miss a common input. 0.0 when
            a shortcut decided "free" without the LP. For a row with A_i = 0 and beta_i < 0
            that traps the agent alone, z = e_i and value = beta_i.
    """

    trapped: bool
    z: np.ndarray
    rows: np.ndarray
    value: float


@dataclass(frozen=True, eq=False)  # arrays: compare fields, not objects
class TrapState:
    """What ``detect(communities)`` reports to :func:`assign_communities`.

    Attributes:
        trapped: ``(n,)`` agents whose conditions (5.7) are infeasible (Def. 5.6).
        severity: ``(n,)`` number of environmental constraints among the rows of each trapped
            agent's certificate (the severity criterion of sec. 5.2.2, Fig. 5.5); ignored for
            free agents.
        certificates: whatever the filter wants to keep per agent (typically a list of
            :class:`TrapCertificate`); passed through untouched.
    """

    trapped: np.ndarray
    severity: np.ndarray
    certificates: dict | list = field(default_factory=list)


@dataclass(frozen=True, eq=False)  # arrays: compare fields, not objects
class CommunityAssignment:
    """Result of Algorithm 2 (:func:`assign_communities`).

    Attributes:
        communities: ``(n,)`` integer priority community levels after the last round.
        trapped: ``(n,)`` agents still trapped after the last round (all False on success).
        emergency: ``(n,)`` emergency community label of each agent, -1 for none (Def. 5.8).
        rounds: number of passes of the while loop (lines 3-19) that were run.
        reassigned: ``(n,)`` agents whose community differs from the input.
        certificates: the ``certificates`` of the last :class:`TrapState`.
    """

    communities: np.ndarray
    trapped: np.ndarray
    emergency: np.ndarray
    rounds: int
    reassigned: np.ndarray
    certificates: dict | list


# ---------------------------------------------------------------------------------------------
# Trap detection (Theorem 5.2)


def trap_certificate(A: np.ndarray, beta: np.ndarray, tolerance: float = 1e-9) -> TrapCertificate:
    """Farkas test of {u : A u <= beta} = {} for one agent's conditions (5.7), Theorem 5.2.

    Args:
        A: ``(k, m)`` stacked rows alpha_ij^T of the agent's conditions.
        beta: ``(k,)`` right-hand sides beta_ij.
        tolerance: trapped iff the normalized LP minimum (module docstring) is below
            ``-tolerance``: the conditions would have to be relaxed by more than this
            distance (units of u) to admit an input. A row with A_i = 0 alone traps the
            agent iff beta_i < -tolerance (absolute, it has no norm to divide by).

    Shortcuts without an LP: no rows, every beta_i >= 0 (u = 0 is admissible), or a single
    non-zero row (one half-space is never empty).
    """
    A = np.asarray(A, dtype=float)
    beta = np.asarray(beta, dtype=float)
    if A.ndim != 2 or beta.ndim != 1 or A.shape[0] != beta.shape[0]:
        raise ValueError(
            f"need A of shape (k, m) and beta of shape (k,), got {A.shape} and {beta.shape}"
        )
    k = beta.shape[0]
    if k == 0:
        return _free(0)
    if beta.min() >= 0.0:  # u = 0 meets every row
        if not math.isfinite(A.sum() + beta.sum()):
            raise ValueError("A and beta of the trap test must be finite")
        return _free(k)
    norms = np.sqrt(np.einsum("ij,ij->i", A, A))
    largest = norms.max()
    if not math.isfinite(largest + beta.sum()):  # NaN and inf propagate into both
        raise ValueError("A and beta of the trap test must be finite")
    tolerance = abs(float(tolerance))
    if norms.min() <= ZERO_ROW_TOLERANCE * largest:
        return _with_zero_rows(A, beta, norms, largest, tolerance)
    if k == 1:
        return _free(1)
    return _certificate(A, beta, norms, tolerance, None)


def detect_traps(
    conditions: Sequence[tuple[np.ndarray, np.ndarray]], tolerance: float = 1e-9
) -> list[TrapCertificate]:
    """:func:`trap_certificate` of every agent; ``conditions[j] = (A_j, beta_j)`` of (5.7)."""
    return [trap_certificate(A, beta, tolerance) for A, beta in conditions]


_NO_ROWS = np.zeros(0, dtype=np.int64)
_NO_ROWS.flags.writeable = False


def _free(k: int, value: float = 0.0) -> TrapCertificate:
    return TrapCertificate(False, np.zeros(k), _NO_ROWS, value)


def _with_zero_rows(
    A: np.ndarray, beta: np.ndarray, norms: np.ndarray, largest: float, tolerance: float
) -> TrapCertificate:
    """Rows with A_i = 0: one with beta_i < -tolerance traps alone; the others are dropped."""
    k = beta.shape[0]
    zero = norms <= ZERO_ROW_TOLERANCE * largest
    worst = np.flatnonzero(zero)[np.argmin(beta[zero])]
    if beta[worst] < -tolerance:
        z = np.zeros(k)
        z[worst] = 1.0
        return TrapCertificate(True, z, np.array([worst]), float(beta[worst]))
    keep = np.flatnonzero(~zero)
    if keep.shape[0] <= 1 or beta[keep].min() >= 0.0:
        return _free(k)
    return _certificate(A[keep], beta[keep], norms[keep], tolerance, keep, k)


def _certificate(
    A: np.ndarray,
    beta: np.ndarray,
    norms: np.ndarray,
    tolerance: float,
    keep: np.ndarray | None,
    k: int | None = None,
) -> TrapCertificate:
    """LP test of rows with non-zero A_i; ``keep`` maps them back into ``k`` rows."""
    rows, m = A.shape
    # The dual LP's rows [A_n, 1] (u, s) <= beta_n, normalized by ||A_i||.
    M = np.empty((rows, m + 1))
    np.divide(A, norms[:, None], out=M[:, :m])
    M[:, m] = 1.0
    bn = beta / norms
    solved = _farkas_daqp(M, bn, tolerance)
    if solved is None:
        solved = _farkas_highs(M[:, :m], bn)
    value, zn = solved
    k = rows if k is None else k
    if value >= -tolerance:
        return _free(k, value)
    zn = cast(np.ndarray, zn)  # (a trap always comes with its multipliers)
    zn[zn <= MULTIPLIER_FLOOR] = 0.0
    z = np.zeros(k)
    if keep is None:
        np.divide(zn, norms, out=z)
    else:
        z[keep] = zn / norms
    return TrapCertificate(True, z, np.flatnonzero(z), value)


def _farkas_daqp(
    M: np.ndarray, bn: np.ndarray, tolerance: float
) -> tuple[float, np.ndarray | None] | None:
    """(minimum, z) from DAQP on the dual LP, or None when the answer fails its check."""
    import daqp

    k, columns = M.shape
    m = columns - 1
    cached = _LP_CACHE.get((k, m))
    if cached is None:
        hessian = np.zeros((m + 1, m + 1))
        cost = np.zeros(m + 1)
        cost[m] = -1.0  # maximize s
        sense = np.zeros(m + 1 + k, dtype=np.int32)
        lower = np.full(m + 1 + k, -_DAQP_INF)
        bounds = np.full(m + 1, _DAQP_INF)
        bounds[m] = 0.0  # s <= 0: the dual of sum(z) <= 1
        cached = _LP_CACHE[(k, m)] = (hessian, cost, sense, lower, bounds)
    hessian, cost, sense, lower, bounds = cached
    upper = np.concatenate((bounds, bn))
    try:
        x, _, exitflag, info = daqp.solve(hessian, cost, M, upper, lower, sense, **_DAQP_SETTINGS)
    except Exception:  # any DAQP failure: HiGHS decides
        return None
    if exitflag != 1:
        return None
    s = x[m]
    if s >= -tolerance:
        # Free: the primal point meets every row, A_n u <= beta_n - s with s <= 0.
        if (M @ x - bn).max() <= CHECK_TOLERANCE:
            return min(float(s), 0.0), None
        return None
    zn = np.maximum(info["lam"][m + 1 :], 0.0)
    value = float(bn @ zn)
    # Trapped: z must be a certificate, A_n^T z = 0 and beta_n^T z < 0, with sum(z) <= 1.
    combination = zn @ M  # (A_n^T z, sum(z))
    if (
        value < -tolerance
        and np.abs(combination[:m]).max() <= CHECK_TOLERANCE
        and combination[m] <= 1.0 + CHECK_TOLERANCE
    ):
        return value, zn
    return None


def _farkas_highs(An: np.ndarray, bn: np.ndarray) -> tuple[float, np.ndarray | None]:
    """(minimum, z) from HiGHS on the LP of the module docstring.

    z = 0 is feasible and the set is bounded, so the LP has a minimum; HiGHS still gives up
    (status 15, "unknown") on objectives of about 1e20, which arise where a CBF row's input
    gain all but vanishes and the row is divided by its tiny norm. The minimizers do not
    change when the objective is divided by max |beta_n|, so that is the second try; should
    it fail too, the agent counts as free (no certificate): the projection that follows then
    reports its conditions' infeasibility and fallback, and the filter does not raise.
    """
    k, m = An.shape
    scale = float(np.abs(bn).max())
    for factor in (1.0, 1.0 / scale if scale > 0 else 1.0):
        result = linprog(
            bn * factor,
            A_ub=np.ones((1, k)),
            b_ub=[1.0],
            A_eq=An.T,
            b_eq=np.zeros(m),
            bounds=(0.0, None),
            method="highs",
        )
        if (
            result.status == 0
            and result.x is not None
            and result.fun is not None  # (a number whenever status is 0)
            and np.isfinite(result.fun)
        ):
            return min(float(result.fun) / factor, 0.0), np.asarray(result.x)
    return 0.0, None


# ---------------------------------------------------------------------------------------------
# Trap handling (Defs. 5.7, 5.8, Algorithm 2)


def nearly_active(phi: np.ndarray, threshold: float) -> np.ndarray:
    """Mask of the nearly active constraints, Def. 5.7: Phi_i >= Phi_th.

    Def. 5.7 calls Phi_th negative, while Table 5.2 lists +0.05 m and Table 5.3 -0.025 m; both
    mean a margin below 0, so the threshold is used as -|threshold|. Active rows (Phi_i >= 0)
    count as nearly active too: Def. 5.7's upper bound 0 describes constraints about to become
    active, and those already active join the agent graph all the more. NaN is not nearly
    active.
    """
    phi = np.asarray(phi, dtype=float)
    return phi >= -abs(float(threshold))


def _edges(n_agents: int, pairs: ArrayLike) -> np.ndarray:
    pairs = np.asarray(pairs)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
        raise ValueError(f"agent pairs must be an (e, 2) integer array, got {pairs!r}")
    pairs = pairs.astype(np.int64, copy=False)
    if pairs.min() < 0 or pairs.max() >= n_agents:
        raise ValueError(f"agent pairs must index 0..{n_agents - 1}, got {pairs.tolist()}")
    return pairs


def _agent_mask(value: ArrayLike, n_agents: int, name: str) -> np.ndarray:
    mask = np.asarray(value, dtype=bool)
    if mask.shape != (n_agents,):
        raise ValueError(f"{name} must be a ({n_agents},) mask, got shape {mask.shape}")
    return mask


def _graph(n_nodes: int, edges: np.ndarray) -> csr_matrix:
    ones = np.ones(edges.shape[0])
    return coo_matrix((ones, (edges[:, 0], edges[:, 1])), shape=(n_nodes, n_nodes)).tocsr()


def emergency_communities(n_agents: int, pairs: np.ndarray, trapped: np.ndarray) -> np.ndarray:
    """Label of each agent's emergency community (Def. 5.8), -1 for agents in none.

    ``pairs`` ``(e, 2)`` are the agents joined by a nearly active inter-agent constraint (the
    agent graph's edges, Def. 5.7; a constraint of more agents gives one pair per two of
    them). An emergency community is a connected component of that graph holding a trapped
    agent; a trapped agent without edges is one alone. Labels count from 0 in the order of
    each community's lowest agent index.
    """
    edges = _edges(n_agents, pairs)
    trapped = _agent_mask(trapped, n_agents, "trapped")
    _, component = connected_components(_graph(n_agents, edges), directed=False)
    hit = np.unique(component[trapped])
    labels = np.full(n_agents, -1, dtype=np.int64)
    if hit.size == 0:
        return labels
    in_emergency = np.isin(component, hit)
    # Order the components by their first member.
    first: dict[int, int] = {}
    for agent in np.flatnonzero(in_emergency):
        first.setdefault(component[agent], len(first))
    labels[in_emergency] = [first[c] for c in component[in_emergency]]
    return labels


def proximity(
    n_agents: int, pairs: np.ndarray, free: np.ndarray, members: np.ndarray
) -> np.ndarray:
    """Proximity criterion of sec. 5.2.2: hops from the nearest free agent, inside ``members``.

    Returns ``(n,)`` ints: 0 for free members, the fewest edges of ``pairs`` (both ends in
    ``members``) to a free member otherwise. Agents that cannot be reached, and non-members,
    get ``n_agents``, farther than any path.
    """
    edges = _edges(n_agents, pairs)
    free = _agent_mask(free, n_agents, "free")
    members = _agent_mask(members, n_agents, "members")
    result = np.full(n_agents, n_agents, dtype=np.int64)
    if not (free & members).any():
        return result
    # The search runs on the members only (relabelled 0..k-1), from a virtual node k joined
    # to every free member.
    index = np.flatnonzero(members)
    k = index.size
    local = np.full(n_agents, -1, dtype=np.int64)
    local[index] = np.arange(k)
    inside = local[edges[members[edges[:, 0]] & members[edges[:, 1]]]]
    sources = local[np.flatnonzero(free & members)]
    virtual = np.column_stack((np.full(sources.size, k), sources))
    graph = _graph(k + 1, np.vstack((inside.reshape(-1, 2), virtual)))
    hops = shortest_path(graph, directed=False, unweighted=True, indices=k)[:k]
    reached = np.isfinite(hops)
    result[index[reached]] = hops[reached].astype(np.int64) - 1
    return result


def assign_communities(
    communities: np.ndarray,
    pairs: np.ndarray,
    detect: Callable[[np.ndarray], TrapState],
    max_rounds: int | None = None,
) -> CommunityAssignment:
    """Priority community (PC) assignment, Algorithm 2.

    Args:
        communities: ``(n,)`` integer priority community levels (Def. 5.2), lower = lower
            priority (takes the evasive action).
        pairs: ``(e, 2)`` agents joined by nearly active inter-agent constraints (Def. 5.7).
        detect: ``detect(communities) -> TrapState`` rebuilds every agent's conditions (5.7)
            for a candidate assignment and tests them (:func:`detect_traps`).
        max_rounds: most passes of the while loop; default: the number of agents in
            emergency communities + 1 (the thesis's bound, sec. 5.2.2, plus the last check).

    Each round, for every emergency community E (handled independently: different ones share
    no nearly active constraint): P_m is the lowest community holding a trapped agent of E;
    members of E above m move to m (line 5); the trapped agents in P_m move to m + 1, m + 2,
    ... by rank of (severity, proximity), compared lexicographically (lines 6-18: equal pair
    -> equal community, higher severity -> higher, equal severity and farther from the free
    agents -> higher). Then the traps are detected again (line 19).

    One departure: an agent lifted in an earlier round (it was trapped) that line 5 moves
    back down to m is ranked again with the trapped agents, with the largest severity it had,
    instead of dropping to P_m. Read literally, line 5 undoes the earlier lift whenever the
    new trap lies in a lower community than the old one, and the two traps then alternate
    until ``max_rounds`` (Fig. 5.8b: the corner agent, lifted above its neighbours, drops
    back when a neighbour pressed by the middle agent is trapped in turn). When line 5 moves
    no earlier-lifted agent -- Example 5.1 -- this is the thesis's algorithm exactly.

    The new levels m + 1, ... may equal levels that agents outside E already hold. That is
    harmless: which agents are active for a constraint (Defs. 5.3, 5.4) depends only on the
    levels of the agents it affects, and an agent outside E shares no nearly active
    constraint with a member (else it would be in E's component). Agents below m keep their
    levels, and agents outside every emergency community keep theirs. If a round leaves an
    agent trapped outside every emergency community found so far (possible when the
    conditions hold constraints that are not nearly active), its component joins them.
    """
    communities = np.asarray(communities)
    if communities.ndim != 1 or not np.issubdtype(communities.dtype, np.integer):
        raise ValueError(f"communities must be a 1-D integer array, got {communities!r}")
    n = communities.shape[0]
    edges = _edges(n, pairs)
    start = communities.astype(np.int64)
    levels = start.copy()
    state = _checked_state(detect(levels.copy()), n)
    emergency = emergency_communities(n, edges, state.trapped)
    rounds = 0
    lifted = np.zeros(n, dtype=bool)  # trapped in an earlier round of this call
    severity = np.zeros(n, dtype=np.int64)  # the largest severity seen per agent
    while state.trapped.any():
        if (state.trapped & (emergency < 0)).any():
            emergency = _grow(n, edges, emergency, state.trapped)
        limit = max_rounds if max_rounds is not None else int((emergency >= 0).sum()) + 1
        if rounds >= limit:
            break
        severity = np.where(state.trapped, np.maximum(severity, state.severity), severity)
        for label in np.unique(emergency[state.trapped]):
            members = emergency == label
            trapped = state.trapped & members
            m = levels[trapped].min()
            lowered = members & (levels > m)
            levels[lowered] = m  # line 5
            mover_mask = (trapped | (lowered & lifted)) & (levels == m)
            hops = proximity(n, edges, ~(state.trapped | mover_mask), members)
            movers = np.flatnonzero(mover_mask)
            keys = np.column_stack((severity[movers], hops[movers]))
            _, rank = np.unique(keys, axis=0, return_inverse=True)  # lexicographic order
            levels[movers] = m + 1 + rank.reshape(-1)
        lifted |= state.trapped
        rounds += 1
        state = _checked_state(detect(levels.copy()), n)
    return CommunityAssignment(
        communities=levels,
        trapped=state.trapped.copy(),
        emergency=emergency,
        rounds=rounds,
        reassigned=levels != start,
        certificates=state.certificates,
    )


def _checked_state(state: TrapState, n: int) -> TrapState:
    trapped = _agent_mask(state.trapped, n, "TrapState.trapped")
    severity = np.asarray(state.severity)
    if severity.shape != (n,):
        raise ValueError(f"TrapState.severity must have shape ({n},), got {severity.shape}")
    return TrapState(trapped, severity.astype(np.int64), state.certificates)


def _grow(n: int, edges: np.ndarray, emergency: np.ndarray, trapped: np.ndarray) -> np.ndarray:
    """Add the components of trapped agents outside ``emergency`` as new labels."""
    extra = emergency_communities(n, edges, trapped & (emergency < 0))
    grown = emergency.copy()
    new = (extra >= 0) & (emergency < 0)
    grown[new] = extra[new] + emergency.max() + 1
    return grown
