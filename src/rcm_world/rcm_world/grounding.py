"""How much an instruction tells its path apart from the other plausible paths from the same start.

A start alone must not give the path away, and the instruction must: from a start several plausible
paths exist and only the words tell them apart. This module measures both halves with a listener
that shares the world's vocabulary (the lexicon) with the instruction writer, but none of its
templates or its choice of events:

- *plausible paths*: from the episode's start, the shortest paths to every viewpoint that the path
  sampler could have chosen (4-7 edges, 5-20 m);
- *what a path shows*: the words for what a walker perceives along it (the region names of the
  rooms it crosses, the names and attributes of objects within reach of its viewpoints, the turn
  directions it takes from the start heading, stairs);
- *the listener*: picks the plausible path whose words overlap the instruction's most (Jaccard over
  word sets, restricted to words that name something perceivable). Ties share the credit.

Reported: alternatives per start, the listener's top-1 accuracy, how often its pick ends within 3 m
of the true goal (the R2R success radius), chance for both, and a control that gives the listener
an instruction of another path from a different start in the same house (which should score near
chance). The same listener also hears only the turn words (`TURN_WORDS`, restricted on both the
instruction's and the paths' side) and only the names (rooms, objects and their attributes,
stairs): what following the turns alone can reach, and what the names add. Pure python + numpy; no ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from rcm_core.conventions import SUCCESS_DISTANCE  # a pick this close to the goal would count as success
from rcm_core.geometry import direction
from rcm_core.graph import NavGraph

from . import lexicon as lx
from .instructions import CLIMB, LANDMARK_RADIUS, turn_word
from .layout import House

if TYPE_CHECKING:
    from .generate import PathLimits, WorldPreset



# ASCII text (all the world writes) goes through one translate; other text takes the per-character rule
_ASCII_WORDS = {i: (chr(i).lower() if chr(i).isalnum() or chr(i) in "-'" else " ") for i in range(128)}


def tokens(text: str) -> list[str]:
    """Lower-case word tokens (hyphens and apostrophes kept), the tokenisation of the world's stats."""
    if text.isascii():
        return text.translate(_ASCII_WORDS).split()
    return "".join(c.lower() if c.isalnum() or c in "-'" else " " for c in text).split()


TURN_WORDS = frozenset(("left", "right", "around", "u-turn", "back", "up", "down"))  # turns, and up / down stairs


def _grounded_vocabulary() -> frozenset[str]:
    """Words that name something a walker can perceive: regions, objects, attributes, turns, stairs."""
    words: set[str] = set()
    for names in lx.REGIONS.values():
        words.update(w for n in names for w in tokens(n))
    for c in lx.CATEGORIES:
        words.update(w for n in c.synonyms for w in tokens(n))
    for group in (lx.COLOURS, lx.MATERIALS, lx.SIZES, lx.STYLES):
        words.update(group)
    words.update(TURN_WORDS)
    return frozenset(words - {"room", "area", "the", "of"})  # generic parts of region names


GROUNDED = _grounded_vocabulary()
AROUND_WORDS = frozenset(("around", "u-turn", "back"))
PARTIAL_LISTENERS = {"turns_only": TURN_WORDS, "names_only": GROUNDED - TURN_WORDS}
# The listener compares word sets as bit masks over GROUNDED (the same counts as set operations, far
# faster on the ~10^6 comparisons of the default world)
_BIT = {w: 1 << i for i, w in enumerate(sorted(GROUNDED))}


def mask(words: frozenset[str] | set[str] | list[str]) -> int:
    """The bit mask of the grounded words among `words`."""
    return sum({_BIT[w] for w in words if w in _BIT})  # distinct powers of two: the sum is their union


_PARTIAL_MASKS = {name: mask(keep) for name, keep in PARTIAL_LISTENERS.items()}
_TURN_MASKS = {"around": mask(AROUND_WORDS), "left": _BIT["left"], "right": _BIT["right"], "straight": 0}


