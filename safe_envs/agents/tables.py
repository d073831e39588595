"""Markdown tables of evaluation summaries, for the terminal and the reports."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

#: (summary key, column title) of the evaluation table
EVALUATION_COLUMNS = (
    ("policy", "policy"),
    ("filter", "filter"),
    ("episodes", "episodes"),
    ("return_mean", "return"),
    ("success_rate", "success"),
    ("violations", "violations"),
    ("episodes_with_violations", "episodes violating"),
    ("worst_margin", "worst h"),
    ("intervention_rate", "interventions"),
    ("mean_correction", "mean correction"),
    ("infeasible", "infeasible"),
)


def format_value(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value == 0.0:
            return "0"
        if abs(value) >= 1e4 or abs(value) < 1e-3:
            return f"{value:.2e}"
        return f"{value:.3g}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def markdown_table(
    rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]] = EVALUATION_COLUMNS
) -> str:
    """``rows`` (dicts) as a markdown table with ``columns`` (key, title)."""
    header = "| " + " | ".join(title for _, title in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    lines = [header, rule]
    for row in rows:
        lines.append("| " + " | ".join(format_value(row.get(key)) for key, _ in columns) + " |")
    return "\n".join(lines)
