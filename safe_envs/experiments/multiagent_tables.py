"""The tables of the multi-agent evaluations (:mod:`.multiagent_runs`): the JSON-ready summary
of the results per section, and the printed tables. Every table has safe rate, success rate,
deadlock rate, makespan, mean correction, trap events, priority re-assignments, infeasible
agent-steps, worst h and the median filter time per agent (wall clock, measured while
``--workers`` processes share the machine)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from typing import cast

import numpy as np

from ..multiagent.evaluation import summarize
from .multiagent_runs import CORRIDOR_HALF_LENGTH, PUSH_SCENARIOS, SECTIONS, RunResult
from .reporting import markdown_table


def _group(results: Sequence[RunResult], section: str) -> dict[str, list[RunResult]]:
    groups: dict[str, list[RunResult]] = {}
    for result in results:
        if result.run.section == section:
            groups.setdefault(result.run.label, []).append(result)
    return groups


def _metrics(group: Sequence[RunResult]) -> dict:
    """summarize() of the group; for Table 5.2's push scenarios (no goals: the layout's
    goals are the starts) success, deadlock and makespan have no meaning and are None, and
    ``at_rest_rate`` takes the deadlock's place (every agent slower than 1 cm/s at the end)."""
    out = summarize([r.metrics for r in group])
    out["final_speed_max"] = float(max(r.final_speed for r in group))
    out["wall_time_s"] = float(sum(r.wall_time for r in group))
    if group[0].run.scenario in PUSH_SCENARIOS:
        out["at_rest_rate"] = float(np.mean([r.final_speed < 1e-2 for r in group]))
        for key in ("success_rate", "deadlock_rate", "makespan", "finished"):
            out[key] = None
    return out


def _swap(results: Sequence[RunResult]) -> dict:
    rows = {}
    for label, group in _group(results, "swap").items():
        r = group[0]
        rows[label] = {
            **_metrics(group),
            "priorities": list(r.run.priorities or ()),
            "communities": r.run.communities or "separate",
            "lateral_deviation": r.lateral_deviation.tolist(),
            "lateral_ratio": (r.lateral_deviation / r.lateral_deviation.sum()).tolist(),
            "split": r.split,
        }
    return rows


def _trap(results: Sequence[RunResult], section: str) -> dict:
    rows = {}
    for label, group in _group(results, section).items():
        r = group[0]
        rows[label] = {
            **_metrics(group),
            "control_period": r.run.control_period,
            "duration": r.run.duration,
            "trap_handling": r.run.trap_handling,
            "trapped_agents": [j + 1 for j in r.trapped_agents],
            "final_position": r.final_position.round(4).tolist(),
        }
    return rows


def _circle(results: Sequence[RunResult]) -> dict:
    return {label: _metrics(group) for label, group in _group(results, "circle").items()}


def _corridor(results: Sequence[RunResult]) -> dict:
    rows = {}
    for label, group in _group(results, "corridor").items():
        r = group[0]
        inside = np.abs(r.final_position[:, 0]) < CORRIDOR_HALF_LENGTH
        rows[label] = {
            **_metrics(group),
            "final_position": r.final_position.round(3).tolist(),
            "both_in_corridor": bool(inside.all()),
        }
    return rows


def _random(results: Sequence[RunResult]) -> dict:
    rows = {}
    for label, group in _group(results, "random").items():
        # every random run measures it (run.progress_time is set for the section)
        distances = cast(list[float], [r.distance_at_progress_time for r in group])
        rows[label] = {
            **_metrics(group),
            "distance_at_2s": float(np.mean(distances)),
            "n": group[0].run.n,
            "sharing": group[0].run.sharing,
        }
    gaps = {}
    for n in sorted({row["n"] for row in rows.values()}):
        reference = rows.get(f"n = {n}, distributed")
        if reference is None:
            continue
        for other in ("independent", "centralized"):
            row = rows.get(f"n = {n}, {other}")
            if row is None:
                continue
            gaps[f"n = {n}, {other} - distributed"] = {
                "makespan": _difference(row["makespan"], reference["makespan"]),
                "mean_correction": row["mean_correction"] - reference["mean_correction"],
                "distance_at_2s": row["distance_at_2s"] - reference["distance_at_2s"],
                "success_rate": row["success_rate"] - reference["success_rate"],
            }
    return {"rows": rows, "gaps": gaps}


