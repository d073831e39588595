"""Chapter 5 of the thesis: shared satisfaction of constraints by several agents.

* :mod:`.agent_rows`: the rows of several agents' constraints, :class:`AgentRows` (5.2), each
  with one block alpha_ij^T per involved agent;
* :mod:`.communities`: priority communities, active agents and the weights of distributed
  sharing (Defs. 5.2-5.5, (5.4)-(5.6));
* :mod:`.priorities`: priority shares from criteria (5.9) and their criteria;
* :mod:`.traps`: trap detection by Farkas' lemma (Theorem 5.2), emergency communities and
  Algorithm 2's re-assignment of priorities (sec. 5.2.2);
* :mod:`.planar`: projection onto a polygon, the analytic solution of an agent's planar
  conditions;
* :mod:`.state`: the data of one call and the per-agent projection the modes share;
* :mod:`.centralized`, :mod:`.distributed`, :mod:`.independent`: the three sharing modes
  (sec. 5.1.1; sec. 5.1.2 with Algorithm 2, sec. 5.2.2; the independent baseline);
* :mod:`.report`: :class:`SharedReport`;
* :mod:`.control`: :class:`SharedCorrectiveControl`, corrective control of n agents that
  builds the conditions (invariance, sampled time with Algorithm 1, or CBF) and shares them
  in one of the three modes (sec. 5.1).
"""

from .agent_rows import AgentRows, agent_inputs
from .communities import (
    active_agents,
    affected_agents,
    check_priorities,
    distributed_conditions,
    priority_communities,
    sharing_weights,
)
from .control import SHARING, SharedCorrectiveControl, SharedReport
from .planar import project_polygons
from .priorities import (
    PriorityWeights,
    external_force_criterion,
    joint_limit_criterion,
    manipulability_criterion,
    nearly_active_count,
    priority_shares,
)
from .traps import (
    CommunityAssignment,
    TrapCertificate,
    assign_communities,
    detect_traps,
    emergency_communities,
    trap_certificate,
)

__all__ = [
    "SHARING",
    "AgentRows",
    "CommunityAssignment",
    "PriorityWeights",
    "SharedCorrectiveControl",
    "SharedReport",
    "TrapCertificate",
    "active_agents",
    "affected_agents",
    "agent_inputs",
    "assign_communities",
    "check_priorities",
    "detect_traps",
    "distributed_conditions",
    "emergency_communities",
    "external_force_criterion",
    "joint_limit_criterion",
    "manipulability_criterion",
    "nearly_active_count",
    "priority_communities",
    "priority_shares",
    "project_polygons",
    "sharing_weights",
    "trap_certificate",
]
