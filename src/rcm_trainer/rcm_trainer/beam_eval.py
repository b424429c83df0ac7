"""The "+ beam search" row: the navigator's beam search (rcm_core.beam_search) re-ranked by the
matching critic in-process, with the path length reported honestly, as the paper's table does: a
physical agent must visit every viewpoint the search expands, so the submitted trajectory walks (along
shortest paths) to each expanded viewpoint in expansion order, then to the chosen trajectory's end.
"""

from __future__ import annotations

import torch
from rcm_core.beam_search import beam_search as search
from rcm_core.beam_search import rerank
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.model import Navigator

from .context import Context
from .critic_stage import token_batch


@torch.no_grad()
def beam_search_episode(ctx: Context, model: Navigator, critic: MatchingCritic, episode: Episode,
                        beam_size: int, speaker_weight: float) -> dict:
    g = ctx.dataset.graph(episode.scan)
    tokens, lengths = token_batch(ctx, [episode.instruction])
    result = search(model, ctx.env, episode, model.encode(tokens, lengths), beam_size, ctx.device)
    tokens, lengths = token_batch(ctx, [episode.instruction] * len(result.finished))
    panos, acts, steps = result.critic_inputs()
    speaker = critic.instruction_log_prob(panos, acts, steps, tokens, lengths).cpu().numpy()
    best = result.finished[rerank(result.follower_log_probs(), speaker, speaker_weight)]
    walk = [g.index[episode.start]]
    for target in result.expanded + [best.node]:
        walk += g.shortest_path(walk[-1], target)[1:]
    return {"instr_id": episode.instr_id, "trajectory": [[g.ids[v], 0.0, 0.0] for v in walk],
            "chosen_path": [g.ids[v] for v in best.nodes]}


def beam_search(ctx: Context, model: Navigator, critic: MatchingCritic, episodes: list[Episode]) -> list[dict]:
    model.eval()
    critic.eval()  # a caller's critic may be in training mode: dropout would blur the re-ranking
    cfg = ctx.cfg.inference
    return [beam_search_episode(ctx, model, critic, e, cfg.beam_size, cfg.speaker_weight) for e in episodes]
