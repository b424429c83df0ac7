"""Speaker-Follower style beam search of the navigator over a pre-explored map, and its re-ranking.

For one instruction the navigator expands `beam_size` partial trajectories per step (by summed log
probability pi); trajectories that choose STOP are collected until `beam_size` have finished. The
finished ones are re-ranked by lambda * log p_critic(X | tau) + (1 - lambda) * log pi(tau | X); the
matching critic supplies log p_critic (in-process in the trainer, through the critic node's
`score_trajectory` service in the navigator node). Searching needs the features of viewpoints the
agent has not visited, so this is the R2R beam-search setting: the map is explored beforehand, and an
honest path length counts every viewpoint the search expands (`BeamSearchResult.expanded`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .beam_config import BeamConfig  # noqa: F401  (re-exported: the nodes and tests import it from here)
from .conventions import STOP
from .dataset import Episode
from .env import EpisodeState, PanoramicEnv
from .model import EncodedInstruction, Navigator
from .rollout import observation_tensors


@dataclass
class Hypothesis:
    node: int
    heading: float
    logp: float  # log pi(tau | X) so far
    state: tuple[torch.Tensor, ...]
    prev: torch.Tensor
    nodes: list[int]
    panos: list[torch.Tensor] = field(default_factory=list)  # per decision [1, 36, D + 128]
    acts: list[torch.Tensor] = field(default_factory=list)  # per decision [1, D + 128] (zeros for STOP)


@dataclass
class BeamSearchResult:
    episode: Episode
    finished: list[Hypothesis]
    expanded: list[int]  # graph index of every viewpoint the search reached, in expansion order

    def follower_log_probs(self) -> np.ndarray:
        return np.array([h.logp for h in self.finished])

    def critic_inputs(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Padded (panoramas [K, T, 36, F], actions [K, T, F], steps [K]) of the finished hypotheses."""
        steps = torch.tensor([len(h.panos) for h in self.finished])
        t_max = int(steps.max())
        pad = lambda xs: xs + [torch.zeros_like(xs[0])] * (t_max - len(xs))  # noqa: E731
        panos = torch.stack([torch.cat(pad(h.panos), 0) for h in self.finished])
        acts = torch.stack([torch.cat(pad(h.acts), 0) for h in self.finished])
        return panos, acts, steps

    def critic_items(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """Unpadded (panoramas [T, 36, F], actions [T, F], instruction) per finished hypothesis."""
        return [(torch.cat(h.panos, 0).cpu().numpy(), torch.cat(h.acts, 0).cpu().numpy(), self.episode.instruction)
                for h in self.finished]


def rerank(follower: np.ndarray, speaker: np.ndarray | None, speaker_weight: float) -> int:
    """Index of the best hypothesis; without critic scores, the follower's own ranking."""
    if speaker is None:
        return int(np.argmax(follower))
    return int(np.argmax(speaker_weight * np.asarray(speaker) + (1 - speaker_weight) * follower))


@torch.no_grad()
def beam_search(model: Navigator, env: PanoramicEnv, episode: Episode, instruction: EncodedInstruction,
                beam_size: int, device: torch.device) -> BeamSearchResult:
    """Search from `episode.start`; `instruction` is the encoded instruction (batch 1). Uses env.states."""
    g = env.dataset.graph(episode.scan)
    start = g.index[episode.start]
    live = [Hypothesis(start, episode.heading, 0.0, model.init_state(1, device),
                       torch.zeros(1, model.cfg.input_dim, device=device), [start])]
    finished: list[Hypothesis] = []
    expanded: list[int] = []
    for t in range(env.max_steps + 1):
        if not live or len(finished) >= beam_size:
            break
        states = []
        for h in live:
            st = EpisodeState(episode, h.node, h.heading, steps=t)
            st.trajectory.append((g.ids[h.node], h.heading, 0.0))
            states.append(st)
        env.states = states
        pano, cand, mask = observation_tensors(env.observe(), device)
        n = len(live)
        state = tuple(torch.cat(parts) for parts in zip(*(h.state for h in live)))
        prev = torch.cat([h.prev for h in live])
        logits, new_state = model.step(instruction.expand(n), pano, cand, mask, prev, state)
        logp = torch.log_softmax(logits, 1).cpu().numpy()
        if t == env.max_steps:  # the step limit: only STOP remains
            logp[:, 1:] = -np.inf
        options = [(live[i].logp + logp[i, k], i, k) for i in range(n) for k in range(logp.shape[1])
                   if np.isfinite(logp[i, k])]
        options.sort(key=lambda o: -o[0])
        new_live = []
        for score, i, k in options[:beam_size]:
            h = live[i]
            panos, acts = h.panos + [pano[i:i + 1]], h.acts + [cand[i:i + 1, k]]
            hs = tuple(s[i:i + 1] for s in new_state)
            if k == STOP:
                finished.append(Hypothesis(h.node, h.heading, float(score), hs, cand[i:i + 1, k], h.nodes, panos,
                                           acts))
                continue
            c = env.candidates(episode.scan, h.node)
            node = int(c.nodes[k - 1])
            expanded.append(node)
            new_live.append(Hypothesis(node, float(c.heading[k - 1]), float(score), hs, cand[i:i + 1, k],
                                       h.nodes + [node], panos, acts))
        live = new_live
    return BeamSearchResult(episode, finished or live, expanded)
