"""Stage 2: speaker data augmentation as RCM used it (from Speaker-Follower): sample extra shortest
paths in the train houses, let the pre-trained critic speak an instruction for each, and add the
pairs to the supervised training data. Switch: `augment.enabled`.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from rcm_core.conventions import EVAL_CHUNK
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.vocabulary import EOS, MAX_INSTRUCTION_TOKENS
from rcm_world.generate import PathLimits, sample_paths

from .context import Context
from .critic_stage import teacher_trajectories


def augmented_episodes(ctx: Context, critic: MatchingCritic, stage: str = "augment") -> list[Episode]:
    cfg = ctx.cfg.augment
    if not cfg.enabled:
        return []
    rng = ctx.rng(stage)
    ds = ctx.dataset
    used: dict[str, set[tuple[int, int]]] = {}
    for e in ds.splits["train"] + ds.splits["val_seen"]:
        g = ds.graph(e.scan)
        used.setdefault(e.scan, set()).add((g.index[e.start], g.index[e.goal]))
    episodes = []
    for scan in sorted(used):
        g = ds.graph(scan)
        for path, _ in sample_paths(g, rng, cfg.paths_per_house, PathLimits(), used[scan]):
            k = len(episodes)
            episodes.append(Episode(f"aug{k}_0", -1 - k, scan, tuple(g.ids[i] for i in path),
                                    float(rng.uniform(0, 6.283185307179586)), ""))
    gen = torch.Generator().manual_seed(ctx.cfg.common.seed)
    was = critic.training
    critic.eval()  # a speaker in training mode would speak through dropout
    out = []
    for i in range(0, len(episodes), EVAL_CHUNK):
        chunk = episodes[i:i + EVAL_CHUNK]
        with ctx.autocast():
            ids = critic.generate(*teacher_trajectories(ctx.env, chunk, ctx.device), MAX_INSTRUCTION_TOKENS, EOS,
                                  sample=cfg.sample, generator=gen)
        for e, row in zip(chunk, ids.tolist()):
            text = ctx.vocab.decode(row)
            if text:
                out.append(replace(e, instruction=text))
    critic.train(was)
    ctx.log(stage, {"stage": stage, "paths": len(episodes), "instructions": len(out),
                    "examples": [e.instruction for e in out[:3]]})
    return out
