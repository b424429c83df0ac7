"""Stage 1: pre-train the matching critic (speaker) on ground-truth (instruction, path) pairs with
teacher forcing; early stopping on validation perplexity; the result is frozen for the later stages.
Also owns the ground-truth trajectory features the critic reads and the critic's batched scoring.

`critic.contrast_weight` > 0 adds a measured deviation (docs/experiments.md, "World v3, seeds 0 and 1"): besides the
speaker's likelihood, each instruction's reference path must out-score `critic.negatives` near-miss
paths from the same start (ending more than the success radius from the goal, near the path: where a
navigator's failures end) under -log softmax over the paths' log p(X | tau). R_intr stays the paper's
p(X | tau) ** (1 / |X|); only what the speaker is trained to prefer changes.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
from rcm_core.conventions import EVAL_CHUNK, STOP, SUCCESS_DISTANCE
from rcm_core.critic import MatchingCritic, token_nll
from rcm_core.dataset import Episode
from rcm_core.env import PanoramicEnv
from rcm_core.env_dropout import drop_environment
from rcm_core.rollout import observation_tensors

from . import stage_log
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


def near_miss(ctx: Context, episode: Episode, rng: np.random.Generator) -> Episode:
    """The episode's instruction on a path from its start that fails: half of the time one of the
    reference path's own viewpoints more than the success radius before the goal (stopping early),
    else a viewpoint 3-8 m from the goal (a wrong turn or an overshoot near it); any failing viewpoint
    when neither exists. The teacher walks the shortest path there."""
    g = ctx.dataset.graph(episode.scan)
    goal = g.index[episode.goal]
    dist = g.distances[goal]
    early = [g.index[v] for v in episode.path[:-1] if dist[g.index[v]] > SUCCESS_DISTANCE]
    near = np.flatnonzero((dist > SUCCESS_DISTANCE) & (dist <= SUCCESS_DISTANCE + 5.0))
    pool = early if early and (rng.random() < 0.5 or len(near) == 0) else near.tolist()
    if not pool:
        pool = np.flatnonzero((dist > SUCCESS_DISTANCE) & np.isfinite(dist)).tolist() or [g.index[episode.start]]
    end = g.ids[int(pool[int(rng.integers(len(pool)))])]
    return dataclasses.replace(episode, path=(episode.start, end))


def contrast_loss(ctx: Context, critic: MatchingCritic, batch: list[Episode], tokens: torch.Tensor,
                  lengths: torch.Tensor, positive_logp: torch.Tensor, rng: np.random.Generator,
                  negatives: int) -> torch.Tensor:
    """-log softmax of the reference path's log p(X | tau) against `negatives` near misses per instruction."""
    scores = [positive_logp]
    for _ in range(negatives):
        wrong = [near_miss(ctx, e, rng) for e in batch]
        scores.append(critic.instruction_log_prob(*teacher_trajectories(ctx.env, wrong, ctx.device), tokens,
                                                  lengths).float())
    return -torch.log_softmax(torch.stack(scores, 1), 1)[:, 0].mean()


def critic_info_from_log(path: Path) -> dict | None:
    """What `pretrain_critic` returns about a finished run, read back from its stage log (for a critic
    whose checkpoint predates storing it): the best validation perplexity and the iterations run.
    None when the log is missing or holds no evaluation (e.g. a critic copied in from elsewhere)."""
    best, last = math.inf, 0
    for rec in stage_log.read(path):
        if rec.get("stage") != "critic":
            continue
        last = max(last, int(rec.get("iteration", 0)))
        ppl = rec.get("val_perplexity")
        if isinstance(ppl, (int, float)):
            best = min(best, float(ppl))
    return {"val_seen_perplexity": best, "iterations": last} if math.isfinite(best) else None


