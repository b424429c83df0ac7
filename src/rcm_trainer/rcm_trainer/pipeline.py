"""The whole learning pipeline of one seed, and the paper's tables over several seeds.

Per seed: critic pre-training -> speaker augmentation -> supervised warm starts (reasoning navigator
with augmentation; seq2seq with and without) -> RL (RCM; - intrinsic; - cross-modal reasoning)
-> SIL (train; unseen on val_unseen; unseen on test). Every model is evaluated greedily on val_seen,
val_unseen and test; the Speaker-Follower model also with critic-reranked beam search; and every
trained row gets the language-use check on val_seen and val_unseen (`language_use.py`). A finished
stage is loaded from its checkpoint when the pipeline is run again (resumable), and a finished seed
from its `summary.json` (delete that file to evaluate the seed's models again). `rcm_train pipeline`
keeps each finished seed's summary in the results directory too (`<results>/seed<N>/`, committed), and
takes a seed from there when its run directory is gone and the summary records the same configuration
(`trained_config`), so seeds run in separate sittings aggregate.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from rcm_core.metrics import evaluate, parse_results
from rcm_world.baselines import run_random_walker

from . import stage_log
from .augment import AUGMENT_CACHE, speech
from .beam_eval import beam_search
from .config import TrainConfig
from .context import Context, FitResult
from .critic_check import critic_separation
from .critic_stage import critic_info_from_log, pretrain_critic
from .language_use import language_use, navigator_walker
from .reinforce import train_rl
from .sil import train_sil
from .supervised import train_supervised

EVAL_SPLITS = ("val_seen", "val_unseen", "test")
LANGUAGE_SPLITS = ("val_seen", "val_unseen")
ABLATION_ROWS = ("Speaker-Follower", "RCM + SIL (train)", "RCM", "- intrinsic reward", "- extrinsic reward (pure SL)",
                 "- cross-modal reasoning", "RCM + SIL (unseen)")
COMPARISON_ROWS = ("Random", "seq2seq", "Speaker-Follower", "+ beam search", "RCM", "RCM + SIL (train)",
                   "RCM + SIL (unseen)")


def _resumed(result: FitResult) -> float:
    return result.resumed_seconds


# the machine's and the paths' settings, which do not change what a seed trains
MACHINE_KEYS = ("data", "out", "seed", "device", "threads", "precision", "progress")


# Keys added after seeds were recorded, with the value that was the behaviour before them: left out of
# the record while they hold it, so earlier summaries (results/v12/) still match what they trained.
ADDED_KEYS: dict[str, dict[str, object]] = {"common": {"vocabulary": ""},
                                             "critic": {"select": "perplexity", "select_split": "val_seen"},
                                             "supervised": {"names_contrast": 0.0, "names_contrast_swaps": 0},
                                             # before them SIL (unseen) explored explore_limit (384) and ran iterations
                                             "sil": {"unseen_explore_limit": 384, "unseen_passes": 0.0}}


# world v4's fingerprint (`rcm_world --preset default --extra-unseen-houses 0`): the seeds kept before
# fingerprints were recorded (results/v12/ and earlier) were trained on it and record none
WORLD_V4 = "2d75a22990264d57"
SPLIT_FILES = ("train", "val_seen", "val_unseen", "test")


def world_fingerprint(data: Path) -> str | None:
    """The first 16 hex digits of sha256 over the four split files: the houses, paths and instructions
    a seed is trained, selected and reported on (common.data is a path, which two worlds may share).
    None when a split file is missing."""
    h = hashlib.sha256()
    for split in SPLIT_FILES:
        path = Path(data) / f"R2R_{split}.json"
        if not path.is_file():
            return None
        h.update(split.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


def trained_config(cfg: TrainConfig, world: str | None = None) -> dict:
    """The configuration a seed is trained with, as its summary records it: all but MACHINE_KEYS,
    ADDED_KEYS while at their earlier behaviour, and the `world` fingerprint unless it is world v4's."""
    out = cfg.to_dict()
    out["common"] = {k: v for k, v in out["common"].items() if k not in MACHINE_KEYS}
    for stage, keys in ADDED_KEYS.items():
        out[stage] = {k: v for k, v in out[stage].items() if k not in keys or v != keys[k]}
    if world is not None and world != WORLD_V4:
        out["world"] = world
    return out


def read_summary(path: Path) -> dict:
    """A finished seed's summary.json; ValueError naming the file when it is not one."""
    try:
        out = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a seed summary (invalid JSON: {e})") from None
    if not isinstance(out, dict):
        raise ValueError(f"{path}: not a seed summary (a JSON object expected)")
    return out


