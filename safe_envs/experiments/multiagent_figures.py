"""The figure of the multi-agent evaluations (:mod:`.multiagent_runs`): the agents' paths of
the thesis's scenarios (Figs. 5.7-5.10)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from .multiagent_runs import RunResult
from .reporting import (
    pyplot,
    save_figure,
)


def write_figure(results: Sequence[RunResult], path: str | os.PathLike) -> bool:
    """Trajectories like Fig. 5.7b/c (swap, both priority orders), Fig. 5.9 (trap without
    and with trap handling) and Fig. 5.10 (corners, final configuration): dotted where an
    agent is free, dashed where it is trapped (Def. 5.6), discs at the end. False when
    matplotlib is missing or no run kept its path."""
    plt = pyplot()
    if plt is None:
        return False
    from matplotlib.patches import Circle, Rectangle

    panels = [r for r in results if r.path is not None]
    if not panels:
        return False
    titles = {
        ("swap", "c = (1, 2), separate communities"): "Fig. 5.7b: c = (1, 2)",
        ("swap", "c = (2, 1), separate communities"): "Fig. 5.7c: c = (2, 1)",
        ("trap", "without trap handling"): "Fig. 5.9a: without trap handling",
        ("trap", "with trap handling"): "Fig. 5.9b: with trap handling",
    }
    colours = plt.get_cmap("tab10").colors
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.9), squeeze=False)
    for ax, r in zip(axes[0], panels, strict=True):
        title = titles.get((r.run.section, r.run.label), f"Fig. 5.10: corners, {r.run.label}")
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        L = r.arena
        ax.add_patch(Rectangle((-L, -L), 2 * L, 2 * L, fill=False, color="0.3"))
        for lower, upper in r.obstacles:
            ax.add_patch(Rectangle(lower, *(upper - lower), color="0.7"))
        assert r.path is not None and r.trapped_path is not None  # runs with keep_path
        for j in range(r.path.shape[1]):
            colour = colours[j % len(colours)]
            xy, trapped = r.path[:, j], r.trapped_path[:, j]
            free = np.where(trapped[:, None], np.nan, xy)
            caught = np.where(trapped[:, None], xy, np.nan)
            ax.plot(free[:, 0], free[:, 1], ":", color=colour, linewidth=1.2)
            ax.plot(caught[:, 0], caught[:, 1], "--", color=colour, linewidth=1.4)
            ax.add_patch(Circle(r.starts[j], r.radius, fill=False, color=colour, alpha=0.3))
            ax.add_patch(Circle(r.path[-1, j], r.radius, fill=False, color=colour))
            ax.annotate(str(j + 1), r.path[-1, j], ha="center", va="center", fontsize=7)
        pad = 0.1
        if r.run.section == "swap":
            ax.set_xlim(-1.5, 1.5)
            ax.set_ylim(-0.8, 0.9)
        else:
            ax.set_xlim(-L - pad, L + pad)
            ax.set_ylim(-L - pad, L + pad)
        ax.set_xlabel("p1 [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("p2 [m]", fontsize=8)
    fig.suptitle(
        "swarm_v0 under shared invariance control: paths (dotted free, dashed trapped), start "
        "(faint) and final discs",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, path)
    return True


# ---------------------------------------------------------------------- command line
