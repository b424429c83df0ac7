"""What every training stage shares: data, environment, vocabulary, device, seeding, distributed
ranks, logging, model factories, evaluation and the generic fit loop (early stopping, resume).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from rcm_core.checkpoint import checkpoint_vocabulary, load_model, save_atomic, save_checkpoint
from rcm_core.conventions import SPLITS
from rcm_core.critic import CriticConfig, MatchingCritic, require_kind
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.metrics import evaluate, parse_results
from rcm_core.model import Navigator, NavigatorConfig, autocast, resolve_precision
from rcm_core.panorama_keys import PanoramaKeyCache
from rcm_core.rollout import NavigatorAgent
from rcm_core.vocabulary import Vocabulary, load_glove

from . import stage_log
from .config import TrainConfig


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def write_json_whole(path: Path, obj: Any, indent: int | None = None) -> None:
    """`obj` as JSON in `path`, through a temporary file renamed over it: a sitting killed while it
    writes leaves the previous file (or none), never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=indent))
    tmp.replace(path)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def training_vocabulary(ds: R2RDataset, min_count: int) -> Vocabulary:
    """The vocabulary every model of a dataset reads: the words of its training instructions seen at
    least `min_count` times (the shipped checkpoints hold the default world's)."""
    return Vocabulary.build([e.instruction for e in ds.splits["train"]], min_count)


def config_splits(cfg: TrainConfig) -> list[tuple[str, str]]:
    """(key, split) for every split the configuration names."""
    c = cfg.common
    named = [("common.select_split", c.select_split), ("critic.select_split", cfg.critic.select_split)]
    return named + [("common.curve_splits", s.strip()) for s in c.curve_splits.split(",") if s.strip()]


def require_splits(named: list[tuple[str, str | None]], known: list[str], data: str) -> None:
    """ValueError naming the first (source, split) whose split is not in `known` (None is skipped): one
    line before a stage runs, not a KeyError halfway through one."""
    for source, split in named:
        if split is not None and split not in known:
            raise ValueError(f"{source} {split!r}: not a split of {data} (it has {', '.join(known)})")