@torch.no_grad()
def critic_perplexity(ctx: Context, critic: MatchingCritic, episodes: list[Episode]) -> dict:
    """Validation perplexity, and `near_miss_win`: the share of instructions whose reference path
    out-scores a near miss (fixed draws) under log p(X | tau)."""
    critic.eval()
    nll, count, wins = 0.0, 0, 0
    rng = np.random.default_rng(12345)
    for i in range(0, len(episodes), EVAL_CHUNK):
        chunk = episodes[i:i + EVAL_CHUNK]
        tokens, lengths = token_batch(ctx, [e.instruction for e in chunk])
        with ctx.autocast():
            logp = critic.token_log_probs(*teacher_trajectories(ctx.env, chunk, ctx.device), tokens, lengths)
            wrong = [near_miss(ctx, e, rng) for e in chunk]
            neg = critic.instruction_log_prob(*teacher_trajectories(ctx.env, wrong, ctx.device), tokens, lengths)
        nll -= float(logp.sum())
        count += int(lengths.sum())
        wins += int((logp.float().sum(1) > neg.float()).sum())
    critic.train()
    return {"perplexity": math.exp(nll / max(count, 1)), "near_miss_win": wins / max(len(episodes), 1)}


def pretrain_critic(ctx: Context, stage: str = "critic", init: MatchingCritic | None = None
                    ) -> tuple[MatchingCritic, dict]:
    """Train the critic (from `init` when given: fine-tuning a pre-trained speaker, whose own
    architecture and dropout then hold; the critic stage's lr, schedule and losses apply). Early
    stopping keeps the best `critic.select` on `critic.select_split`."""
    cfg = ctx.cfg.critic
    critic = init if init is not None else ctx.new_critic()
    for p in critic.parameters():
        p.requires_grad_(True)
    train = ctx.dataset.splits["train"]
    it = batches(train, ctx.cfg.common.batch_size, ctx.rng(stage))
    neg_rng = ctx.rng(stage + "/negatives")
    env_rng = ctx.rng(stage + "/env_dropout")

    def step(_: int) -> tuple[torch.Tensor, dict]:
        batch = next(it)
        tokens, lengths = token_batch(ctx, [e.instruction for e in batch])
        panoramas, actions, steps = teacher_trajectories(ctx.env, batch, ctx.device)
        panoramas, actions = drop_environment(panoramas, actions, ctx.dataset.feature_dim, cfg.env_dropout, env_rng)
        with ctx.autocast():
            logp = critic.token_log_probs(panoramas, actions, steps, tokens, lengths)
            nll = token_nll(logp, lengths)
            if cfg.contrast_weight <= 0:
                return nll, {}
            contrast = contrast_loss(ctx, critic, batch, tokens, lengths, logp.float().sum(1), neg_rng,
                                     cfg.negatives)
        return nll + cfg.contrast_weight * contrast, {"nll": float(nll.detach()), "contrast": float(contrast.detach())}

    val = ctx.dataset.splits[cfg.select_split]
    by_perplexity = cfg.select == "perplexity"
    result = fit(ctx, stage, critic, cfg.lr, cfg.iterations, cfg.patience, step,
                 lambda: critic_perplexity(ctx, critic, val), cfg.select, higher_is_better=not by_perplexity,
                 weight_decay=cfg.weight_decay, streams={"batches": it, "negatives": neg_rng, "env_dropout": env_rng})
    for p in critic.parameters():
        p.requires_grad_(False)  # frozen from here on
    critic.eval()
    info = {"iterations": result.iterations, "seconds": result.seconds, "resumed_seconds": result.resumed_seconds}
    if by_perplexity:
        return critic, {f"{cfg.select_split}_perplexity": result.best_score, **info}
    kept = next(r for r in result.history if r.get("iteration") == result.best_iteration and "val_perplexity" in r)
    return critic, {f"{cfg.select_split}_perplexity": kept["val_perplexity"],
                    f"{cfg.select_split}_near_miss_win": result.best_score, "kept_iteration": result.best_iteration,
                    **info}
