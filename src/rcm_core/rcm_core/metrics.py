"""The official R2R metrics (Matterport3DSimulator `tasks/R2R/eval.py` semantics) and path fidelity.

NE, oracle error, SR (NE < 3 m, strict), OSR, PL (with the no-teleport check), SPL with the graph
distance, nDTW, SDTW (<= 3 m) and CLS. The per-path functions take a distance callable over node
keys, so they run on a NavGraph and on any networkx graph alike (the tests use the published check
values on a grid). Definitions: docs/metrics.md.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .conventions import SUCCESS_DISTANCE
from .dataset import Episode, R2RDataset
from .errors import DataError

METRIC_KEYS = ("nav_error", "oracle_error", "success", "oracle_success", "path_length", "spl",
               "ndtw", "sdtw", "cls", "steps")
SUMMARY_NAMES = {"path_length": "PL", "nav_error": "NE", "oracle_success": "OSR", "success": "SR",
                 "spl": "SPL", "ndtw": "nDTW", "sdtw": "SDTW", "cls": "CLS"}

Dist = Callable[[Hashable, Hashable], float]


def collapse_repeats(nodes: Sequence[Hashable]) -> list[Hashable]:
    out: list[Hashable] = []
    for n in nodes:
        if not out or out[-1] != n:
            out.append(n)
    return out


def path_length(nodes: Sequence[Hashable], dist: Dist) -> float:
    return float(sum(dist(a, b) for a, b in zip(nodes, nodes[1:])))


def dtw(pred: Sequence[Hashable], ref: Sequence[Hashable], dist: Dist) -> float:
    """The dynamic-time-warping cost of `pred` against `ref`, one table row at a time in Python
    floats (the same sums as a full numpy table, several times faster at R2R's path lengths)."""
    inf = math.inf
    above = [0.0] + [inf] * len(ref)  # row i - 1 of the table; row 0 is 0 at j = 0, inf elsewhere
    for p in pred:
        row = [inf]
        for j, r in enumerate(ref, 1):
            row.append(dist(p, r) + min(above[j], row[j - 1], above[j - 1]))
        above = row
    return float(above[-1])


def ndtw(pred: Sequence[Hashable], ref: Sequence[Hashable], dist: Dist,
         threshold: float = SUCCESS_DISTANCE) -> float:
    q = collapse_repeats(pred)
    return math.exp(-dtw(q, ref, dist) / (len(ref) * threshold))


def sdtw(pred: Sequence[Hashable], ref: Sequence[Hashable], dist: Dist,
         threshold: float = SUCCESS_DISTANCE, ndtw_value: float | None = None) -> float:
    """nDTW where the path ends within `threshold` of the goal, else 0; `ndtw_value`: nDTW of the same
    paths when the caller has it."""
    q = collapse_repeats(pred)
    fidelity = ndtw(q, ref, dist, threshold) if ndtw_value is None else ndtw_value
    return fidelity * float(dist(q[-1], ref[-1]) <= threshold)


def cls(pred: Sequence[Hashable], ref: Sequence[Hashable], dist: Dist,
        threshold: float = SUCCESS_DISTANCE) -> float:
    q = collapse_repeats(pred)
    pc = float(np.mean([math.exp(-min(dist(r, p) for p in q) / threshold) for r in ref]))
    epl = pc * path_length(ref, dist)
    pl = path_length(q, dist)
    denom = epl + abs(epl - pl)
    ls = epl / denom if denom > 0 else 1.0  # a one-node reference matched by a one-node prediction
    return pc * ls


@dataclass(frozen=True)
class EpisodeScore:
    instr_id: str
    nav_error: float
    oracle_error: float
    success: float
    oracle_success: float
    path_length: float
    spl: float
    ndtw: float
    sdtw: float
    cls: float
    steps: int

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("instr_id", *METRIC_KEYS)}


