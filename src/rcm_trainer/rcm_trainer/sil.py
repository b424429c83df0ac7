"""Stage 5: Self-Supervised Imitation Learning.

Exploration: for each instruction of the exploration split, sample `samples` (10) trajectories with
the current policy, score each with the frozen matching critic, and keep
argmax_tau V_beta(X, tau) in a replay buffer. The exploration sees only what an agent without
demonstrations has: the scan, the start viewpoint, the initial heading and the instruction. Episodes
are stripped of their paths and goals before they reach the environment (`goal_free`).
Fine-tuning: L_sil = -R_intr log pi(a^_t | s_t) on the stored actions (lr 1e-5).
SIL (train) explores train instructions and stops early on the selection split; SIL (unseen) explores
val_unseen or test instructions and runs a fixed number of iterations, since model selection on the
explored split would read its goals.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.model import Navigator
from rcm_core.rollout import NavigatorAgent, Rollout

from .context import Context, FitResult, batches, fit
from .critic_stage import critic_scores
from .supervised import selection_score


@dataclass(frozen=True)
class BufferEntry:
    episode: Episode  # goal-free
    actions: tuple[int, ...]
    score: float  # R_intr of the kept trajectory


def goal_free(e: Episode) -> Episode:
    return Episode(e.instr_id, e.path_id, e.scan, (e.start,), e.heading, e.instruction)


def sampled_and_scored(ctx: Context, agent: NavigatorAgent, critic: MatchingCritic, episodes: list[Episode],
                       samples: int, generator: torch.Generator, per_batch: int
                       ) -> Iterator[tuple[list[Episode], Rollout, np.ndarray]]:
    """SIL's exploration walk: each episode `samples` times in a row, sampled from the policy in chunks
    of `per_batch` episodes (a multiple of `samples`): (chunk, its rollout, R_intr of each trajectory)."""
    repeated = [e for e in episodes for _ in range(samples)]
    for i in range(0, len(repeated), per_batch):
        chunk = repeated[i:i + per_batch]
        ro = agent.rollout(ctx.env, chunk, "sample", generator=generator, record_critic=True)
        yield chunk, ro, critic_scores(ctx, critic, ro.critic_inputs(), [e.instruction for e in chunk]).cpu().numpy()


@torch.no_grad()
def explore(ctx: Context, model: Navigator, critic: MatchingCritic, episodes: list[Episode], samples: int,
            seed: int) -> dict[str, BufferEntry]:
    agent = ctx.agent(model)
    free = [goal_free(e) for e in episodes]
    gen = torch.Generator().manual_seed(seed)
    model.eval()  # sampling from the policy itself, without dropout noise
    buffer: dict[str, BufferEntry] = {}
    per_batch = max(1, ctx.cfg.common.batch_size // samples) * samples
    for chunk, ro, scores in sampled_and_scored(ctx, agent, critic, free, samples, gen, per_batch):
        for e, acts, s in zip(chunk, ro.action_sequences(), scores):
            if e.instr_id not in buffer or s > buffer[e.instr_id].score:
                buffer[e.instr_id] = BufferEntry(e, tuple(acts), float(s))
    model.train()
    return buffer


def sil_loss(agent: NavigatorAgent, ctx: Context, batch: list[BufferEntry]) -> torch.Tensor:
    ro = agent.rollout(ctx.env, [b.episode for b in batch], "replay", replay=[list(b.actions) for b in batch])
    mask = ro.active_mask().to(ctx.device)
    weight = torch.tensor([b.score for b in batch], device=ctx.device)[None, :]
    return (torch.stack(ro.target_nll) * mask * weight).sum() / len(batch)


def train_sil(ctx: Context, model: Navigator, critic: MatchingCritic, stage: str, split: str) -> tuple[FitResult, dict]:
    cfg = ctx.cfg.sil
    episodes = ctx.dataset.splits[split]
    if cfg.explore_limit and len(episodes) > cfg.explore_limit:
        pick = ctx.rng(stage).choice(len(episodes), cfg.explore_limit, replace=False)
        episodes = [episodes[int(i)] for i in sorted(pick)]
    buffer = explore(ctx, model, critic, episodes, cfg.samples, ctx.cfg.common.seed)
    entries = list(buffer.values())
    scores = np.array([b.score for b in entries])
    info = {"explored": len(entries), "mean_best_r_intr": float(scores.mean()) if len(scores) else 0.0}
    ctx.log(stage, {"stage": stage, **info})
    agent = ctx.agent(model)
    it = batches(entries, min(ctx.cfg.common.batch_size, len(entries)), ctx.rng(stage + "/batches"))
    unseen = split != "train"
    result = fit(ctx, stage, model, cfg.lr, cfg.iterations, cfg.patience,
                 lambda _: (sil_loss(agent, ctx, next(it)), {}),
                 None if unseen else (lambda: selection_score(ctx, model)), "spl", weight_decay=cfg.weight_decay)
    return result, info
