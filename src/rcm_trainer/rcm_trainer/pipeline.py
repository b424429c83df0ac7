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
import zlib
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
from .context import Context, FitResult, seed_everything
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
MACHINE_KEYS = ("data", "out", "seed", "device", "threads", "lanes", "precision", "progress")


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


# every training stage of a seed -> the stages it starts from ("augment": the speaker's spoken paths);
# run_seed trains them in this order, `rcm_trainer.lanes` as many at once as their inputs allow
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "critic": (), "augment": ("critic",), "sl_rcm": ("augment",), "sl_seq2seq_aug": ("augment",),
    "sl_seq2seq": (), "rl_rcm": ("critic", "augment", "sl_rcm"), "rl_no_intrinsic": ("critic", "augment", "sl_rcm"),
    "rl_seq2seq": ("critic", "augment", "sl_seq2seq_aug"), "sil_train": ("critic", "rl_rcm"),
    "sil_unseen_val": ("critic", "rl_rcm"), "sil_unseen_test": ("critic", "rl_rcm")}


def stage_seed(seed: int, stage: str) -> int:
    """The global RNG seed a stage starts from (its weights' initialisation, its dropout masks): one of
    its own, so a stage trains the same whether it runs after the others or alone in a lane."""
    return zlib.crc32(f"{seed}/{stage}".encode())


def stage_output(out: Path, stage: str) -> Path:
    """The file that shows `stage` of the seed in `out` finished."""
    if stage == "augment":
        return out / AUGMENT_CACHE
    return out / f"{stage}.pt"


def seed_context(cfg: TrainConfig, seed: int, base_out: Path, dataset=None) -> Context:
    cfg = copy.deepcopy(cfg)
    cfg.common.seed = seed
    cfg.common.out = str(base_out / f"seed{seed}")
    return Context.create(cfg, dataset)


class SeedStages:
    """The training stages of one seed. `get(stage)` loads the stage's checkpoint when an earlier run,
    or another lane, trained it; otherwise it trains the stage from the stages it starts from (each
    got the same way) and saves it. `timings` and `info` collect what the summary reports."""

    def __init__(self, ctx: Context, log=print) -> None:
        self.ctx, self.seed, self.log = ctx, ctx.cfg.common.seed, log
        self.timings: dict[str, float] = {}
        self.info: dict[str, dict] = {}
        self._got: dict[str, object] = {}

    def timed(self, name: str, fn, resumed=lambda out: 0.0):
        """Run fn and record its seconds under `name`, plus `resumed(out)`: what the stage spent in an
        earlier, interrupted invocation before this one resumed it from its state file."""
        t = time.perf_counter()
        out = fn()
        self.timings[name] = time.perf_counter() - t + resumed(out)
        self.log(f"[seed {self.seed}] {name}: {self.timings[name]:.0f} s")
        return out

    def get(self, stage: str):
        if stage not in self._got:
            self._got[stage] = self._augment() if stage == "augment" else self._model(stage)
        return self._got[stage]

    def _loaded(self, stage: str, path: Path, kind: str) -> torch.nn.Module:
        """A stage loaded from its checkpoint keeps the seconds and the stage record saved with it."""
        model, extra = self.ctx.load_with_extra(path, kind)
        name = "critic pre-training" if stage == "critic" else stage
        seconds = extra.get("seconds")
        if isinstance(seconds, (int, float)):
            self.timings[name] = float(seconds)
            self.log(f"[seed {self.seed}] {name}: loaded from {path} ({seconds:.0f} s when it ran)")
        if stage == "critic":  # a critic trained in an earlier sitting keeps its perplexity in the tables
            known = extra.get("critic_info") or critic_info_from_log(self.ctx.out / "critic.log.jsonl")
        else:
            known = extra.get("info")
        if known:
            self.info[stage] = known
        return model

    def _model(self, stage: str) -> torch.nn.Module:
        ctx = self.ctx
        path = stage_output(ctx.out, stage)
        kind = "critic" if stage == "critic" else "navigator"
        if path.exists():
            return self._loaded(stage, path, kind)
        inputs = {name: self.get(name) for name in STAGE_INPUTS[stage]}
        seed_everything(stage_seed(self.seed, stage))
        name = "critic pre-training" if stage == "critic" else stage
        if stage == "critic":
            model, self.info[stage] = self.timed(name, lambda: pretrain_critic(ctx),
                                                 lambda out: out[1]["resumed_seconds"])
            ctx.save(path, "critic", model, {"stage": stage, "seed": self.seed, "seconds": self.timings[name],
                                             "critic_info": self.info[stage]})
            return model
        if stage.startswith("sl_"):
            model = ctx.new_navigator(cross_modal=stage == "sl_rcm")
            extra = inputs.get("augment", [])
            self.info[stage] = vars(self.timed(name, lambda: train_supervised(ctx, model, stage, extra), _resumed))
        elif stage.startswith("rl_"):
            init = inputs["sl_seq2seq_aug" if stage == "rl_seq2seq" else "sl_rcm"]
            model = copy.deepcopy(init)
            saved = ctx.cfg.rl
            ctx.cfg.rl = replace(saved, intrinsic=False) if stage == "rl_no_intrinsic" else saved
            try:
                self.info[stage] = vars(self.timed(name, lambda: train_rl(ctx, model, inputs["critic"], stage,
                                                                          inputs["augment"]), _resumed))
            finally:
                ctx.cfg.rl = saved
        else:
            model = copy.deepcopy(inputs["rl_rcm"])
            split = stage_log.SIL_STAGE_SPLITS[stage]
            result, explored = self.timed(name, lambda: train_sil(ctx, model, inputs["critic"], stage, split),
                                          lambda out: _resumed(out[0]))
            self.info[stage] = {**vars(result), **explored}
        ctx.save(path, "navigator", model, {"stage": stage, "seed": self.seed, "seconds": self.timings[name],
                                            "info": _jsonable(self.info[stage])})
        return model

    def _augment(self) -> list:
        critic = self.get("critic")
        cache = self.ctx.out / AUGMENT_CACHE
        aug, _ = self.timed("speaker augmentation", lambda: speech(self.ctx, critic, cache=cache), lambda out: out[1])
        self.info["augment"] = {"instructions": len(aug), "examples": [e.instruction for e in aug[:3]]}
        return aug


