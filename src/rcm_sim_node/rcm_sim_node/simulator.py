"""The simulator node's ROS-free core: serves one episode at a time over the batched environment.

Owns the episode queue (dataset mode), free-mode episodes started by an instruction, validation of
move commands (episode id, step, index), the step limit, what the critic receives (per decision the
panorama with orientation and the action taken) and the result with the official metrics. The node
(`sim_node.py`) only moves these plain messages over DDS and keeps the clock for timeouts.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rcm_core.conventions import NUM_VIEWS, STOP, input_dim
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.geometry import direction
from rcm_core.metrics import path_length, score_episode
from rcm_interfaces_py.messages import (
    REFUSALS,
    RESULT_METRICS,
    Candidate,
    CompletedTrajectory,
    EpisodeResult,
    EpisodeStart,
    MoveCommand,
    Observation,
    instruction_key,
    normalize_instruction,
)

MAX_SCENE_BYTES = 32 << 20  # bound on a scene file read for room labels
# sequential: the split's order (R2R's files list a house's paths together); shuffled: a seeded permutation,
# so that the first N episodes are drawn from the whole split
EPISODE_ORDERS = ("sequential", "shuffled")


@dataclass(frozen=True)
class SceneView:
    """What the visualisation topics show of the active episode's house."""

    scan: str
    positions: np.ndarray  # [N, 3] metres
    edges: list[tuple[int, int]]
    rooms: list[tuple[str, list[int]]]  # (label, viewpoint indices) per room; empty without a scene file
    goal: int | None  # the reference path's end (dataset mode)
    reference: list[tuple[np.ndarray, float]]  # (xyz, heading) along the reference path; [] in free mode


def room_labels(scenes_dir: Path, scan: str, index: dict[str, int]) -> list[tuple[str, list[int]]]:
    """(region, viewpoint indices) per room from `<scenes_dir>/<scan>.json` (the procedural world writes
    it; R2R has no such file: then no labels). A malformed file gives no labels, not an error."""
    path = scenes_dir / f"{scan}.json"
    try:
        if not path.is_file() or path.stat().st_size > MAX_SCENE_BYTES:
            return []
        scene = json.loads(path.read_text())
        members: dict[int, list[int]] = {}
        for vp, info in scene["viewpoints"].items():
            if vp in index:
                members.setdefault(int(info["room"]), []).append(index[vp])
        return [(str(room["region"]), members[int(room["index"])]) for room in scene["rooms"]
                if int(room["index"]) in members]
    except (OSError, ValueError, KeyError, TypeError):
        return []


class MoveRejected(ValueError):
    """A move that does not apply to the current episode; the text says why."""


@dataclass
class ActiveEpisode:
    serial: int
    episode: Episode
    free: bool
    instruction: str  # normalised: what the announcement carries and the observations' key digests
    panoramas: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    stopped: bool = False
    refusal: str | None = None  # why the navigator declined the episode, if it did


def ordered_episodes(episodes: list[Episode], order: str, seed: int = 0) -> list[Episode]:
    """`episodes` in the served order (`EPISODE_ORDERS`)."""
    if order == "shuffled":
        return [episodes[int(i)] for i in np.random.default_rng(seed).permutation(len(episodes))]
    if order != "sequential":
        raise ValueError(f"episode_order {order!r} is not one of {', '.join(EPISODE_ORDERS)}")
    return list(episodes)


