"""The navigation graph of one scan: included viewpoints, unobstructed edges, Euclidean weights.

Owns all-pairs shortest-path distances and next hops (Dijkstra in scipy's C code, computed once per
scan, lazily), which the metrics, the teacher action and the path checks all read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .errors import DataError
from .r2r_io import ViewpointRecord, connectivity_path, read_connectivity


@dataclass
class NavGraph:
    scan: str
    ids: list[str]
    positions: np.ndarray  # [N, 3] float64, metres, z up
    neighbors: list[list[int]]  # sorted neighbour indices per node
    index: dict[str, int] = field(init=False)
    _dist: np.ndarray | None = field(default=None, init=False, repr=False)
    _pred: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.index = {v: i for i, v in enumerate(self.ids)}

    @classmethod
    def from_records(cls, scan: str, records: list[ViewpointRecord]) -> NavGraph:
        keep = [i for i, r in enumerate(records) if r.included]
        new = {old: k for k, old in enumerate(keep)}
        ids = [records[i].image_id for i in keep]
        pos = np.array([records[i].position for i in keep], dtype=np.float64).reshape(-1, 3)
        nbrs = [sorted(new[j] for j, ok in enumerate(records[i].unobstructed) if ok and j in new and j != i)
                for i in keep]
        return cls(scan, ids, pos, nbrs)

    @classmethod
    def load(cls, connectivity_dir: Path, scan: str) -> NavGraph:
        path = connectivity_path(connectivity_dir, scan)
        graph = cls.from_records(scan, read_connectivity(path))
        if not graph.ids:
            raise DataError(path, "", "no included viewpoints")
        return graph

    def __len__(self) -> int:
        return len(self.ids)

    def edge_length(self, i: int, j: int) -> float:
        return float(np.linalg.norm(self.positions[i] - self.positions[j]))

    def is_edge(self, i: int, j: int) -> bool:
        return j in self.neighbors[i]

    def _solve(self) -> None:
        n = len(self.ids)
        rows, cols, w = [], [], []
        for i, nb in enumerate(self.neighbors):
            for j in nb:
                rows.append(i)
                cols.append(j)
                w.append(max(self.edge_length(i, j), 1e-9))  # zero weights vanish from a sparse matrix
        mat = csr_matrix((w, (rows, cols)), shape=(n, n))
        self._dist, self._pred = dijkstra(mat, directed=False, return_predecessors=True)

    @property
    def distances(self) -> np.ndarray:
        """[N, N] shortest-path lengths in metres (inf between disconnected components)."""
        if self._dist is None:
            self._solve()
        return self._dist

    def distance(self, a: str, b: str) -> float:
        return float(self.distances[self.index[a], self.index[b]])

    def next_hop(self, src: int, goal: int) -> int:
        """First node after `src` on a shortest path to `goal` (`src` itself when already there)."""
        if src == goal:
            return src
        if self._pred is None:
            self._solve()
        hop = int(self._pred[goal, src])  # predecessor of src on the tree rooted at goal
        if hop < 0:
            raise ValueError(f"{self.scan}: {self.ids[goal]} is unreachable from {self.ids[src]}")
        return hop

    def shortest_path(self, src: int, goal: int) -> list[int]:
        path = [src]
        while path[-1] != goal:
            path.append(self.next_hop(path[-1], goal))
        return path
