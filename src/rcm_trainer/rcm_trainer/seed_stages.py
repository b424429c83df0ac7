"""The stages of one seed of the pipeline, as jobs: each training stage and each evaluation, what it
starts from, the file that shows it finished, and how to run it in any process.

A training stage loads its checkpoint when an earlier run, or another lane, trained it; otherwise it
trains from the stages it starts from, seeded with a seed of its own (`stage_seed`), so it trains
the same whether it runs after the others or alone in a lane. An evaluation job (the greedy rows, the
language-use check, the critic check, beam search) writes `<out>/<job>.eval.json` with the stat of
the checkpoints it read; `run_seed` takes it from there while those are unchanged, and removes it
once the seed's summary holds it.
"""

from __future__ import annotations

import contextlib
import copy
import json
import time
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from . import stage_log
from .augment import AUGMENT_CACHE, speech
from .beam_eval import beam_search
from .config import TrainConfig
from .context import Context, FitResult, seed_everything, write_json_whole
from .critic_check import critic_separation
from .critic_stage import critic_info_from_log, pretrain_critic
from .language_use import language_use, navigator_walker
from .reinforce import train_rl
from .sil import train_sil
from .supervised import train_supervised

EVAL_SPLITS = ("val_seen", "val_unseen", "test")
LANGUAGE_SPLITS = ("val_seen", "val_unseen")


def _resumed(result: FitResult) -> float:
    return result.resumed_seconds


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


# every training stage of a seed -> the stages it starts from ("augment": the speaker's spoken paths);
# run_seed trains them in this order, `rcm_trainer.lanes` as many at once as their inputs allow
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "critic": (), "augment": ("critic",), "sl_rcm": ("augment",), "sl_seq2seq_aug": ("augment",),
    "sl_seq2seq": (), "rl_rcm": ("critic", "augment", "sl_rcm"), "rl_no_intrinsic": ("critic", "augment", "sl_rcm"),
    "rl_seq2seq": ("critic", "augment", "sl_seq2seq_aug"), "sil_train": ("critic", "rl_rcm"),
    "sil_unseen_val": ("critic", "rl_rcm"), "sil_unseen_test": ("critic", "rl_rcm")}


@contextlib.contextmanager
def section_replaced(ctx: Context, section: str, **changes):
    """`ctx.cfg.<section>` with `changes` while the block runs (one stage's variant of its section),
    restored after it, whatever happens."""
    saved = getattr(ctx.cfg, section)
    setattr(ctx.cfg, section, replace(saved, **changes))
    try:
        yield
    finally:
        setattr(ctx.cfg, section, saved)


def stage_seed(seed: int, stage: str) -> int:
    """The global RNG seed a stage starts from (its weights' initialisation, its dropout masks): one of
    its own, so a stage trains the same whether it runs after the others or alone in a lane."""
    return zlib.crc32(f"{seed}/{stage}".encode())


def timing_name(stage: str) -> str:
    """The stage's row in the wall-time table (the critic's has kept its longer name)."""
    return "critic pre-training" if stage == "critic" else stage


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
        name = timing_name(stage)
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
        name = timing_name(stage)
        if stage == "critic":
            model, self.info[stage] = self.timed(name, lambda: pretrain_critic(ctx),
                                                 lambda out: out[1]["resumed_seconds"])
            ctx.save(path, "critic", model, {"stage": stage, "seed": self.seed, "seconds": self.timings[name],
                                             "critic_info": self.info[stage]})
            return model
        if stage.startswith("sl_"):
            model = ctx.new_navigator(cross_modal=stage == "sl_rcm")
            extra = inputs.get("augment", [])
            with section_replaced(ctx, "supervised", iterations=ctx.cfg.supervised.stage_iterations(stage)):
                self.info[stage] = vars(self.timed(name, lambda: train_supervised(ctx, model, stage, extra),
                                                   _resumed))
        elif stage.startswith("rl_"):
            init = inputs["sl_seq2seq_aug" if stage == "rl_seq2seq" else "sl_rcm"]
            model = copy.deepcopy(init)
            changes = {"intrinsic": False} if stage == "rl_no_intrinsic" else {}
            with section_replaced(ctx, "rl", **changes):
                self.info[stage] = vars(self.timed(name, lambda: train_rl(ctx, model, inputs["critic"], stage,
                                                                          inputs["augment"]), _resumed))
        else:
            model = copy.deepcopy(inputs["rl_rcm"])
            split = stage_log.SIL_STAGE_SPLITS[stage]
            result, explored = self.timed(name, lambda: train_sil(ctx, model, inputs["critic"], stage, split),
                                          lambda out: _resumed(out[0]))
            self.info[stage] = {**vars(result), **explored}
        ctx.save(path, "navigator", model, {"stage": stage, "seed": self.seed, "seconds": self.timings[name],
                                            "info": jsonable(self.info[stage])})
        return model

    def _augment(self) -> list:
        critic = self.get("critic")
        cache = self.ctx.out / AUGMENT_CACHE
        aug, _ = self.timed("speaker augmentation", lambda: speech(self.ctx, critic, cache=cache), lambda out: out[1])
        self.info["augment"] = {"instructions": len(aug), "examples": [e.instruction for e in aug[:3]]}
        return aug


