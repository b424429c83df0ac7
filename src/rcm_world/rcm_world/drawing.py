"""Top-down drawing of an episode: rooms (when the world ships scene files), the navigation graph,
the reference path and the agent's path, with the instruction as the title."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.patches import Rectangle
from rcm_core.dataset import Episode, R2RDataset


def draw_episode(ds: R2RDataset, episode: Episode, trajectory: list[str], ax, scenes_dir: Path | None,
                 title: str = "") -> None:
    g = ds.graph(episode.scan)
    scene = None
    if scenes_dir is not None and (scenes_dir / f"{episode.scan}.json").exists():
        scene = json.loads((scenes_dir / f"{episode.scan}.json").read_text())
    floor = int(round((g.positions[g.index[episode.start], 2] - 1.5) / 3.0))
    if scene:
        for r in scene["rooms"]:
            if r["floor"] == floor:
                x0, y0, x1, y1 = r["bounds"]
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0.6, color="0.6"))
                ax.text((x0 + x1) / 2, (y0 + y1) / 2, r["region"], fontsize=5, ha="center", color="0.45")
    p = g.positions
    for i, nb in enumerate(g.neighbors):
        for j in nb:
            if j > i:
                ax.plot(p[[i, j], 0], p[[i, j], 1], color="0.85", lw=0.5, zorder=1)
    ref = np.array([p[g.index[v]] for v in episode.path])
    agent = np.array([p[g.index[v]] for v in trajectory])
    ax.plot(ref[:, 0], ref[:, 1], "-o", color="tab:green", lw=2, ms=3, label="reference", zorder=3)
    ax.plot(agent[:, 0], agent[:, 1], "--o", color="tab:red", lw=1.5, ms=3, label="agent", zorder=4)
    ax.plot(*ref[0, :2], "k^", ms=8, zorder=5)
    ax.plot(*ref[-1, :2], "g*", ms=12, zorder=5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title + "\n" + "\n".join(textwrap.wrap(episode.instruction, 60)), fontsize=6)
    ax.legend(fontsize=5, loc="lower right")