@dataclass
class Context:
    cfg: TrainConfig
    dataset: R2RDataset
    env: PanoramicEnv
    vocab: Vocabulary
    device: torch.device
    out: Path
    rank: int = 0
    world_size: int = 1
    log_files: dict[str, Path] = field(default_factory=dict)

    @classmethod
    def create(cls, cfg: TrainConfig, dataset: R2RDataset | None = None) -> Context:
        c = cfg.common
        torch.set_num_threads(max(1, c.threads))
        rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
        seed_everything(c.seed)
        ds = dataset or R2RDataset(Path(c.data), SPLITS)
        require_splits(config_splits(cfg), list(ds.splits), c.data)
        vocab = checkpoint_vocabulary(Path(c.vocabulary)) if c.vocabulary else training_vocabulary(ds, c.min_word_count)
        out = Path(c.out)
        out.mkdir(parents=True, exist_ok=True)
        return cls(cfg, ds, PanoramicEnv(ds, c.max_steps), vocab, pick_device(c.device), out, rank, world)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def rng(self, stage: str) -> np.random.Generator:
        """Per-stage, per-rank stream: ranks draw different batches, reruns draw the same."""
        return np.random.default_rng([self.cfg.common.seed, self.rank, sum(map(ord, stage))])

    def log(self, stage: str, record: dict) -> None:
        if not self.is_main:
            return
        stage_log.append(self.log_files.setdefault(stage, self.out / f"{stage}.log.jsonl"), record)

    # ------------------------------------------------------------- models
    @property
    def precision(self) -> str:
        """The matmul precision of every forward pass (`common.precision`, `auto` resolved)."""
        return resolve_precision(self.cfg.common.precision, self.device)

    def agent(self, model: Navigator) -> NavigatorAgent:
        return NavigatorAgent(model, self.vocab, self.device, self.precision)

    def autocast(self):
        """The precision's autocast context, for the critic's forward passes."""
        return autocast(self.device, self.precision)

    def new_navigator(self, cross_modal: bool = True) -> Navigator:
        m = self.cfg.model
        cfg = NavigatorConfig(len(self.vocab), self.dataset.feature_dim, m.embedding_dim, m.hidden, m.hidden,
                              m.history_attention_dim, m.text_attention_dim, m.visual_attention_dim, m.action_dim,
                              m.dropout, cross_modal=cross_modal, text_feedback=m.text_feedback,
                              action_hidden=m.action_hidden, drop_orientation=m.drop_orientation,
                              candidate_words=m.candidate_words, landmark_gate=m.landmark_gate)
        model = Navigator(cfg)
        if self.cfg.common.glove:
            table = load_glove(Path(self.cfg.common.glove), self.vocab, cfg.embedding_dim)
            model.encoder.embedding.weight.data.copy_(torch.from_numpy(table))
        return model.to(self.device)

    def new_critic(self) -> MatchingCritic:
        m = self.cfg.model
        cfg = CriticConfig(len(self.vocab), self.dataset.feature_dim, m.embedding_dim, m.hidden,
                           m.history_attention_dim, m.hidden, m.hidden, self.cfg.critic.dropout,
                           self.cfg.critic.view_context, self.cfg.critic.blind)
        return MatchingCritic(cfg).to(self.device)

    def load_navigator(self, path: Path) -> Navigator:
        return self.load_with_extra(path, "navigator")[0]

    def load_critic(self, path: Path, blind: bool = False) -> MatchingCritic:
        """The matching critic in `path` (frozen); with `blind`, the instruction prior instead. Either
        refuses the other, naming the file: a path-blind speaker cannot score paths."""
        return require_kind(self.load_with_extra(path, "critic")[0], blind, path)

    def load_with_extra(self, path: Path, kind: str) -> tuple[torch.nn.Module, dict]:
        """The navigator or critic in `path`, on this device, and the `extra` fields saved with it. A
        critic comes as every later stage uses it: frozen and in eval mode (without dropout: speaker
        augmentation, R_intr and re-ranking all read the speaker's own distribution)."""
        factory, config = (Navigator, NavigatorConfig) if kind == "navigator" else (MatchingCritic, CriticConfig)
        model, _, blob = load_model(path, kind, factory, config, self.dataset.feature_dim, self.vocab)
        model = model.to(self.device)
        if kind == "critic":
            for p in model.parameters():
                p.requires_grad_(False)
            model.eval()
        return model, blob.get("extra") or {}

    def save(self, path: Path, kind: str, model: torch.nn.Module, extra: dict | None = None) -> None:
        if self.is_main:
            save_checkpoint(path, kind, model, model.cfg, self.vocab, extra)

    def optimizer(self, model: torch.nn.Module, lr: float, weight_decay: float = 0.0) -> torch.optim.Optimizer:
        # Adam with an L2 term (the paper's optimiser; each stage's config gives its weight decay); the
        # fused kernel computes the same update in one pass over each parameter (4x faster on CPU)
        return torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr,
                                weight_decay=weight_decay, fused=True)

    # --------------------------------------------------------- evaluation
    def evaluate_navigator(self, model: Navigator, split: str | None, mode: str = "greedy",
                           episodes: list[Episode] | None = None, env: PanoramicEnv | None = None,
                           key_cache: PanoramaKeyCache | None = None) -> tuple[dict, list[dict]]:
        """(summary of `split`, results) of `model` in evaluation mode; with `episodes`, just their results
        ({} for the summary); `env` replaces the context's environment (e.g. over other features);
        `key_cache` carries the panorama keys from one walk of the model to the next."""
        agent = self.agent(model)
        eps = episodes if episodes is not None else self.dataset.splits[split]
        was_training = model.training
        model.eval()
        gen = torch.Generator().manual_seed(self.cfg.common.seed)
        with torch.no_grad():
            results = agent.rollout_all(env or self.env, eps, mode, generator=gen, key_cache=key_cache)
        model.train(was_training)
        if episodes is not None:
            return {}, results
        summary, _ = evaluate(parse_results(None, results), self.dataset, split)
        return summary, results


