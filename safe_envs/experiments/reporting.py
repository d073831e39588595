"""What every reproduction writes: markdown tables, JSON numbers and PNG figures under ``--out``.

A reproduction's ``main`` adds :func:`add_out_argument` to its parser (``--out DIR``, default
``results/<name>``), prints its tables and writes them with :func:`write_tables` as
``DIR/table.md`` and ``DIR/table.json``; figures go to ``DIR/*.png`` through :func:`pyplot`
and :func:`save_figure`. matplotlib is an optional dependency (``pip install
safe-envs[plots]``): without it :func:`pyplot` prints a note and the figure is skipped.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: file names inside ``--out`` (the catalog's contract: a .md, a .json and .png figures)
TABLE_FILE = "table.md"
JSON_FILE = "table.json"
FIGURE_FILE = "figure.png"


def add_out_argument(parser: argparse.ArgumentParser, name: str) -> None:
    """``--out DIR`` (default ``results/<name>``, git-ignored) for a reproduction's files."""
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results") / name,
        help=f"folder for the tables (.md, .json) and figures (.png) (results/{name})",
    )


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table with aligned columns (first column left, the others right)."""
    cells = [list(header), *[list(r) for r in rows]]
    widths = [max(len(row[k]) for row in cells) for k in range(len(header))]

    def line(row: Sequence[str]) -> str:
        rest = [c.rjust(w) for c, w in zip(row[1:], widths[1:], strict=True)]
        parts = [row[0].ljust(widths[0]), *rest]
        return "| " + " | ".join(parts) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(cells[0]), rule, *[line(r) for r in cells[1:]]])


def switch_count(flags: np.ndarray) -> int:
    """Number of on <-> off transitions of a boolean sequence (e.g. the active set per step)."""
    flags = np.asarray(flags, dtype=bool)
    return int(np.count_nonzero(flags[1:] != flags[:-1]))


def _plain(value: Any) -> Any:
    """JSON encoder fallback for numpy scalars and arrays."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` (numpy values allowed) as indented JSON, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=_plain) + "\n")
    return path


def write_tables(out: str | Path, markdown: str, data: Any) -> tuple[Path, Path]:
    """``out/table.md`` (the printed tables) and ``out/table.json`` (the numbers behind them)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = out / TABLE_FILE
    table.write_text(markdown.strip("\n") + "\n")
    numbers = write_json(out / JSON_FILE, data)
    print(f"tables written to {table} and {numbers}")
    return table, numbers


def pyplot() -> Any | None:
    """``matplotlib.pyplot`` on the non-interactive Agg backend, or None (with a note) when
    matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("note: matplotlib is not installed (pip install safe-envs[plots]); no figure")
        return None
    return plt


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 130) -> Path:
    """Save and close a matplotlib figure, creating the folder."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    print(f"figure written to {path}")
    return path


__all__ = [
    "FIGURE_FILE",
    "JSON_FILE",
    "TABLE_FILE",
    "add_out_argument",
    "markdown_table",
    "pyplot",
    "save_figure",
    "switch_count",
    "write_json",
    "write_tables",
]