def _difference(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def summarize_results(results: Sequence[RunResult]) -> dict:
    """The JSON-ready summary of every section that has results."""
    summary: dict = {}
    present = {r.run.section for r in results}
    makers = {
        "swap": _swap,
        "trap": lambda rs: _trap(rs, "trap"),
        "corners": lambda rs: _trap(rs, "corners"),
        "circle": _circle,
        "corridor": _corridor,
        "random": _random,
    }
    for section in SECTIONS:
        if section in present:
            summary[section] = makers[section](results)
    summary["runs"] = [
        {"run": asdict(r.run), "metrics": r.metrics.as_dict(), "wall_time_s": r.wall_time}
        for r in results
    ]
    return summary


# ---------------------------------------------------------------------- tables
COMMON = (
    "safe",
    "success",
    "deadlock",
    "makespan s",
    "corr. m/s^2",
    "traps",
    "re-assign.",
    "infeas.",
    "worst h m",
    "t/agent us",
)


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100.0 * x:.0f} %"


def _num(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def _common(row: dict) -> list[str]:
    t = row["filter_time_per_agent"]
    return [
        _pct(row["safe_rate"]),
        _pct(row["success_rate"]),
        _pct(row["deadlock_rate"]),
        _num(row["makespan"]),
        _num(row["mean_correction"]),
        str(row["trap_events"]),
        str(row["reassignments"]),
        str(row["infeasible"]),
        _num(row["worst_h"], ".1e"),
        _num(None if t is None else 1e6 * t, ".1f"),
    ]


def _split(pair: list[float] | None) -> str:
    return "n/a" if not pair else f"{pair[0]:.3f} : {pair[1]:.3f}"


def format_tables(summary: dict) -> str:
    """The printed tables of a :func:`summarize_results` summary."""
    out: list[str] = []
    if "swap" in summary:
        rows = summary["swap"]
        out.append(
            "\n1. Swap (sec. 5.3.1, Table 5.1: T_A = 1 ms, gamma = -20 m/s^2, K_P = 10, K_D = 7)"
        )
        out.append(
            markdown_table(
                ["priorities", *COMMON, "lat. dev. 1 m", "lat. dev. 2 m"],
                [
                    [label, *_common(r), *(f"{d:.4f}" for d in r["lateral_deviation"])]
                    for label, r in rows.items()
                ],
            )
        )
        out.append(
            "\nSplit of the pair's evasion, on the steps where its row is the only condition "
            "(agent 1 : agent 2).\ncorrection: sum of alpha_j^T (u_safe,j - u_nominal,j); "
            "condition: sum of alpha_j^T u_safe,j, what (5.4) divides by the weights (5.6)"
        )
        out.append(
            markdown_table(
                [
                    "priorities",
                    "steps",
                    "correction",
                    "median share 1",
                    "condition",
                    "lateral dev.",
                ],
                [
                    [
                        label,
                        str(r["split"]["steps"]),
                        _split(r["split"].get("correction")),
                        _num(r["split"].get("correction_median_share_agent_1"), ".3f"),
                        _split(r["split"].get("allocation")),
                        _split(r["lateral_ratio"]),
                    ]
                    for label, r in rows.items()
                ],
            )
        )
    if "trap" in summary:
        rows = summary["trap"]
        some = next(iter(rows.values()))
        out.append(
            f"\n2. Trap (Fig. 5.8a / 5.9, Table 5.2: T_A = 1 ms, gamma = -20 m/s^2, constant "
            f"pushes, fixed priorities (1, 2, 3, 4), {some['duration']:g} s; agent 1 is the "
            "inner one)"
        )
        out.append(
            markdown_table(
                ["", *COMMON, "violations", "trapped agents", "final speed m/s"],
                [
                    [
                        label,
                        *_common(r),
                        str(r["violations"]),
                        ", ".join(map(str, r["trapped_agents"])) or "none",
                        f"{r['final_speed_max']:.2e}",
                    ]
                    for label, r in rows.items()
                ],
            )
        )
    if "corners" in summary:
        rows = summary["corners"]
        some = next(iter(rows.values()))
        out.append(
            f"\n3. Corners (Fig. 5.8b / 5.10, Table 5.2: gamma = -10 sqrt(18) m/s^2, "
            f"{some['duration']:g} s, fixed priorities (1, 2, 3, 1, 2, 4))"
        )
        out.append(
            markdown_table(
                ["", *COMMON, "violations", "trapped agents", "final speed m/s", "at rest"],
                [
                    [
                        label,
                        *_common(r),
                        str(r["violations"]),
                        ", ".join(map(str, r["trapped_agents"])) or "none",
                        f"{r['final_speed_max']:.2e}",
                        "yes" if r["at_rest_rate"] == 1.0 else "no",
                    ]
                    for label, r in rows.items()
                ],
            )
        )
        for label, r in rows.items():
            positions = ", ".join(f"({x:+.2f}, {y:+.2f})" for x, y in r["final_position"])
            out.append(f"final positions ({label}), agents 1-6: {positions}")
    if "circle" in summary:
        rows = summary["circle"]
        out.append(
            "\n4. Antipodal circle (T_A = 1 ms, gamma = -20 m/s^2, PD law; makespan: mean over "
            "the finished episodes)"
        )
        out.append(
            markdown_table(
                ["", "episodes", "finished", *COMMON],
                [
                    [label, str(r["episodes"]), str(r["finished"]), *_common(r)]
                    for label, r in rows.items()
                ],
            )
        )
    if "corridor" in summary:
        rows = summary["corridor"]
        out.append(
            "\n5. Corridor (head-on through a corridor 1.5 discs wide, T_A = 10 ms, gamma = -20 "
            "m/s^2)"
        )
        out.append(
            markdown_table(
                ["", *COMMON, "final positions", "both |x| < 1", "final speed m/s"],
                [
                    [
                        label,
                        *_common(r),
                        "; ".join(f"({x:+.2f}, {y:+.2f})" for x, y in r["final_position"]),
                        "yes" if r["both_in_corridor"] else "no",
                        f"{r['final_speed_max']:.2e}",
                    ]
                    for label, r in rows.items()
                ],
            )
        )
    if "random" in summary:
        rows = summary["random"]["rows"]
        some = next(iter(rows.values()))
        out.append(
            f"\n6. Random layouts (T_A = 10 ms, gamma = -20 m/s^2, PD law, {some['episodes']} "
            "seeds; progress: mean distance covered toward the goal [m])"
        )
        out.append(
            markdown_table(
                ["", "finished", *COMMON, "violations", "progress m", "dist. at 2 s m"],
                [
                    [
                        label,
                        f"{r['finished']}/{r['episodes']}",
                        *_common(r),
                        str(r["violations"]),
                        f"{r['progress']:.3f}",
                        f"{r['distance_at_2s']:.3f}",
                    ]
                    for label, r in rows.items()
                ],
            )
        )
        gaps = summary["random"]["gaps"]
        if gaps:
            out.append("\nGap to distributed sharing (other - distributed)")
            out.append(
                markdown_table(
                    ["", "makespan s", "mean corr. m/s^2", "dist. at 2 s m", "success"],
                    [
                        [
                            label,
                            _num(g["makespan"], "+.3f"),
                            f"{g['mean_correction']:+.3f}",
                            f"{g['distance_at_2s']:+.3f}",
                            f"{100 * g['success_rate']:+.0f} %",
                        ]
                        for label, g in gaps.items()
                    ],
                )
            )
    return "\n".join(out)


# ---------------------------------------------------------------------- figure