class PathDescriber:
    """The perceivable words of a house's viewpoints, computed once per house; moves and turns are
    cached as the listener meets them (a house's paths share most of their edges)."""

    def __init__(self, house: House) -> None:
        self.house = house
        self.view_words: list[frozenset[str]] = [self._viewpoint_words(i) for i in range(len(house.viewpoints))]
        self._view_masks = [mask(w) for w in self.view_words]
        # graph index -> house viewpoint index: the graph keeps the included viewpoints, in order
        self.to_house = [v.idx for v in house.viewpoints if v.included]
        self._moves: dict[tuple[int, int], tuple[float, int]] = {}  # (a, b) -> heading, "up" / "down" bit
        self._turns: dict[tuple[int, int, int], int] = {}  # (a, b, c) -> turn bits at b

    def _viewpoint_words(self, idx: int) -> frozenset[str]:
        h = self.house
        v = h.viewpoints[idx]
        rooms = h.vp_rooms(v)
        words: set[str] = set()
        for r in rooms:
            words.update(w for n in lx.REGIONS[h.rooms[r].region] for w in tokens(n))
        if v.stair:
            words.update(lx.STAIRS_WORDS)
        for o in h.objects:
            if o.room in rooms and np.linalg.norm(o.position[:2] - v.position[:2]) < LANDMARK_RADIUS:
                words.update(w for n in lx.CATEGORIES[o.category].synonyms for w in tokens(n))
                words.update((o.colour, o.material, o.size, o.style))
        return frozenset(words & GROUNDED)

    def _move(self, a: int, b: int) -> tuple[float, int]:
        move = self._moves.get((a, b))
        if move is None:
            pa, pb = self.house.viewpoints[a].position, self.house.viewpoints[b].position
            dz = pb[2] - pa[2]
            climb = (_BIT["up"] if dz > 0 else _BIT["down"]) if abs(dz) > CLIMB else 0
            move = self._moves[(a, b)] = (direction(pa, pb)[0], climb)
        return move

    def _turn(self, a: int, b: int, c: int) -> int:
        bits = self._turns.get((a, b, c))
        if bits is None:
            bits = self._turns[(a, b, c)] = _TURN_MASKS[turn_word(self._move(b, c)[0] - self._move(a, b)[0])]
        return bits

    def path_mask(self, path: list[int], start_heading: float) -> int:
        """`words` as a mask over the grounded vocabulary (what the listener compares)."""
        m = 0
        for i in path:
            m |= self._view_masks[i]
        if len(path) > 1:
            m |= _TURN_MASKS[turn_word(self._move(path[0], path[1])[0] - start_heading)]
        for a, b in zip(path, path[1:]):
            m |= self._move(a, b)[1]
        for a, b, c in zip(path, path[1:], path[2:]):
            m |= self._turn(a, b, c)
        return m

    def words(self, path: list[int], start_heading: float) -> frozenset[str]:
        """What a walker perceives along `path` (house viewpoint indices), starting at `start_heading`:
        the words of its viewpoints, the turns it takes, and "up" / "down" where it climbs."""
        m = self.path_mask(path, start_heading)
        return frozenset(w for w, bit in _BIT.items() if m & bit)


def plausible_paths(graph: NavGraph, start: int, limits: PathLimits | WorldPreset) -> dict[int, list[int]]:
    """Goal -> shortest path (graph indices) for every goal the path sampler could pair with `start`."""
    dist = graph.distances[start]
    paths = {int(g): graph.shortest_path(start, int(g))
             for g in np.flatnonzero((dist >= limits.min_length) & (dist <= limits.max_length))}
    return {g: p for g, p in paths.items() if limits.min_edges <= len(p) - 1 <= limits.max_edges}


def _jaccard(a: int, b: int) -> float:
    """Jaccard index of two word sets given as masks."""
    return (a & b).bit_count() / (a | b).bit_count() if a or b else 0.0


@dataclass
class GroundingTally:
    """Running sums over instructions; `summary()` gives the reported figures in percent."""

    n: int = 0
    n_control: int = 0
    alternatives: list[int] = field(default_factory=list)
    top1: float = 0.0
    within: float = 0.0
    chance_top1: float = 0.0
    chance_within: float = 0.0
    control_top1: float = 0.0
    control_within: float = 0.0
    partial_top1: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PARTIAL_LISTENERS, 0.0))
    partial_within: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PARTIAL_LISTENERS, 0.0))

    def summary(self) -> dict:
        pct, cpct = 100.0 / max(self.n, 1), 100.0 / max(self.n_control, 1)
        out = {"instructions": self.n, "control_instructions": self.n_control,
               "alternatives_per_start_median": float(np.median(self.alternatives or [0])),
               "alternatives_per_start_min": int(min(self.alternatives or [0])),
               "top1_pct": self.top1 * pct, "goal_within_3m_pct": self.within * pct,
               "chance_top1_pct": self.chance_top1 * pct, "chance_within_3m_pct": self.chance_within * pct,
               "control_top1_pct": self.control_top1 * cpct, "control_within_3m_pct": self.control_within * cpct}
        for k in PARTIAL_LISTENERS:
            out[f"{k}_top1_pct"] = self.partial_top1[k] * pct
            out[f"{k}_goal_within_3m_pct"] = self.partial_within[k] * pct
        return out


