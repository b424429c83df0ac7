"""The attention keys of the panoramas an evaluation sees, computed once per view.

A navigator's history and visual attentions project every view of the panorama at every decision
(`Navigator.panorama_keys`: two [36, D+128] x [D+128, A] products a decision, the largest matmuls of a
greedy rollout). Those keys depend on the view alone: the viewpoint's image features and the
orientation of each view relative to the agent. While the weights are fixed and nothing is dropped
out, a state met again has the same keys, and a greedy evaluation of a split meets each state 3-4
times (three instructions per path, all starting at the same state, and walks that overlap). The
cache keys a state by (feature row, heading, elevation) and computes only the states it has not met.
A matmul's output rows do not depend on which other rows share the call (checked for the trainer's
shapes in fp32 and bf16; tests/test_panorama_keys.py compares the rollouts, and bench/bench_eval.py
fails if the cached ones walk differently), so the decisions are the ones the uncached rollout makes.
"""

from __future__ import annotations

import numpy as np
import torch

from .model import Navigator, PanoramaKeys

MAX_STATES = 16384  # states held before the cache starts over (bf16 at A = 256: 37 KB a state, about 600 MB)
FIRST_CAPACITY = 8192  # rows allocated at the first store (R2R's val_unseen meets about 4000 states)


class PanoramaKeyCache:
    """Keys by state for one navigator whose weights do not change while the cache lives (one
    evaluation); `keys(...)` gathers a batch's, computing those it has not seen."""

    def __init__(self, policy: Navigator, max_states: int = MAX_STATES) -> None:
        if policy.training:
            raise ValueError("panorama keys are cached in evaluation mode only (training drops views out)")
        self.policy, self.max_states = policy, max_states
        self.slots: dict[tuple[int, float, float], int] = {}
        self.table: np.ndarray | None = None  # the feature table whose rows key the states held
        self.history: torch.Tensor | None = None  # [capacity, 36, A_h]
        self.visual: torch.Tensor | None = None
        self.computed = 0  # states whose keys were computed (hits = lookups - computed)
        self.lookups = 0

    def __len__(self) -> int:
        return len(self.slots)

    def keys(self, table: np.ndarray, rows: np.ndarray, heading: np.ndarray, elevation: np.ndarray,
             pano: torch.Tensor) -> PanoramaKeys:
        """The keys [B, 36, A] of B states: the feature table their panoramas are rows of, the rows [B],
        headings and elevations [B] (radians) and their panoramas [B, 36, D+128] (read only for states
        not yet cached). Another table than the one the held states came from starts the cache over."""
        states = list(zip(rows.tolist(), heading.tolist(), elevation.tolist()))
        if table is not self.table or len(self.slots) + len(states) > self.max_states:
            self.slots, self.history, self.visual = {}, None, None  # another world's rows, or bounded
            self.table = table
        new: dict[tuple[int, float, float], int] = {}
        first = []  # batch index of each state's first occurrence among the new ones
        for i, s in enumerate(states):
            if s not in self.slots and s not in new:
                new[s] = len(self.slots) + len(new)
                first.append(i)
        if first:
            index = torch.tensor(first, dtype=torch.long, device=pano.device)
            fresh = self.policy.panorama_keys(pano.index_select(0, index)[:, None])
            self._store(fresh.history[:, 0], fresh.visual[:, 0] if fresh.visual is not None else None)
            self.slots.update(new)
        self.computed += len(first)
        self.lookups += len(states)
        slot = torch.tensor([self.slots[s] for s in states], dtype=torch.long, device=pano.device)
        visual = None if self.visual is None else self.visual.index_select(0, slot)
        return PanoramaKeys(self.history.index_select(0, slot), visual)

    def _store(self, history: torch.Tensor, visual: torch.Tensor | None) -> None:
        start, n = len(self.slots), len(history)
        if self.history is None or start + n > len(self.history):
            capacity = max(start + n, min(self.max_states, max(2 * (start + n), FIRST_CAPACITY)))
            self.history = _grown(self.history, start, capacity, history)
            self.visual = None if visual is None else _grown(self.visual, start, capacity, visual)
        self.history[start:start + n] = history
        if visual is not None:
            self.visual[start:start + n] = visual


def _grown(old: torch.Tensor | None, used: int, capacity: int, like: torch.Tensor) -> torch.Tensor:
    """A buffer of `capacity` rows shaped like `like`'s, holding the first `used` rows of `old`."""
    buf = torch.empty(capacity, *like.shape[1:], dtype=like.dtype, device=like.device)
    if old is not None and used:
        buf[:used] = old[:used]
    return buf
