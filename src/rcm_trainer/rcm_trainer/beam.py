"""Speaker-Follower style beam search with matching-critic re-ranking (the "+ beam search" row).

For one instruction the navigator expands `beam_size` partial trajectories per step (by summed log
probability); trajectories that choose STOP are collected until `beam_size` have finished. The
finished ones are re-ranked by lambda * log p_critic(X | tau) + (1 - lambda) * log pi(tau | X).
Path length is reported honestly, as the paper's table does: a physical agent must visit every
viewpoint the search expands, so the submitted trajectory walks (along shortest paths) to each
expanded viewpoint in expansion order, then to the chosen trajectory's end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from rcm_critic_node.speaker import MatchingCritic
from rcm_navigator_node.agent import observation_tensors
from rcm_navigator_node.model import Navigator
from rcm_sim_node.dataset import Episode
from rcm_sim_node.env import STOP, EpisodeState

from .context import Context
from .critic_stage import token_batch


@dataclass
class Beam:
    node: int
    heading: float
    logp: float
    state: tuple[torch.Tensor, torch.Tensor]
    prev: torch.Tensor
    nodes: list[int]
    panos: list[torch.Tensor]
    acts: list[torch.Tensor]


@torch.no_grad()
def beam_search_episode(ctx: Context, model: Navigator, critic: MatchingCritic, episode: Episode,
                        beam_size: int, speaker_weight: float) -> dict:
    env, g = ctx.env, ctx.dataset.graph(episode.scan)
    words, wmask = model.encode(*[torch.from_numpy(x).to(ctx.device) if i == 0 else torch.from_numpy(x)
                                  for i, x in enumerate(ctx.vocab.batch([episode.instruction]))])
    start = g.index[episode.start]
    h0 = model.init_state(1, ctx.device)
    live = [Beam(start, episode.heading, 0.0, h0, torch.zeros(1, model.cfg.input_dim, device=ctx.device),
                 [start], [], [])]
    finished: list[Beam] = []
    visits: list[int] = []  # expansion order: every viewpoint the search reaches
    for t in range(env.max_steps + 1):
        if not live or len(finished) >= beam_size:
            break
        states = []
        for b in live:
            st = EpisodeState(episode, b.node, b.heading, steps=t)
            st.trajectory.append((g.ids[b.node], b.heading, 0.0))
            states.append(st)
        env.states = states
        obs = env.observe()
        pano, cand, mask = observation_tensors(obs, ctx.device)
        n = len(live)
        state = (torch.cat([b.state[0] for b in live]), torch.cat([b.state[1] for b in live]))
        prev = torch.cat([b.prev for b in live])
        logits, new_state = model.step(words.expand(n, -1, -1), wmask.expand(n, -1), pano, cand, mask, prev, state)
        logp = torch.log_softmax(logits, 1).cpu().numpy()
        if t == env.max_steps:  # the step limit: only STOP remains
            logp[:, 1:] = -np.inf
        options = [(live[i].logp + logp[i, k], i, k) for i in range(n) for k in range(logp.shape[1])
                   if np.isfinite(logp[i, k])]
        options.sort(key=lambda o: -o[0])
        new_live = []
        for score, i, k in options[:beam_size]:
            b = live[i]
            panos, acts = b.panos + [pano[i:i + 1]], b.acts + [cand[i:i + 1, k]]
            hs = (new_state[0][i:i + 1], new_state[1][i:i + 1])
            if k == STOP:
                finished.append(Beam(b.node, b.heading, score, hs, cand[i:i + 1, k], b.nodes, panos, acts))
                continue
            c = env.candidates(episode.scan, b.node)
            node = int(c.nodes[k - 1])
            visits.append(node)
            new_live.append(Beam(node, float(c.heading[k - 1]), score, hs, cand[i:i + 1, k], b.nodes + [node],
                                 panos, acts))
        live = new_live
    if not finished:
        finished = live
    tokens, lengths = token_batch(ctx, [episode.instruction] * len(finished))
    steps = torch.tensor([len(b.panos) for b in finished])
    t_max = int(steps.max())
    pad = lambda xs, like: xs + [torch.zeros_like(like)] * (t_max - len(xs))  # noqa: E731
    panos = torch.stack([torch.cat(pad(b.panos, b.panos[0]), 0) for b in finished])
    acts = torch.stack([torch.cat(pad(b.acts, b.acts[0]), 0) for b in finished])
    speaker = critic.token_log_probs(panos, acts, steps, tokens, lengths).sum(1).cpu().numpy()
    follower = np.array([b.logp for b in finished])
    best = finished[int(np.argmax(speaker_weight * speaker + (1 - speaker_weight) * follower))]
    walk = [start]
    for target in visits + [best.node]:
        walk += g.shortest_path(walk[-1], target)[1:]
    return {"instr_id": episode.instr_id, "trajectory": [[g.ids[v], 0.0, 0.0] for v in walk],
            "chosen_path": [g.ids[v] for v in best.nodes]}


def beam_search(ctx: Context, model: Navigator, critic: MatchingCritic, episodes: list[Episode]) -> list[dict]:
    model.eval()
    cfg = ctx.cfg.inference
    return [beam_search_episode(ctx, model, critic, e, cfg.beam_size, cfg.speaker_weight) for e in episodes]