def score_episode(episode: Episode, trajectory: Sequence[str], dataset: R2RDataset,
                  where: str = "trajectory") -> EpisodeScore:
    """Score one trajectory (viewpoint ids, start first) against the episode's reference path."""
    g = dataset.graph(episode.scan)
    if episode.goal is None:
        raise ValueError(f"{episode.instr_id}: the split carries no goal, it cannot be scored")
    if not trajectory:
        raise ValueError(f"{where}: empty trajectory")
    for v in trajectory:
        if v not in g.index:
            raise ValueError(f"{where}: viewpoint {v!r} is not an included viewpoint of scan {episode.scan}")
    if trajectory[0] != episode.start:
        raise ValueError(f"{where}: starts at {trajectory[0]}, not at the episode's start {episode.start}")
    idx = [g.index[v] for v in trajectory]
    for a, b in zip(idx, idx[1:]):
        if a != b and not g.is_edge(a, b):
            raise ValueError(f"{where}: moves {g.ids[a]} -> {g.ids[b]}, which are not joined by an edge "
                             "(teleporting)")
    d = g.distances
    goal, start = g.index[episode.goal], g.index[episode.start]

    def dist(a: int, b: int) -> float:
        return float(d[a, b])

    ne = dist(idx[-1], goal)
    oracle = min(dist(v, goal) for v in idx)
    pl = path_length(idx, dist)
    shortest = dist(start, goal)
    success = float(ne < SUCCESS_DISTANCE)
    ref = [g.index[v] for v in episode.path]
    fidelity = ndtw(idx, ref, dist)
    return EpisodeScore(
        instr_id=episode.instr_id, nav_error=ne, oracle_error=oracle, success=success,
        oracle_success=float(oracle < SUCCESS_DISTANCE), path_length=pl,
        spl=success * shortest / max(pl, shortest) if max(pl, shortest) > 0 else success,
        ndtw=fidelity, sdtw=sdtw(idx, ref, dist, ndtw_value=fidelity), cls=cls(idx, ref, dist),
        steps=len(collapse_repeats(idx)) - 1)


def summarize(scores: Sequence[EpisodeScore]) -> dict[str, float]:
    """Means over instructions; SR/OSR/SPL/nDTW/SDTW/CLS as fractions, NE/PL in metres."""
    out = {"episodes": len(scores)}
    for key in METRIC_KEYS:
        out[key] = float(np.mean([getattr(s, key) for s in scores])) if scores else float("nan")
    return out


def parse_results(path: Path | None, data: object) -> dict[str, list[str]]:
    """Results in the submission format -> {instr_id: [viewpoint ids]}; errors name the entry."""
    src = path or "<results>"
    if not isinstance(data, list):
        raise DataError(src, "", "expected a JSON list of {instr_id, trajectory}")
    out: dict[str, list[str]] = {}
    for i, e in enumerate(data):
        if not isinstance(e, dict) or not isinstance(e.get("instr_id"), str):
            raise DataError(src, f"entry {i}", "needs a string field 'instr_id'")
        iid = e["instr_id"]
        traj = e.get("trajectory")
        if not isinstance(traj, list) or not traj:
            raise DataError(src, f"entry {i} ({iid})", "field 'trajectory' must be a non-empty list")
        vps = []
        for k, step in enumerate(traj):
            if not isinstance(step, (list, tuple)) or not step or not isinstance(step[0], str):
                raise DataError(src, f"entry {i} ({iid}) step {k}", "expected [viewpoint_id, heading, elevation]")
            vps.append(step[0])
        if iid in out:
            raise DataError(src, f"entry {i} ({iid})", "duplicate instr_id")
        out[iid] = vps
    return out


def evaluate(results: dict[str, list[str]], dataset: R2RDataset, split: str,
             source: Path | str = "<results>") -> tuple[dict[str, float], list[EpisodeScore]]:
    """Score every instruction of `split`; all must be present, none may be foreign."""
    episodes = dataset.splits[split]
    wanted = {e.instr_id for e in episodes}
    missing = sorted(wanted - results.keys())
    if missing:
        raise DataError(source, "", f"{len(missing)} of {len(wanted)} instructions of split {split!r} "
                        f"are missing, e.g. {missing[:3]}")
    extra = sorted(results.keys() - wanted)
    if extra:
        raise DataError(source, "", f"{len(extra)} instr_ids are not in split {split!r}, e.g. {extra[:3]}")
    scores = []
    for ep in episodes:
        try:
            scores.append(score_episode(ep, results[ep.instr_id], dataset, where=ep.instr_id))
        except ValueError as e:
            raise DataError(source, ep.instr_id, str(e)) from None
    return summarize(scores), scores


def format_table(rows: dict[str, dict[str, float]], title: str = "") -> str:
    """Markdown table, percentages for the rates, metres for NE and PL."""
    head = "| " + " | ".join(["agent", "episodes", "PL (m)", "NE (m)", "OSR %", "SR %", "SPL %", "nDTW %",
                             "SDTW %", "CLS %"]) + " |"
    lines = ([f"**{title}**", ""] if title else []) + [head, "|" + "---|" * 10]
    for name, s in rows.items():
        lines.append(f"| {name} | {int(s['episodes'])} | {s['path_length']:.2f} | {s['nav_error']:.2f} | "
                     f"{100 * s['oracle_success']:.1f} | {100 * s['success']:.1f} | {100 * s['spl']:.1f} | "
                     f"{100 * s['ndtw']:.1f} | {100 * s['sdtw']:.1f} | {100 * s['cls']:.1f} |")
    return "\n".join(lines)


def load_results(path: Path) -> dict[str, list[str]]:
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "", "file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(path, "", f"bad JSON: {e}") from None
    return parse_results(path, data)
