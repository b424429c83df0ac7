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
(`trained_config`), so seeds run in separate sittings aggregate. The stages and evaluations are jobs
(`seed_stages.py`); with `common.lanes` > 1 they run side by side first (`lanes.py`), and this
process loads what they left.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
from rcm_core.metrics import evaluate, parse_results
from rcm_world.baselines import run_random_walker

from . import stage_log
from .config import MACHINE_KEYS, TrainConfig
from .seed_stages import (
    EVAL_INPUTS,
    EVAL_SPLITS,
    EVALUATED,
    STAGE_INPUTS,
    SeedStages,
    evaluation,
    evaluation_file,
    jsonable,
    seed_context,
)

ABLATION_ROWS = ("Speaker-Follower", "RCM + SIL (train)", "RCM", "- intrinsic reward", "- extrinsic reward (pure SL)",
                 "- cross-modal reasoning", "RCM + SIL (unseen)")
COMPARISON_ROWS = ("Random", "seq2seq", "Speaker-Follower", "+ beam search", "RCM", "RCM + SIL (train)",
                   "RCM + SIL (unseen)")


# Keys added after seeds were recorded, with the value that was the behaviour before them: left out of
# the record while they hold it, so earlier summaries (results/v12/) still match what they trained.
ADDED_KEYS: dict[str, dict[str, object]] = {"common": {"vocabulary": ""},
                                             "critic": {"select": "perplexity", "select_split": "val_seen"},
                                             "supervised": {"names_contrast": 0.0, "names_contrast_swaps": 0,
                                                            "speaker_follower_iterations": 0},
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
    fingerprint when the caller has computed it (recorded in the summary; computed here otherwise).
    With `common.lanes` > 1 the seed's jobs run first, that many at once (`rcm_trainer.lanes`); this
    process then loads the stages and the evaluations they left, and runs what is left (the random
    walker)."""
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
    check = evaluation(stages, "critic check")
    (ctx.out / "critic_check_val_unseen.json").write_text(json.dumps(check))
    stages.info["critic_check"] = {k: v for k, v in check.items() if k not in ("scores", "success")}
    rows: dict[str, dict] = {}
    language: dict[str, dict] = {}
    for stage, (row, _, language_splits) in EVALUATED.items():
        result = evaluation(stages, f"eval {stage}")
        rows.setdefault(row, {}).update(result["rows"])
        if language_splits:
            language.setdefault(row, {}).update(result["language"])
    rng = np.random.default_rng(seed)
    rows["Random"] = {s: evaluate(parse_results(None, run_random_walker(ctx.env, ctx.dataset.splits[s], rng)),
                                  ctx.dataset, s)[0] for s in EVAL_SPLITS}
    beam_results = evaluation(stages, "beam search")["results"]
    rows["+ beam search"] = {"test": evaluate(parse_results(None, beam_results), ctx.dataset, "test")[0]}
    (ctx.out / "beam_test_results.json").write_text(json.dumps(beam_results))
    out = {"seed": seed, "rows": rows, "language": language, "timings": stages.timings,
           "stages": jsonable(stages.info), "config": config,
           # this invocation's: all of the seed's wall time only when no stage was trained earlier
           "wall_seconds": time.perf_counter() - t0, "lanes": cfg.common.lanes}
    (ctx.out / "summary.json").write_text(json.dumps(out, indent=1))
    for job in EVAL_INPUTS:  # the summary holds them now (delete it to evaluate the seed again)
        evaluation_file(ctx.out, job).unlink(missing_ok=True)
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