class Simulator:
    def __init__(self, dataset: R2RDataset, split: str | None, max_steps: int = 10, order: str = "sequential",
                 num_episodes: int = 0, seed: int = 0, cycles: int = 1) -> None:
        self.dataset = dataset
        self.env = PanoramicEnv(dataset, max_steps)
        self.queue: list[Episode] = []
        if split is not None:
            eps = ordered_episodes(dataset.splits[split], order, seed)  # a new list
            eps = eps * max(1, cycles)  # references: a soak run's queue costs a pointer per episode
            self.queue = eps[:num_episodes] if num_episodes > 0 else eps
        self.served = 0
        self.serial = 0
        self.active: ActiveEpisode | None = None
        self.last_position: tuple[str, str, float] | None = None  # (scan, viewpoint, heading)
        self._houses: dict[str, tuple[list, list]] = {}  # scan -> (edges, rooms): fixed per house

    # ------------------------------------------------------------ episodes
    @property
    def remaining(self) -> int:
        return len(self.queue) - self.served

    def start_next(self) -> Observation | None:
        """Begin the next dataset episode: its first observation (its instruction is in `announcement`),
        or None when done."""
        if self.remaining <= 0:
            return None
        ep = self.queue[self.served]
        self.served += 1
        return self._begin(ep, free=False)

    def start_free(self, instruction: str, scan: str | None = None, viewpoint: str | None = None,
                   heading: float | None = None) -> Observation:
        """A goal-free episode from the given viewpoint, else from where the last episode ended."""
        if viewpoint is None and self.last_position is not None and scan in (None, self.last_position[0]):
            scan, viewpoint, last_heading = self.last_position
            heading = last_heading if heading is None else heading
        scan = scan or next(iter(self.dataset.graphs))
        if scan not in self.dataset.graphs:
            raise ValueError(f"scan {scan!r} is not served here (it is not in the loaded split)")
        g = self.dataset.graph(scan)
        viewpoint = viewpoint or g.ids[0]
        if viewpoint not in g.index:
            raise ValueError(f"viewpoint {viewpoint!r} is not an included viewpoint of scan {scan!r}")
        self.serial += 1
        ep = Episode(f"free{self.serial}", -self.serial, scan, (viewpoint,), float(heading or 0.0), instruction)
        return self._begin(ep, free=True, serial=self.serial)

    def _begin(self, ep: Episode, free: bool, serial: int | None = None) -> Observation:
        if serial is None:
            self.serial += 1
            serial = self.serial
        self.active = ActiveEpisode(serial, ep, free, normalize_instruction(ep.instruction))
        self.env.reset([ep])
        return self.observation()

    def announcement(self) -> EpisodeStart:
        """What the `episode` topic says about the active episode."""
        a = self.active
        return EpisodeStart(a.serial, a.episode.instr_id, a.episode.scan, a.episode.start, a.instruction,
                            self.env.max_steps, a.free)

    def observation(self) -> Observation:
        a = self.active
        obs = self.env.observe()
        st = self.env.states[0]
        c = self.env.candidates(st.episode.scan, st.node)
        n = len(c.nodes)
        cands = [Candidate(obs.cand_viewpoint[0][i], float(c.heading[i]), float(c.elevation[i]),
                           obs.cand_feat[0, 1 + i].copy()) for i in range(n)]
        self._last_obs = obs
        return Observation(a.serial, st.steps, a.episode.instr_id, instruction_key(a.instruction),
                           a.episode.scan, obs.viewpoint[0], float(obs.heading[0]), float(obs.elevation[0]),
                           obs.panorama[0].copy(), cands)

    # --------------------------------------------------------------- moves
    def apply(self, cmd: MoveCommand) -> Observation | None:
        """Apply a move; the next observation, or None when the episode has ended. Raises MoveRejected."""
        a = self.active
        if a is None:
            raise MoveRejected(f"move for episode {cmd.episode} arrived while no episode is running")
        st = self.env.states[0]
        if cmd.episode != a.serial:
            raise MoveRejected(f"move for episode {cmd.episode}, but episode {a.serial} is running")
        if cmd.step != st.steps:
            when = "stale" if cmd.step < st.steps else "future"
            raise MoveRejected(f"{when} move for step {cmd.step} of episode {a.serial}, which is at step {st.steps}")
        n = int(self._last_obs.cand_mask[0].sum()) - 1
        if cmd.action in REFUSALS:  # the navigator declines the episode: it ends where it stands
            a.refusal = REFUSALS[cmd.action]
            return None
        if not 0 <= cmd.action <= n:
            raise MoveRejected(f"action {cmd.action} out of range 0..{n} at step {st.steps} of episode {a.serial}")
        obs = self._last_obs
        a.panoramas.append(np.concatenate([obs.panorama[0], obs.view_orient[0]], axis=1))
        a.actions.append(obs.cand_feat[0, cmd.action].copy())
        a.stopped = cmd.action == STOP
        self.env.step([cmd.action])
        if self.env.states[0].done:
            return None
        return self.observation()

    # -------------------------------------------------------------- results
    def trajectory(self) -> CompletedTrajectory:
        a = self.active
        panos = np.stack(a.panoramas) if a.panoramas else np.zeros((0, NUM_VIEWS, input_dim(self.env.dim)), np.float32)
        acts = np.stack(a.actions) if a.actions else np.zeros((0, input_dim(self.env.dim)), np.float32)
        return CompletedTrajectory(a.serial, a.episode.instr_id, a.episode.instruction, self.viewpoints(), panos, acts)

    def viewpoints(self) -> list[str]:
        return [t[0] for t in self.env.states[0].trajectory]

    def poses_walked(self) -> list[tuple[np.ndarray, float]]:
        """(xyz, heading) of the active (or just finished) episode's trajectory, start first."""
        g = self.dataset.graph(self.env.states[0].episode.scan)
        return [(g.positions[g.index[vp]], heading) for vp, heading, _ in self.env.states[0].trajectory]

    def scene(self) -> SceneView:
        """The active episode's house for the visualisation topics (edges and room labels cached per scan)."""
        ep = self.active.episode
        g = self.dataset.graph(ep.scan)
        if ep.scan not in self._houses:
            self._houses[ep.scan] = ([(i, j) for i, nbrs in enumerate(g.neighbors) for j in nbrs if i < j],
                                     room_labels(self.dataset.connectivity_dir.parent / "scenes", ep.scan, g.index))
        edges, rooms = self._houses[ep.scan]
        reference = []
        if not self.active.free and ep.goal is not None:
            idx = [g.index[v] for v in ep.path]
            for k, i in enumerate(idx):  # each pose faces the next viewpoint (the last keeps the previous heading)
                a, b = (i, idx[k + 1]) if k + 1 < len(idx) else (idx[k - 1], i) if k else (i, i)
                heading = direction(g.positions[a], g.positions[b])[0] if a != b else ep.heading
                reference.append((g.positions[i], heading))
        goal = g.index[ep.goal] if not self.active.free and ep.goal is not None else None
        return SceneView(ep.scan, g.positions, edges, rooms, goal, reference)

    def finish(self, status: str, reason: str = "", critic_score: float = math.nan) -> EpisodeResult:
        """End the active episode with `status` ("stopped", "step_limit", "timeout", "refused", "superseded")
        and score it."""
        a = self.active
        st = self.env.states[0]
        vps = self.viewpoints()
        metrics = {k: math.nan for k in RESULT_METRICS}
        g = self.dataset.graph(a.episode.scan)
        idx = [g.index[v] for v in vps]
        metrics["path_length"] = path_length(idx, lambda i, j: float(g.distances[i, j]))
        metrics["steps"] = float(st.steps)
        if not a.free:
            metrics.update({k: float(v) for k, v in score_episode(a.episode, vps, self.dataset).as_dict().items()
                            if k in metrics})
            if status in ("timeout", "refused"):  # the navigator never finished: a failure whatever the position
                metrics["success"] = metrics["spl"] = metrics["sdtw"] = 0.0
        metrics["critic_score"] = critic_score
        self.last_position = (a.episode.scan, vps[-1], st.heading)
        res = EpisodeResult(a.serial, a.episode.instr_id, status, reason, vps, metrics)
        self.active = None
        return res

    def refusal_reason(self) -> str:
        """A refused result's reason, named by the code of the navigator's REFUSE move."""
        why = self.active.refusal if self.active is not None else None
        return (f"the navigator refused the episode's instruction: {why or 'no reason given'} "
                "(its status names the words)")

    def end_status(self) -> str:
        if self.active is not None and self.active.refusal is not None:
            return "refused"
        return "stopped" if self.active is not None and self.active.stopped else "step_limit"

    def results_entry(self, res: EpisodeResult) -> dict:
        """The episode in the R2R submission format (for offline evaluation of a DDS run)."""
        return {"instr_id": res.instr_id, "trajectory": [[v, 0.0, 0.0] for v in res.trajectory]}