# the rows of the tables each stage's model gives (SIL (unseen) and the baselines apart)
ROW_STAGES = {"Speaker-Follower": "sl_seq2seq_aug", "seq2seq": "sl_seq2seq", "RCM": "rl_rcm",
              "- intrinsic reward": "rl_no_intrinsic", "- extrinsic reward (pure SL)": "sl_rcm",
              "- cross-modal reasoning": "rl_seq2seq", "RCM + SIL (train)": "sil_train"}
# each evaluated stage -> (its row, the splits it is evaluated on greedily, those of its language-use
# check). SIL (unseen) explores the split it is then tested on: val_unseen for Table 2, test for Table 1.
EVALUATED: dict[str, tuple[str, tuple[str, ...], tuple[str, ...]]] = {
    **{stage: (row, EVAL_SPLITS, LANGUAGE_SPLITS) for row, stage in ROW_STAGES.items()},
    "sil_unseen_val": ("RCM + SIL (unseen)", ("val_seen", "val_unseen"), ("val_unseen",)),
    "sil_unseen_test": ("RCM + SIL (unseen)", ("test",), ())}
# every evaluation job -> the stages it reads
EVAL_INPUTS: dict[str, tuple[str, ...]] = {
    "critic check": ("critic", "sl_rcm"),  # does the critic tell the supervised navigator's successes from failures?
    **{f"eval {stage}": (stage,) for stage in EVALUATED},
    "beam search": ("critic", "sl_seq2seq_aug")}


def run_evaluation(stages: SeedStages, job: str) -> dict:
    """The result of evaluation job `job` (JSON-able); its seconds go to `stages.timings`."""
    ctx, timed = stages.ctx, stages.timed
    if job == "critic check":
        check = timed(job, lambda: critic_separation(ctx, stages.get("sl_rcm"), stages.get("critic"), "val_unseen"))
        return jsonable({k: v for k, v in check.items() if k != "results"})
    if job == "beam search":
        return {"results": timed("beam search test", lambda: beam_search(
            ctx, stages.get("sl_seq2seq_aug"), stages.get("critic"), ctx.dataset.splits["test"]))}
    stage = job.removeprefix("eval ")
    row, splits, language_splits = EVALUATED[stage]
    model = stages.get(stage)
    return {"rows": {s: timed(f"eval {row} {s}", lambda s=s: ctx.evaluate_navigator(model, s)[0]) for s in splits},
            # does the row read its instruction? (own vs another path's instruction, no vision)
            "language": {s: timed(f"eval language {row} {s}", lambda s=s: language_use(
                navigator_walker(ctx, model), ctx.dataset, s, stages.seed)) for s in language_splits}}


def evaluation_file(out: Path, job: str) -> Path:
    return out / f"{job.replace(' ', '_')}.eval.json"


def _input_stats(out: Path, job: str) -> dict[str, list[int]]:
    stats = {}
    for stage in EVAL_INPUTS[job]:
        st = stage_output(out, stage).stat()
        stats[stage] = [st.st_size, st.st_mtime_ns]
    return stats


def write_evaluation(stages: SeedStages, job: str) -> None:
    """Run `job` and keep its result, seconds and inputs' stat in its file (written whole or not at all)."""
    before = set(stages.timings)
    result = run_evaluation(stages, job)
    saved = {"inputs": _input_stats(stages.ctx.out, job), "result": result,
             "timings": {k: v for k, v in stages.timings.items() if k not in before}}
    write_json_whole(evaluation_file(stages.ctx.out, job), saved)


def read_evaluation(out: Path, job: str) -> dict | None:
    """A job's kept {result, timings}, or None when absent, unreadable or made from other checkpoints."""
    try:
        saved = json.loads(evaluation_file(out, job).read_text())
        if saved["inputs"] != _input_stats(out, job):
            return None
        return {"result": saved["result"], "timings": dict(saved["timings"])}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def evaluation(stages: SeedStages, job: str) -> dict:
    """The job's result: from its file when a lane ran it on these checkpoints, else run here."""
    kept = read_evaluation(stages.ctx.out, job)
    if kept is None:
        return run_evaluation(stages, job)
    stages.timings.update(kept["timings"])
    return kept["result"]


JOB_INPUTS: dict[str, tuple[str, ...]] = {**STAGE_INPUTS, **EVAL_INPUTS}


def job_finished(cfg: TrainConfig, out: Path, job: str) -> bool:
    if job in EVAL_INPUTS:
        return read_evaluation(out, job) is not None
    return (job == "augment" and not cfg.augment.enabled) or stage_output(out, job).exists()


def run_job(stages: SeedStages, job: str) -> None:
    """Train a stage, or run an evaluation job and keep its file."""
    if job in EVAL_INPUTS:
        write_evaluation(stages, job)
    else:
        stages.get(job)