class BatchStream:
    """Endless shuffled batches (each epoch a new permutation). Its `state()` travels with a stage's
    loop state (`fit`'s `streams`), so a resumed stage draws the batches an uninterrupted one would."""

    def __init__(self, items: list, batch_size: int, rng: np.random.Generator) -> None:
        self.items, self.batch_size, self.rng = items, batch_size, rng
        self.order: np.ndarray | None = None
        self.pos = 0

    def __iter__(self) -> BatchStream:
        return self

    def __next__(self) -> list:
        if not self.items:
            raise ValueError("no training items")
        n = len(self.items)
        stop = n - self.batch_size + 1 if n >= self.batch_size else 1  # whole batches only
        if self.order is None or self.pos >= stop:
            self.order, self.pos = self.rng.permutation(n), 0
        i, self.pos = self.pos, self.pos + self.batch_size
        return [self.items[j] for j in self.order[i:i + self.batch_size]]

    def state(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "pos": self.pos,
                "order": None if self.order is None else torch.from_numpy(self.order.astype(np.int64))}

    def load(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.pos = int(state["pos"])
        self.order = None if state["order"] is None else state["order"].numpy()


def batches(items: list, batch_size: int, rng: np.random.Generator) -> BatchStream:
    return BatchStream(items, batch_size, rng)


Stream = BatchStream | np.random.Generator | torch.Generator  # a stage's random streams beside torch's own


def stream_state(stream: Stream) -> Any:
    if isinstance(stream, BatchStream):
        return stream.state()
    if isinstance(stream, np.random.Generator):
        return stream.bit_generator.state
    return stream.get_state()


def load_stream(stream: Stream, state: Any) -> None:
    if isinstance(stream, BatchStream):
        stream.load(state)
    elif isinstance(stream, np.random.Generator):
        stream.bit_generator.state = state
    else:
        stream.set_state(state)


def sync_gradients(model: torch.nn.Module, world_size: int) -> None:
    """Data-parallel step: average gradients over ranks (torch.distributed all-reduce, as DDP does)."""
    if world_size <= 1:
        return
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= world_size
    offset = 0
    for g in grads:
        g.copy_(flat[offset:offset + g.numel()].view_as(g))
        offset += g.numel()


def broadcast_parameters(model: torch.nn.Module, world_size: int) -> None:
    if world_size > 1:
        for p in model.state_dict().values():
            dist.broadcast(p, 0)


def copy_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A detached copy of a state dict (a kept best, a saved average)."""
    return {k: v.detach().clone() for k, v in state.items()}


class WeightAverage:
    """Exponential moving average of a model's floating-point weights (Polyak averaging). The decay
    ramps up as min(decay, (1 + n) / (10 + n)) after n updates, so the average soon forgets where a
    stage started; buffers that are not floating point are copied."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"common.ema_decay must lie in (0, 1), got {decay}")
        self.decay, self.updates = decay, 0
        self.shadow = copy_state(model.state_dict())

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for k, v in model.state_dict().items():
            if v.is_floating_point():
                self.shadow[k].mul_(d).add_(v.detach(), alpha=1 - d)
            else:
                self.shadow[k].copy_(v)

    @contextlib.contextmanager
    def swapped_in(self, model: torch.nn.Module) -> Iterator[None]:
        """The averaged weights in `model` for the block; the trained weights back after it."""
        trained = copy_state(model.state_dict())
        model.load_state_dict(self.shadow)
        try:
            yield
        finally:
            model.load_state_dict(trained)

    def state(self) -> dict[str, torch.Tensor]:
        return self.shadow

    def load(self, shadow: dict[str, torch.Tensor], updates: int) -> None:
        self.shadow = copy_state(shadow)
        self.updates = updates


@dataclass
class FitResult:
    best_score: float
    best_iteration: int
    iterations: int
    seconds: float  # over every invocation: this one's plus `resumed_seconds`
    history: list[dict]
    resumed_seconds: float = 0.0  # spent in earlier invocations, up to the state this one resumed from


def fit(ctx: Context, stage: str, model: torch.nn.Module, lr: float, iterations: int, patience: int,
        step_loss: Callable[[int], tuple[torch.Tensor, dict]], score: Callable[[], dict] | None,
        score_key: str, higher_is_better: bool = True, clip: float = 40.0, weight_decay: float = 0.0,
        streams: dict[str, Stream] | None = None) -> FitResult:
    """Generic loop: Adam steps on `step_loss(it)`, evaluation every `eval_every` iterations with
    early stopping on `score()[score_key]`, best weights restored at the end. The loop state is saved
    at every evaluation (`<out>/<stage>.state.pt`, with the seconds spent so far; written whole or not
    at all, so a killed sitting leaves the previous state) and resumed from when present. With
    `common.ema_decay` > 0 the evaluations, the kept best and the returned model use the running
    average of the weights (`WeightAverage`) instead of the last step's. `streams` are the stage's
    own random streams (batches, dropout masks, samplers): saved and restored with the loop state, as
    torch's global RNG is, so a resumed stage continues them instead of starting them again."""
    c = ctx.cfg.common
    opt = ctx.optimizer(model, lr, weight_decay)
    broadcast_parameters(model, ctx.world_size)
    state_path = ctx.out / f"{stage}.state.pt"
    start, best, best_it, bad, history = 0, -math.inf if higher_is_better else math.inf, 0, 0, []
    earlier = 0.0  # seconds of earlier invocations (a state saved before this was recorded counts 0)
    best_state = copy_state(model.state_dict())
    average = WeightAverage(model, c.ema_decay) if c.ema_decay != 0 else None
    if state_path.exists():
        saved = torch.load(state_path, map_location=ctx.device, weights_only=True)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        start, best, best_it, bad, history = saved["iteration"], saved["best"], saved["best_it"], saved["bad"], \
            json.loads(saved["history"])
        best_state = saved["best_state"]
        torch.set_rng_state(saved["torch_rng"])
        earlier = float(saved.get("seconds", 0.0))
        for name, state in (saved.get("streams") or {}).items():  # a state saved before streams were has none
            if streams and name in streams:
                load_stream(streams[name], state)
        if average is not None:
            if "average" not in saved:
                raise ValueError(f"{state_path}: saved without common.ema_decay; resume with the same setting")
            average.load(saved["average"], saved["iteration"])
    t0 = time.perf_counter()
    better = (lambda a, b: a > b) if higher_is_better else (lambda a, b: a < b)
    if score is not None and start == 0:  # the starting point competes too: a stage may only make it worse
        model.eval()
        val = score()
        best = val[score_key]
        history.append({"stage": stage, "iteration": 0, **{f"val_{k}": v for k, v in val.items()}})
        ctx.log(stage, history[-1])
    bar = _progress(ctx, stage, iterations, start)
    it = start - 1  # the loop sets it; a finished stage that resumes ran start iterations, not one more
    # a stage that early stopping ended resumes as ended, without one more step
    end = start if score is not None and bad >= patience else iterations
    for it in range(start, end):
        model.train()
        loss, info = step_loss(it)
        opt.zero_grad()
        loss.backward()
        sync_gradients(model, ctx.world_size)
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        if average is not None:
            average.update(model)
        rec = {"stage": stage, "iteration": it + 1, "loss": float(loss.detach()), **info}
        if score is not None and ((it + 1) % c.eval_every == 0 or it + 1 == iterations):
            with average.swapped_in(model) if average is not None else contextlib.nullcontext():
                val = score()
            rec.update({f"val_{k}": v for k, v in val.items()})
            if better(val[score_key], best):
                best, best_it, bad = val[score_key], it + 1, 0
                best_state = copy_state(average.state() if average is not None else model.state_dict())
            else:
                bad += 1
            history.append(rec)
            if ctx.is_main:
                save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it + 1,
                             "best": best, "best_it": best_it, "bad": bad, "history": json.dumps(history),
                             "best_state": best_state, "torch_rng": torch.get_rng_state(),
                             "seconds": earlier + time.perf_counter() - t0,
                             "streams": {k: stream_state(v) for k, v in (streams or {}).items()},
                             **({"average": average.state()} if average is not None else {})}, state_path)
        ctx.log(stage, rec)
        if bar is not None:
            bar.set_postfix(loss=f"{rec['loss']:.3f}", best=f"{best:.3f}" if math.isfinite(best) else "-")
            bar.update(1)
        if score is not None and bad >= patience:
            break
    if bar is not None:
        bar.close()
    if score is not None:
        model.load_state_dict(best_state)
    elif average is not None:
        model.load_state_dict(average.state())
    return FitResult(float(best), best_it, it + 1, earlier + time.perf_counter() - t0, history, earlier)


def _progress(ctx: Context, stage: str, total: int, start: int):
    if not (ctx.is_main and ctx.cfg.common.progress):
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=start, desc=stage, leave=False, dynamic_ncols=True,
                disable=not os.isatty(2) and os.environ.get("RCM_PROGRESS") != "1")