def run_seed(cfg: TrainConfig, seed: int, base_out: Path, dataset=None, log=print, world: str | None = None) -> dict:
    """Train and evaluate one seed (or take it from its summary.json); `world`: common.data's
    fingerprint when the caller has computed it (recorded in the summary; computed here otherwise)."""
    if cfg.critic.blind:
        raise ValueError("critic.blind=true trains the instruction prior (rcm_train critic); the pipeline's "
                         "stages need a matching critic that reads the path")
    summary = base_out / f"seed{seed}" / "summary.json"
    if summary.exists():
        log(f"[seed {seed}] finished earlier: {summary}")
        return read_summary(summary)
    cfg = copy.deepcopy(cfg)
    cfg.common.seed = seed
    cfg.common.out = str(base_out / f"seed{seed}")
    config = trained_config(cfg, world or world_fingerprint(Path(cfg.common.data)))  # the world it starts on
    ctx = Context.create(cfg, dataset)
    timings: dict[str, float] = {}
    rows: dict[str, dict] = {}
    info: dict[str, dict] = {}

    def timed(name: str, fn, resumed=lambda out: 0.0):
        """Run fn and record its seconds under `name`, plus `resumed(out)`: what the stage spent in an
        earlier, interrupted invocation before this one resumed it from its state file."""
        t = time.perf_counter()
        out = fn()
        timings[name] = time.perf_counter() - t + resumed(out)
        log(f"[seed {seed}] {name}: {timings[name]:.0f} s")
        return out

    def finished_earlier(name: str, path: Path, kind: str) -> torch.nn.Module:
        """A stage loaded from its checkpoint keeps the seconds recorded in it (none before they were)."""
        model, extra = ctx.load_with_extra(path, kind)
        seconds = extra.get("seconds")
        if isinstance(seconds, (int, float)):
            timings[name] = float(seconds)
            log(f"[seed {seed}] {name}: loaded from {path} ({seconds:.0f} s when it ran)")
        if kind == "critic":  # a critic trained in an earlier sitting keeps its perplexity in the tables
            known = extra.get("critic_info") or critic_info_from_log(ctx.out / "critic.log.jsonl")
            if known:
                info["critic"] = known
        return model

    def navigator(name: str, build):
        path = ctx.out / f"{name}.pt"
        if path.exists():
            return finished_earlier(name, path, "navigator")
        model = build()
        ctx.save(path, "navigator", model, {"stage": name, "seed": seed, "seconds": timings.get(name)})
        return model

    critic_path = ctx.out / "critic.pt"
    if critic_path.exists():
        critic = finished_earlier("critic pre-training", critic_path, "critic")  # frozen, in eval mode
    else:
        critic, info["critic"] = timed("critic pre-training", lambda: pretrain_critic(ctx),
                                       lambda out: out[1]["resumed_seconds"])
        ctx.save(critic_path, "critic", critic, {"stage": "critic", "seed": seed,
                                                 "seconds": timings["critic pre-training"],
                                                 "critic_info": info["critic"]})
    aug, _ = timed("speaker augmentation", lambda: speech(ctx, critic, cache=ctx.out / AUGMENT_CACHE),
                   lambda out: out[1])
    info["augment"] = {"instructions": len(aug), "examples": [e.instruction for e in aug[:3]]}

    def sl(name: str, cross_modal: bool, extra):
        def build():
            m = ctx.new_navigator(cross_modal)
            info[name] = vars(timed(name, lambda: train_supervised(ctx, m, name, extra), _resumed))
            return m
        return navigator(name, build)

    def rl(name: str, init, **switches):
        def build():
            m = copy.deepcopy(init)
            saved = ctx.cfg.rl
            ctx.cfg.rl = replace(saved, **switches)
            try:
                info[name] = vars(timed(name, lambda: train_rl(ctx, m, critic, name, aug), _resumed))
            finally:
                ctx.cfg.rl = saved
            return m
        return navigator(name, build)

    def sil(name: str, init, split: str):
        def build():
            m = copy.deepcopy(init)
            result, explored = timed(name, lambda: train_sil(ctx, m, critic, name, split),
                                     lambda out: _resumed(out[0]))
            info[name] = {**vars(result), **explored}
            return m
        return navigator(name, build)

    sl_rcm = sl("sl_rcm", True, aug)
    # does the critic tell the supervised navigator's successes from its failures? (ROC AUC of R_intr)
    check = timed("critic check", lambda: critic_separation(ctx, sl_rcm, critic, "val_unseen"))
    (ctx.out / "critic_check_val_unseen.json").write_text(json.dumps({k: v for k, v in check.items()
                                                                      if k != "results"}))
    info["critic_check"] = {k: v for k, v in check.items() if k not in ("scores", "success", "results")}
    sl_s2s_aug = sl("sl_seq2seq_aug", False, aug)
    sl_s2s = sl("sl_seq2seq", False, [])
    rcm = rl("rl_rcm", sl_rcm)
    no_intr = rl("rl_no_intrinsic", sl_rcm, intrinsic=False)
    s2s_rcm = rl("rl_seq2seq", sl_s2s_aug)
    splits = stage_log.SIL_STAGE_SPLITS
    sil_train = sil("sil_train", rcm, splits["sil_train"])
    sil_val_unseen = sil("sil_unseen_val", rcm, splits["sil_unseen_val"])
    sil_test = sil("sil_unseen_test", rcm, splits["sil_unseen_test"])

    models = {"Speaker-Follower": sl_s2s_aug, "seq2seq": sl_s2s, "RCM": rcm, "- intrinsic reward": no_intr,
              "- extrinsic reward (pure SL)": sl_rcm, "- cross-modal reasoning": s2s_rcm,
              "RCM + SIL (train)": sil_train}
    for row, model in models.items():
        rows[row] = {s: timed(f"eval {row} {s}", lambda m=model, s=s: ctx.evaluate_navigator(m, s)[0])
                     for s in EVAL_SPLITS}
    # SIL (unseen) explores the split it is then tested on: val_unseen for Table 2, test for Table 1.
    rows["RCM + SIL (unseen)"] = {"val_seen": ctx.evaluate_navigator(sil_val_unseen, "val_seen")[0],
                                  "val_unseen": ctx.evaluate_navigator(sil_val_unseen, "val_unseen")[0],
                                  "test": ctx.evaluate_navigator(sil_test, "test")[0]}
    # does each trained row read its instruction? (own vs another path's instruction, no vision)
    language = {row: {s: timed(f"eval language {row} {s}", lambda m=model, s=s: language_use(
                          navigator_walker(ctx, m), ctx.dataset, s, seed)) for s in LANGUAGE_SPLITS}
                for row, model in models.items()}
    language["RCM + SIL (unseen)"] = {"val_unseen": language_use(navigator_walker(ctx, sil_val_unseen),
                                                                 ctx.dataset, "val_unseen", seed)}
    rng = np.random.default_rng(seed)
    rows["Random"] = {s: evaluate(parse_results(None, run_random_walker(ctx.env, ctx.dataset.splits[s], rng)),
                                  ctx.dataset, s)[0] for s in EVAL_SPLITS}
    beam_results = timed("beam search test", lambda: beam_search(ctx, sl_s2s_aug, critic, ctx.dataset.splits["test"]))
    rows["+ beam search"] = {"test": evaluate(parse_results(None, beam_results), ctx.dataset, "test")[0]}
    (ctx.out / "beam_test_results.json").write_text(json.dumps(beam_results))
    out = {"seed": seed, "rows": rows, "language": language, "timings": timings, "stages": _jsonable(info),
           "config": config}
    (ctx.out / "summary.json").write_text(json.dumps(out, indent=1))
    return out


# the fine-tuning stages that select on validation SPL (SIL (unseen) runs its fixed iterations: the
# split it explores is the one it is tested on, so it never sees a validation label)
FINE_TUNED = ("rl_rcm", "rl_no_intrinsic", "rl_seq2seq", "sil_train")


def selected_iterations(run: Path, stages: tuple[str, ...] = FINE_TUNED) -> dict[str, dict]:
    """Per fine-tuning stage, from its log: the evaluated iteration early stopping kept (the first best
    validation SPL) and that SPL, next to the SPL of the model the stage started from (iteration 0)."""
    out = {}
    for stage in stages:
        evals = {int(rec["iteration"]): float(rec["val_spl"])  # a resumed stage's repeat: the last counts
                 for rec in stage_log.read(run / f"{stage}.log.jsonl") if "val_spl" in rec}
        if evals:
            best = max(sorted(evals), key=lambda i: (evals[i], -i))
            out[stage] = {"iteration": best, "val_spl": evals[best], "start_val_spl": evals.get(0)}
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x