def partial_descriptions(described: list[int]) -> dict[str, list[int]]:
    """What each of `PARTIAL_LISTENERS` hears of each plausible path's words (masks; once per path: the
    path's three instructions share them)."""
    return {name: [d & keep for d in described] for name, keep in _PARTIAL_MASKS.items()}


def _pick(instruction: int, described: list[int]) -> np.ndarray:
    """Share of the listener's credit each alternative gets (ties split it). A partial listener is
    given the instruction's words and `partial_descriptions` restricted to its own words."""
    scores = np.array([_jaccard(instruction, d) for d in described])
    best = scores >= scores.max() - 1e-12
    return best / best.sum()


def measure(houses: list[House], graphs: list[NavGraph], episodes: list[tuple[int, list[int], float, list[str]]],
            limits: PathLimits | WorldPreset, control_rng: np.random.Generator) -> dict:
    """Grounding figures over `episodes` = (house index, path as graph indices, start heading, instructions).

    Graph indices are mapped to house viewpoint indices by `PathDescriber.to_house`.
    """
    tally = GroundingTally()
    describers: dict[int, PathDescriber] = {}
    by_house: dict[int, list[int]] = {}
    for k, (h, *_rest) in enumerate(episodes):
        by_house.setdefault(h, []).append(k)
    for h, path, heading, instructions in episodes:
        house, graph = houses[h], graphs[h]
        if h not in describers:
            describers[h] = PathDescriber(house)
        describer = describers[h]
        paths = plausible_paths(graph, path[0], limits)
        paths.setdefault(path[-1], list(path))
        goals = list(paths)
        described = [describer.path_mask([describer.to_house[i] for i in p], heading) for p in paths.values()]
        partial = partial_descriptions(described)
        near = graph.distances[path[-1], goals] < SUCCESS_DISTANCE
        truth = np.array([g == path[-1] for g in goals])
        others = [k for k in by_house[h] if episodes[k][1][0] != path[0]]
        tally.alternatives.append(len(goals))
        for text in instructions:
            heard = mask(tokens(text))
            credit = _pick(heard, described)
            tally.n += 1
            tally.top1 += float(credit @ truth)
            tally.within += float(credit @ near)
            for name, keep in _PARTIAL_MASKS.items():
                part = _pick(heard & keep, partial[name])
                tally.partial_top1[name] += float(part @ truth)
                tally.partial_within[name] += float(part @ near)
            tally.chance_top1 += 1.0 / len(goals)
            tally.chance_within += float(near.mean())
            if others:  # control: an instruction written for a path from another start
                foreign = episodes[others[int(control_rng.integers(len(others)))]][3]
                text = foreign[int(control_rng.integers(len(foreign)))]
                credit = _pick(mask(tokens(text)), described)
                tally.n_control += 1
                tally.control_top1 += float(credit @ truth)
                tally.control_within += float(credit @ near)
    return tally.summary()


def format_grounding(g: dict) -> str:
    return (f"instruction grounding ({g['instructions']} instructions): "
            f"median {g['alternatives_per_start_median']:.0f} "
            f"plausible paths per start; a word-overlap listener picks the true path {g['top1_pct']:.1f} % "
            f"(chance {g['chance_top1_pct']:.1f} %, another path's instruction {g['control_top1_pct']:.1f} %) "
            f"and ends within {SUCCESS_DISTANCE:.0f} m of the goal {g['goal_within_3m_pct']:.1f} % "
            f"(chance {g['chance_within_3m_pct']:.1f} %, other instruction {g['control_within_3m_pct']:.1f} %); "
            f"hearing only the turns {g['turns_only_goal_within_3m_pct']:.1f} %, only the names "
            f"{g['names_only_goal_within_3m_pct']:.1f} %")

