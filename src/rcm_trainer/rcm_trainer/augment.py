"""Stage 2: speaker data augmentation as RCM used it (from Speaker-Follower): sample extra shortest
paths in the train houses, let the pre-trained critic speak an instruction for each, and add the
pairs to the supervised training data. Switch: `augment.enabled`.

Speaking takes minutes (9 on a 72-house world), and `rcm_train supervised --critic`, `rcm_train rl
--augment` and the pipeline speak again at every invocation, a resumed one included. With `cache`
the spoken episodes are kept in a JSON file, keyed by everything the speech depends on (the
speaker's weights, the vocabulary, the augment settings, the seed, the precision, the data
directory's files), and read back when the key matches; any other file there is spoken over.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch
from rcm_core.conventions import EVAL_CHUNK
from rcm_core.critic import MatchingCritic
from rcm_core.dataset import Episode
from rcm_core.vocabulary import EOS, MAX_INSTRUCTION_TOKENS
from rcm_world.generate import PathLimits, sample_paths

from .context import Context, write_json_whole
from .critic_stage import teacher_trajectories

AUGMENT_CACHE = "augment.cache.json"  # its name in a run's out directory
CACHE_VERSION = 1
MAX_CACHE_BYTES = 256 << 20  # a cache file larger than this is not read (spoken over instead)


def speech_key(ctx: Context, critic: MatchingCritic) -> str:
    """A digest of everything `augmented_episodes` speaks from."""
    h = hashlib.sha256()
    c = ctx.cfg.common
    h.update(json.dumps({"version": CACHE_VERSION, "augment": asdict(ctx.cfg.augment), "seed": c.seed,
                         "max_steps": c.max_steps, "precision": ctx.precision, "vocab": ctx.vocab.words}).encode())
    for name, tensor in sorted(critic.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    root = Path(c.data).resolve()
    h.update(str(root).encode())
    for folder, dirs, files in sorted(os.walk(root)):
        dirs.sort()
        for f in sorted(files):
            st = os.stat(os.path.join(folder, f))
            h.update(f"{os.path.relpath(os.path.join(folder, f), root)} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()


def _read_cache(path: Path, key: str) -> tuple[list[Episode], float] | None:
    """The cached episodes and the seconds their speech took, or None (absent, stale, unreadable)."""
    try:
        if path.stat().st_size > MAX_CACHE_BYTES:
            return None
        saved = json.loads(path.read_text())
        if not isinstance(saved, dict) or saved.get("key") != key:
            return None
        episodes = [Episode(str(e["instr_id"]), int(e["path_id"]), str(e["scan"]), tuple(map(str, e["path"])),
                            float(e["heading"]), str(e["instruction"])) for e in saved["episodes"]]
        return episodes, float(saved.get("seconds", 0.0))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_cache(path: Path, key: str, episodes: list[Episode], seconds: float) -> None:
    write_json_whole(path, {"key": key, "seconds": seconds, "episodes": [asdict(e) for e in episodes]})


def augmented_episodes(ctx: Context, critic: MatchingCritic, stage: str = "augment",
                       cache: Path | None = None) -> list[Episode]:
    """The speaker's episodes; with `cache`, read from that file when it holds this speech (the
    module's docstring), else spoken and written there."""
    return speech(ctx, critic, stage, cache)[0]


def speech(ctx: Context, critic: MatchingCritic, stage: str = "augment",
           cache: Path | None = None) -> tuple[list[Episode], float]:
    """`augmented_episodes`, and the seconds an earlier invocation spent speaking them when they come
    from the cache (0 when spoken now), as a resumed stage reports what it spent before."""
    cfg = ctx.cfg.augment
    if not cfg.enabled:
        return [], 0.0
    key = speech_key(ctx, critic) if cache is not None else ""
    if cache is not None and (hit := _read_cache(cache, key)) is not None:
        ctx.log(stage, {"stage": stage, "instructions": len(hit[0]), "cached": str(cache)})
        return hit
    t0 = time.perf_counter()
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
    if cache is not None and ctx.is_main:
        _write_cache(cache, key, out, time.perf_counter() - t0)
    ctx.log(stage, {"stage": stage, "paths": len(episodes), "instructions": len(out),
                    "examples": [e.instruction for e in out[:3]]})
    return out, 0.0
