"""The batched panoramic environment (Speaker-Follower action space), shared by trainer and sim node.

Owns episode state (viewpoint, heading, trajectory, step count), the per-(scan, viewpoint) candidate
cache, observations and the teacher action. Conventions:
- Candidate index 0 is STOP, an all-zero feature; indices 1..n are the navigable neighbours in the
  graph's sorted order. Padded entries are masked out.
- A candidate feature is [image feature of the view closest to the neighbour's direction (D) ;
  orientation feature relative to the agent's heading and elevation (128)].
- Moving to a candidate sets the heading to the neighbour's direction and the elevation to 0.
- An episode ends on STOP or after `max_steps` actions (a forced stop).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conventions import DEFAULT_MAX_STEPS, STOP, input_dim
from .dataset import Episode, R2RDataset
from .geometry import closest_view, direction, orientation_feature, view_orientation


@dataclass(frozen=True)
class Candidates:
    """Navigable neighbours of one viewpoint, computed once."""

    row: int  # this viewpoint's row in the dataset's feature table
    nodes: np.ndarray  # [n] neighbour node indices
    view_index: np.ndarray  # [n] closest of the 36 views
    heading: np.ndarray  # [n] absolute heading of the direction
    elevation: np.ndarray  # [n] absolute elevation
    image: np.ndarray  # [n, D] image feature of the closest view
    ids: list[str]  # [n] neighbour viewpoint ids


@dataclass
class EpisodeState:
    episode: Episode
    node: int
    heading: float
    elevation: float = 0.0
    steps: int = 0
    done: bool = False
    trajectory: list[tuple[str, float, float]] = field(default_factory=list)


@dataclass
class BatchObservation:
    """What a batch of agents perceives. `cand_*` have K = 1 + the largest neighbour count of the batch."""

    viewpoint: list[str]
    heading: np.ndarray  # [B]
    elevation: np.ndarray  # [B]
    table: np.ndarray  # [N, 36, D] the feature table the panoramas are rows of (the dataset's, shared)
    rows: np.ndarray  # [B] each agent's panorama: table[rows[i]]
    view_orient: np.ndarray  # [B, 36, 128] orientation of each view relative to the agent
    cand_feat: np.ndarray  # [B, K, D + 128]; row 0 = STOP (zeros)
    cand_mask: np.ndarray  # [B, K] bool
    cand_viewpoint: list[list[str]]  # per batch item, ids of candidates 1..n
    teacher: np.ndarray  # [B] candidate index of the next shortest-path step (STOP at the goal); -1 without goal
    distance: np.ndarray  # [B] graph distance to the goal (nan without goal)
    done: np.ndarray  # [B] bool

    @property
    def panorama(self) -> np.ndarray:
        """[B, 36, D] (a copy: `observation_tensors` gathers from the table without it)."""
        return self.table[self.rows]

    @classmethod
    def single(cls, panorama: np.ndarray, heading: float, elevation: float, candidates: list[np.ndarray],
               cand_viewpoint: list[str], viewpoint: str = "") -> BatchObservation:
        """A batch of one from what one agent perceives (the navigator node's observation message):
        panorama [36, D], and per navigable neighbour its [D + 128] candidate feature."""
        width = input_dim(panorama.shape[1])
        neighbours = np.asarray(candidates, np.float32).reshape(len(candidates), width)
        feat, mask = stack_candidates([neighbours], width)
        return cls([viewpoint], np.array([heading]), np.array([elevation]), panorama[None].astype(np.float32),
                   np.zeros(1, np.int64), view_orientation(heading, elevation)[None], feat, mask,
                   [list(cand_viewpoint)], np.array([-1]), np.array([np.nan]), np.array([False]))


def stack_candidates(neighbours: list[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per batch item its [n_i, D + 128] neighbour features -> candidates [B, K, D + 128] with STOP
    (all zeros) at index 0 and the neighbours at 1..n_i, and the mask [B, K] (padding False)."""
    counts = np.array([len(n) for n in neighbours], np.int64)
    flat = np.concatenate(neighbours) if len(neighbours) else np.zeros((0, width), np.float32)
    return stack_flat_candidates(flat, counts, width)


def stack_flat_candidates(flat: np.ndarray, counts: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """`stack_candidates` from the batch's neighbours concatenated, flat [sum n_i, D + 128], and their
    counts n_i [B] (the environment builds them flat: no split and re-concatenation per step)."""
    k = 1 + int(counts.max(initial=0))
    feat = np.zeros((len(counts), k, width), np.float32)
    mask = np.arange(k)[None, :] <= counts[:, None]  # STOP and the neighbours
    if counts.sum():
        item = np.repeat(np.arange(len(counts)), counts)
        slot = 1 + np.arange(len(item)) - np.repeat(np.cumsum(counts) - counts, counts)
        feat[item, slot] = flat
    return feat, mask


class PanoramicEnv:
    """Batch of R2R episodes over a dataset's graphs and features."""

    def __init__(self, dataset: R2RDataset, max_steps: int = DEFAULT_MAX_STEPS) -> None:
        if dataset.features is None:
            raise ValueError("the environment needs a dataset with features loaded")
        self.dataset = dataset
        self.max_steps = max_steps
        self.dim = dataset.feature_dim
        self._cands: dict[tuple[str, int], Candidates] = {}
        self._goal_cache: dict[tuple[str, int, str], tuple[int, float]] = {}
        self.states: list[EpisodeState] = []

    def candidates(self, scan: str, node: int) -> Candidates:
        key = (scan, node)
        if key not in self._cands:
            g = self.dataset.graph(scan)
            row = self.dataset.feature_index[(scan, g.ids[node])]
            pano = self.dataset.features[row]
            nodes = np.array(g.neighbors[node], dtype=np.int64)
            dirs = [direction(g.positions[node], g.positions[j]) for j in nodes]
            heading = np.array([h for h, _ in dirs], dtype=np.float64)
            elev = np.array([e for _, e in dirs], dtype=np.float64)
            views = np.array([closest_view(h, e) for h, e in dirs], dtype=np.int64)
            self._cands[key] = Candidates(row, nodes, views, heading, elev, pano[views] if len(views) else
                                          np.zeros((0, self.dim), np.float32), [g.ids[j] for j in nodes])
        return self._cands[key]

    # ------------------------------------------------------------ episodes
    def reset(self, episodes: list[Episode], headings: list[float] | None = None,
              starts: list[str] | None = None) -> BatchObservation:
        """Start a batch; `starts`/`headings` override the episodes' (free mode)."""
        self.states = []
        for i, ep in enumerate(episodes):
            g = self.dataset.graph(ep.scan)
            start = starts[i] if starts else ep.start
            if start not in g.index:
                raise ValueError(f"viewpoint {start!r} is not an included viewpoint of scan {ep.scan}")
            heading = float(headings[i] if headings else ep.heading)
            st = EpisodeState(ep, g.index[start], heading)
            st.trajectory.append((start, heading, 0.0))
            self.states.append(st)
        return self.observe()

    def step(self, actions: np.ndarray | list[int]) -> BatchObservation:
        """Apply one candidate index per episode (ignored for finished ones)."""
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(actions) != len(self.states):
            raise ValueError(f"got {len(actions)} actions for a batch of {len(self.states)}")
        for st, a in zip(self.states, actions):
            if st.done:
                continue
            cands = self.candidates(st.episode.scan, st.node)
            if not 0 <= a <= len(cands.nodes):
                raise ValueError(f"{st.episode.instr_id}: action {a} out of range 0..{len(cands.nodes)}")
            if a == STOP:
                st.done = True
                continue
            g = self.dataset.graph(st.episode.scan)
            st.node = int(cands.nodes[a - 1])
            st.heading, st.elevation = float(cands.heading[a - 1]), 0.0
            st.steps += 1
            st.trajectory.append((g.ids[st.node], st.heading, st.elevation))
            if st.steps >= self.max_steps:
                st.done = True
        return self.observe()

    @property
    def all_done(self) -> bool:
        return all(st.done for st in self.states)

    def results(self) -> list[dict]:
        """Trajectories in the R2R submission format."""
        return [{"instr_id": st.episode.instr_id, "trajectory": [list(t) for t in st.trajectory]}
                for st in self.states]

    # -------------------------------------------------------- observation
    def _towards_goal(self, st: EpisodeState) -> tuple[int, float]:
        """(teacher action, graph distance to the goal) of a state; (-1, nan) without a goal. Cached
        per (scan, viewpoint, goal): both are fixed properties of the graph."""
        goal = st.episode.goal
        if goal is None:
            return -1, float("nan")
        key = (st.episode.scan, st.node, goal)
        if key not in self._goal_cache:
            g = self.dataset.graph(st.episode.scan)
            target = g.index[goal]
            hop = g.next_hop(st.node, target)
            action = STOP if hop == st.node else \
                int(np.flatnonzero(self.candidates(st.episode.scan, st.node).nodes == hop)[0]) + 1
            self._goal_cache[key] = (action, float(g.distances[st.node, target]))
        return self._goal_cache[key]

    def observe(self) -> BatchObservation:
        """The batch's observation: the panoramas by their rows of the feature table, and one vectorised
        orientation computation each for the views and for all candidates of the batch."""
        b = len(self.states)
        cand_list = [self.candidates(st.episode.scan, st.node) for st in self.states]
        heading = np.array([st.heading for st in self.states])
        elevation = np.array([st.elevation for st in self.states])
        rows = np.array([c.row for c in cand_list], np.int64)
        orient = view_orientation(heading, elevation)  # [B, 36, 128]
        counts = np.array([len(c.nodes) for c in cand_list], np.int64)
        item = np.repeat(np.arange(b), counts)  # the batch item of each candidate of the batch
        flat = np.concatenate([np.concatenate([c.image for c in cand_list]), orientation_feature(
            np.concatenate([c.heading for c in cand_list]) - heading[item],
            np.concatenate([c.elevation for c in cand_list]) - elevation[item])], axis=1)
        feat, mask = stack_flat_candidates(flat, counts, input_dim(self.dim))
        towards = [self._towards_goal(st) for st in self.states]
        teacher = np.array([a for a, _ in towards], np.int64)
        dist = np.array([d for _, d in towards], np.float64)
        ids = [c.ids for c in cand_list]
        return BatchObservation(
            viewpoint=[st.trajectory[-1][0] for st in self.states], heading=heading, elevation=elevation,
            table=self.dataset.features, rows=rows, view_orient=orient, cand_feat=feat, cand_mask=mask,
            cand_viewpoint=ids, teacher=teacher, distance=dist, done=np.array([st.done for st in self.states], bool))
