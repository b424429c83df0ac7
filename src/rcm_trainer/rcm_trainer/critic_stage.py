"""Stage 1: pre-train the matching critic (speaker) on ground-truth (instruction, path) pairs with
teacher forcing; early stopping on validation perplexity; the result is frozen for the later stages.
Also owns the ground-truth trajectory features the critic reads and the critic's batched scoring.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rcm_core.conventions import EVAL_CHUNK, STOP
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.env import PanoramicEnv
from rcm_core.rollout import observation_tensors

from .context import Context, batches, fit


def teacher_trajectories(env: PanoramicEnv, episodes: list[Episode], device: torch.device
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Critic inputs of the reference paths: follow the teacher, record each panorama and the action
    taken there (the chosen candidate's feature; zeros for the final STOP)."""
    obs = env.reset(episodes)
    panos, acts, active = [], [], []
    while not env.all_done:
        pano, cand, _ = observation_tensors(obs, device)
        a = np.where(obs.done, STOP, obs.teacher)
        panos.append(pano)
        acts.append(cand[torch.arange(len(episodes)), torch.from_numpy(a).to(device)])
        active.append(~obs.done)
        obs = env.step(a)
    steps = torch.from_numpy(np.stack(active).sum(0)).long()
    return torch.stack(panos, 1), torch.stack(acts, 1), steps


def token_batch(ctx: Context, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    tokens, lengths = ctx.vocab.batch(texts)
    return torch.from_numpy(tokens).to(ctx.device), torch.from_numpy(lengths)


@torch.no_grad()
def critic_scores(ctx: Context, critic: MatchingCritic, inputs: tuple[torch.Tensor, ...],
                  texts: list[str]) -> torch.Tensor:
    """R_intr of each (trajectory, instruction): [B] in [0, 1]."""
    was = critic.training
    critic.eval()
    tokens, lengths = token_batch(ctx, texts)
    with ctx.autocast():
        out = critic.intrinsic_reward(*inputs, tokens, lengths)
    critic.train(was)
    return out


@torch.no_grad()
def critic_perplexity(ctx: Context, critic: MatchingCritic, episodes: list[Episode]) -> dict:
    critic.eval()
    nll, count = 0.0, 0
    for i in range(0, len(episodes), EVAL_CHUNK):
        chunk = episodes[i:i + EVAL_CHUNK]
        tokens, lengths = token_batch(ctx, [e.instruction for e in chunk])
        with ctx.autocast():
            logp = critic.token_log_probs(*teacher_trajectories(ctx.env, chunk, ctx.device), tokens, lengths)
        nll -= float(logp.sum())
        count += int(lengths.sum())
    critic.train()
    return {"perplexity": math.exp(nll / max(count, 1))}


def pretrain_critic(ctx: Context, stage: str = "critic") -> tuple[MatchingCritic, dict]:
    cfg = ctx.cfg.critic
    critic = ctx.new_critic()
    train = ctx.dataset.splits["train"]
    it = batches(train, ctx.cfg.common.batch_size, ctx.rng(stage))

    def step(_: int) -> tuple[torch.Tensor, dict]:
        batch = next(it)
        tokens, lengths = token_batch(ctx, [e.instruction for e in batch])
        with ctx.autocast():
            return critic.loss(*teacher_trajectories(ctx.env, batch, ctx.device), tokens, lengths), {}

    val = ctx.dataset.splits["val_seen"]
    result = fit(ctx, stage, critic, cfg.lr, cfg.iterations, cfg.patience, step,
                 lambda: critic_perplexity(ctx, critic, val), "perplexity", higher_is_better=False)
    for p in critic.parameters():
        p.requires_grad_(False)  # frozen from here on
    critic.eval()
    return critic, {"val_seen_perplexity": result.best_score, "iterations": result.iterations,
                    "seconds": result.seconds}