def run_seed(cfg: TrainConfig, seed: int, base_out: Path, dataset=None, log=print, world: str | None = None) -> dict:
    """Train and evaluate one seed (or take it from its summary.json); `world`: common.data's
    fingerprint when the caller has computed it (recorded in the summary; computed here otherwise).
    With `common.lanes` > 1 the training stages run first, that many at once (`rcm_trainer.lanes`);
    this process then loads them and evaluates."""
    if cfg.critic.blind:
        raise ValueError("critic.blind=true trains the instruction prior (rcm_train critic); the pipeline's "
                         "stages need a matching critic that reads the path")
    summary = base_out / f"seed{seed}" / "summary.json"
    if summary.exists():
        log(f"[seed {seed}] finished earlier: {summary}")
        return read_summary(summary)
    t0 = time.perf_counter()
    if cfg.common.lanes > 1:
        from .lanes import train_in_lanes
        train_in_lanes(cfg, seed, base_out, log)
    ctx = seed_context(cfg, seed, base_out, dataset)
    config = trained_config(ctx.cfg, world or world_fingerprint(Path(ctx.cfg.common.data)))  # the world it starts on
    stages = SeedStages(ctx, log)
    for stage in STAGE_INPUTS:
        stages.get(stage)
        if stage == "sl_rcm":  # does the critic tell the supervised navigator's successes from its failures?
            check = stages.timed("critic check", lambda: critic_separation(ctx, stages.get("sl_rcm"),
                                                                           stages.get("critic"), "val_unseen"))
            (ctx.out / "critic_check_val_unseen.json").write_text(json.dumps({k: v for k, v in check.items()
                                                                              if k != "results"}))
            stages.info["critic_check"] = {k: v for k, v in check.items() if k not in ("scores", "success", "results")}
    timed, rows = stages.timed, {}
    models = {row: stages.get(stage) for row, stage in ROW_STAGES.items()}
    for row, model in models.items():
        rows[row] = {s: timed(f"eval {row} {s}", lambda m=model, s=s: ctx.evaluate_navigator(m, s)[0])
                     for s in EVAL_SPLITS}
    # SIL (unseen) explores the split it is then tested on: val_unseen for Table 2, test for Table 1.
    sil_val_unseen, sil_test = stages.get("sil_unseen_val"), stages.get("sil_unseen_test")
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
    beam_results = timed("beam search test", lambda: beam_search(ctx, models["Speaker-Follower"], stages.get("critic"),
                                                                 ctx.dataset.splits["test"]))
    rows["+ beam search"] = {"test": evaluate(parse_results(None, beam_results), ctx.dataset, "test")[0]}
    (ctx.out / "beam_test_results.json").write_text(json.dumps(beam_results))
    out = {"seed": seed, "rows": rows, "language": language, "timings": stages.timings,
           "stages": _jsonable(stages.info), "config": config,
           # this invocation's: all of the seed's wall time only when no stage was trained earlier
           "wall_seconds": time.perf_counter() - t0, "lanes": cfg.common.lanes}
    (ctx.out / "summary.json").write_text(json.dumps(out, indent=1))
    return out


# the rows of the tables each stage's model gives (SIL (unseen) and the baselines apart)
ROW_STAGES = {"Speaker-Follower": "sl_seq2seq_aug", "seq2seq": "sl_seq2seq", "RCM": "rl_rcm",
              "- intrinsic reward": "rl_no_intrinsic", "- extrinsic reward (pure SL)": "sl_rcm",
              "- cross-modal reasoning": "rl_seq2seq", "RCM + SIL (train)": "sil_train"}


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
