"""Which decisions of a reference path its turn words leave open: the steps only the names can settle.

A path's turn words are read off the graph's geometry, as an annotator would say them: the turn from
the start heading to the first move, then "left" or "right" wherever the heading changes by 40-140
degrees (`rcm_world.instructions.turn_word`), and "up" or "down" where it first climbs or drops a
floor. Another path of the split's shape (a shortest path of 4-7 edges and 5-20 m, `PathLimits`) from
the same start with the same words is a path the turns cannot tell from the reference; the decision
where it parts from the reference is *open*. On world v4 about a quarter of the decisions are open,
and at val_unseen's the shipped navigator gives the teacher action 0.49 of its probability with its
own instruction and 0.49 with every name swapped (`rcm_train reading`; docs/experiments.md).
`supervised.open_step_weight` weighs those decisions' loss. Nothing here reads the world's
generator, so it works on real R2R graphs too.
"""

from __future__ import annotations

import numpy as np
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.geometry import direction
from rcm_core.graph import NavGraph
from rcm_world.generate import PathLimits
from rcm_world.grounding import plausible_paths
from rcm_world.instructions import CLIMB, turn_word


def turn_words(graph: NavGraph, path: list[int], heading: float) -> tuple[str, ...]:
    """The turn words of `path` (graph indices) walked from `heading`: the start turn, each left or
    right at an intermediate viewpoint, and the first "up" or "down", in walking order."""
    pos = graph.positions
    headings = [direction(pos[a], pos[b])[0] for a, b in zip(path, path[1:])]
    words = [turn_word(headings[0] - heading)] if headings else []
    climbed = False
    for i, (a, b) in enumerate(zip(path, path[1:])):
        dz = pos[b][2] - pos[a][2]
        if abs(dz) > CLIMB and not climbed:
            words.append("up" if dz > 0 else "down")
            climbed = True
        if i + 1 < len(headings) and (w := turn_word(headings[i + 1] - headings[i])) in ("left", "right"):
            words.append(w)
    return tuple(words)


def open_decisions(graph: NavGraph, path: list[int], heading: float,
                   limits: PathLimits = PathLimits()) -> frozenset[int]:
    """Decision indices t (0 = the first move, len(path) - 1 = STOP) where a path of the split's shape
    from the same start, with the same turn words, parts from `path`."""
    words = turn_words(graph, path, heading)
    out: set[int] = set()
    for other in plausible_paths(graph, path[0], limits).values():
        if other == path or turn_words(graph, other, heading) != words:
            continue
        t = 0
        while t + 1 < min(len(other), len(path)) and other[t + 1] == path[t + 1]:
            t += 1
        out.add(t)
    return frozenset(out)


class OpenDecisions:
    """`open_decisions` per episode, cached per path (an episode's three instructions share it)."""

    def __init__(self, dataset: R2RDataset, limits: PathLimits = PathLimits()) -> None:
        self.dataset, self.limits = dataset, limits
        self._cache: dict[tuple[str, tuple[str, ...], float], frozenset[int]] = {}

    def __call__(self, episode: Episode) -> frozenset[int]:
        key = (episode.scan, episode.path, episode.heading)
        if key not in self._cache:
            graph = self.dataset.graph(episode.scan)
            self._cache[key] = open_decisions(graph, [graph.index[v] for v in episode.path], episode.heading,
                                              self.limits)
        return self._cache[key]

    def mask(self, episodes: list[Episode], steps: int) -> np.ndarray:
        """[steps, B] bool: decision t of episode b is open (decisions past `steps` are left out)."""
        out = np.zeros((steps, len(episodes)), bool)
        for b, episode in enumerate(episodes):
            for t in self(episode):
                if t < steps:
                    out[t, b] = True
        return out
