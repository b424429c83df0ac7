"""Stage 5: Self-Supervised Imitation Learning.

Exploration: for each instruction of the exploration split, sample `samples` (10) trajectories with
the current policy, score each with the frozen matching critic, and keep
argmax_tau V_beta(X, tau) in a replay buffer. With `sil.speaker_weight` lambda < 1 (a deviation;
1 = the paper) the kept trajectory is instead the one beam search would re-rank first,
argmax lambda log p_critic(X | tau) + (1 - lambda) log pi(tau | X), with the same `rerank`;
with `sil.temperature` T != 1 (a deviation) the samples are drawn from softmax(logits / T).
The exploration sees only what an agent without demonstrations has: the scan, the start viewpoint,
the initial heading and the instruction. Episodes are stripped of their paths and goals before
they reach the environment (`goal_free`).
Fine-tuning: L_sil = -R_intr log pi(a^_t | s_t) on the stored actions (lr 1e-5).
With `sil.rounds` R > 1 (a deviation; 1 = one exploration, as the pipeline always ran) exploration and
fine-tuning alternate R times: each round explores with the policy the last round left, and the buffer
keeps per instruction the trajectory with the best R_intr found in any round (self-imitation's
best-so-far buffer), so later rounds imitate walks at least as well matched as the first round's.
SIL (train) explores `explore_limit` train instructions and stops early on the selection split; SIL
(unseen) explores val_unseen or test instructions (all of them by default) and runs a fixed number of
iterations, `unseen_passes` passes over its buffer, since model selection on the explored split would
read its goals.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
import torch
from rcm_core.beam_search import rerank
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.model import Navigator
from rcm_core.panorama_keys import PanoramaKeyCache
from rcm_core.rollout import NavigatorAgent, Rollout

from .context import Context, FitResult, batches, fit
from .critic_stage import critic_scores
from .supervised import selection_score

ROUND_SEED_STEP = 1000  # each round's exploration draws from seed + k * this


@dataclass(frozen=True)
class BufferEntry:
    episode: Episode  # goal-free
    actions: tuple[int, ...]
    score: float  # R_intr of the kept trajectory


def goal_free(e: Episode) -> Episode:
    return replace(e, path=(e.start,))


def sampled_and_scored(ctx: Context, agent: NavigatorAgent, critic: MatchingCritic, episodes: list[Episode],
                       samples: int, generator: torch.Generator, per_batch: int, temperature: float = 1.0,
                       key_cache: PanoramaKeyCache | None = None
                       ) -> Iterator[tuple[list[Episode], Rollout, np.ndarray]]:
    """SIL's exploration walk: each episode `samples` times in a row, sampled from the policy (at
    `temperature`) in chunks of `per_batch` episodes (a multiple of `samples`): (chunk, its rollout,
    R_intr of each trajectory). `key_cache`: the panorama keys of the states met, over all chunks (the
    navigator in evaluation mode; an instruction's samples share their start and most of their walks)."""
    repeated = [e for e in episodes for _ in range(samples)]
    for i in range(0, len(repeated), per_batch):
        chunk = repeated[i:i + per_batch]
        ro = agent.rollout(ctx.env, chunk, "sample", generator=generator, record_critic=True,
                           temperature=temperature, key_cache=key_cache)
        yield chunk, ro, critic_scores(ctx, critic, ro.critic_inputs(), [e.instruction for e in chunk]).cpu().numpy()


def picks(words: np.ndarray, ro: Rollout, r_intr: np.ndarray, samples: int, speaker_weight: float) -> np.ndarray:
    """For each group of `samples` consecutive trajectories of one instruction, the index (within the
    group) of the one kept: `rerank` of log p_critic(X | tau) = |X| log R_intr (|X| = `words`, the
    instruction's token counts) against log pi(tau | X), the summed log-probabilities of the actions."""
    speaker = np.maximum(words, 1) * np.log(np.maximum(np.asarray(r_intr, np.float64), 1e-300))
    follower = (torch.stack(ro.log_prob).float() * ro.active_mask()).sum(0).cpu().numpy()
    return np.array([rerank(follower[i:i + samples], speaker[i:i + samples], speaker_weight)
                     for i in range(0, len(speaker), samples)], dtype=np.int64)


def instruction_lengths(ctx: Context, episodes: list[Episode]) -> np.ndarray:
    """|X|: the token count of each episode's instruction as the critic scores it."""
    return ctx.vocab.batch([e.instruction for e in episodes])[1]


@torch.no_grad()
def explore(ctx: Context, model: Navigator, critic: MatchingCritic, episodes: list[Episode], samples: int,
            seed: int, speaker_weight: float = 1.0, temperature: float = 1.0) -> dict[str, BufferEntry]:
    agent = ctx.agent(model)
    free = [goal_free(e) for e in episodes]
    gen = torch.Generator().manual_seed(seed)
    model.eval()  # sampling from the policy itself, without dropout noise
    buffer: dict[str, BufferEntry] = {}
    per_batch = max(1, ctx.cfg.common.batch_size // samples) * samples
    cache = PanoramaKeyCache(model)
    for chunk, ro, scores in sampled_and_scored(ctx, agent, critic, free, samples, gen, per_batch, temperature,
                                                cache):
        acts = ro.action_sequences()
        for g, k in enumerate(picks(instruction_lengths(ctx, chunk), ro, scores, samples, speaker_weight)):
            i = g * samples + int(k)  # an instruction's samples are consecutive within one chunk
            buffer[chunk[i].instr_id] = BufferEntry(chunk[i], tuple(acts[i]), float(scores[i]))
    model.train()
    return buffer


def sil_loss(agent: NavigatorAgent, ctx: Context, batch: list[BufferEntry]) -> torch.Tensor:
    ro = agent.rollout(ctx.env, [b.episode for b in batch], "replay", replay=[list(b.actions) for b in batch])
    mask = ro.active_mask().to(ctx.device)
    weight = torch.tensor([b.score for b in batch], device=ctx.device)[None, :]
    return (torch.stack(ro.target_nll) * mask * weight).sum() / len(batch)


def merge(buffer: dict[str, BufferEntry], found: dict[str, BufferEntry]) -> dict[str, BufferEntry]:
    """Per instruction, the entry with the higher R_intr of the two buffers (the earlier one on ties)."""
    out = dict(buffer)
    for key, entry in found.items():
        if key not in out or entry.score > out[key].score:
            out[key] = entry
    return out


def train_sil(ctx: Context, model: Navigator, critic: MatchingCritic, stage: str, split: str) -> tuple[FitResult, dict]:
    cfg = ctx.cfg.sil
    episodes = ctx.dataset.splits[split]
    unseen = split != "train"
    n = cfg.explored(unseen, len(episodes))
    if n < len(episodes):
        pick = ctx.rng(stage).choice(len(episodes), n, replace=False)
        episodes = [episodes[int(i)] for i in sorted(pick)]
    buffer: dict[str, BufferEntry] = {}
    results: list[FitResult] = []
    info: dict = {}
    for k in range(cfg.rounds):
        name = stage if k == 0 else f"{stage}_round{k + 1}"  # one fit state file per round
        found = explore(ctx, model, critic, episodes, cfg.samples, ctx.cfg.common.seed + ROUND_SEED_STEP * k,
                        cfg.speaker_weight, cfg.temperature)
        replaced = sum(1 for key, e in found.items() if key in buffer and e.score > buffer[key].score)
        buffer = merge(buffer, found)
        entries = list(buffer.values())
        scores = np.array([b.score for b in entries])
        batch = min(ctx.cfg.common.batch_size, len(entries))
        iterations = cfg.fit_iterations(unseen, len(entries), ctx.cfg.common.batch_size)
        info = {"explored": len(entries), "mean_best_r_intr": float(scores.mean()) if len(scores) else 0.0,
                "rounds": cfg.rounds, "round": k + 1, "replaced": replaced, "iterations": iterations}
        ctx.log(stage, {"stage": stage, **info})
        agent = ctx.agent(model)
        it = batches(entries, batch, ctx.rng(name + "/batches"))
        results.append(fit(ctx, name, model, cfg.lr, iterations, cfg.patience,
                           lambda _, agent=agent, it=it: (sil_loss(agent, ctx, next(it)), {}),
                           None if unseen else (lambda: selection_score(ctx, model)), "spl",
                           weight_decay=cfg.weight_decay, streams={"batches": it}))
    last = results[-1]
    if len(results) == 1:
        return last, info
    return FitResult(last.best_score, last.best_iteration, sum(r.iterations for r in results),
                     sum(r.seconds for r in results), [h for r in results for h in r.history],
                     sum(r.resumed_seconds for r in results)), info
