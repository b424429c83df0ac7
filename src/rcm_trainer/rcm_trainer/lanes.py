"""Training and evaluating a seed's stages side by side: `common.lanes` processes at once, each running
one job (a training stage or an evaluation, `seed_stages.JOB_INPUTS`) at `common.threads //
common.lanes` threads, started as soon as the stages it reads have written their checkpoints. Ready
jobs start in `LANE_ORDER`: the chain every other stage waits on first, then the longer stages, then
the evaluations, which fill the lanes while others train.

Why: on 2 cores, two one-thread processes do 1.1-1.4x the work of one two-thread process on the
trainer's steps (`bench/bench_lanes.py`, README "Benchmarks"): much of a step is Python and small
kernels that a second thread barely speeds up. Each stage seeds the global RNG with
`seed_stages.stage_seed` and every lane starts with the same threads, so a stage trains the same
models whichever lane, and whatever order, runs it: a seed in lanes equals the same seed run in one
process at those threads (tests/test_lanes.py). A stage's checkpoint is written whole or not at
all, so an interrupted run resumes, in lanes or not, from the stages that finished (and a stage
from its state file).
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import time
from pathlib import Path

from .config import TrainConfig

POLL_SECONDS = 0.5


class LaneError(RuntimeError):
    """A job failed in its lane (or the jobs cannot all start): named, for `rcm_train`'s one line."""


# the order ready jobs start in: the longest chain (critic -> speech -> RCM warm start -> RCM -> SIL
# (unseen) on val_unseen) first, the other stages by their length (pipeline v13 seed 1's seconds),
# then the evaluations; a job not named here (none now) would start last
LANE_ORDER = ("critic", "augment", "sl_rcm", "rl_rcm", "sil_unseen_val", "sl_seq2seq_aug", "sl_seq2seq",
              "rl_seq2seq", "rl_no_intrinsic", "sil_train", "sil_unseen_test", "critic check",
              "eval sil_unseen_val", "eval rl_rcm", "eval sl_rcm", "eval sl_seq2seq_aug", "eval sl_seq2seq",
              "eval rl_no_intrinsic", "eval rl_seq2seq", "eval sil_train", "eval sil_unseen_test", "beam search")


def _run_job(cfg: TrainConfig, seed: int, base_out: Path, job: str) -> None:
    """A lane's process: run `job` of the seed from its inputs' checkpoints, and save what it makes."""
    from .seed_stages import SeedStages, run_job, seed_context
    run_job(SeedStages(seed_context(cfg, seed, base_out)), job)


def lane_config(cfg: TrainConfig) -> TrainConfig:
    """What each lane trains with: its share of the threads, one lane (no lanes inside lanes) and no
    progress bar (the lanes' bars would overwrite each other)."""
    out = copy.deepcopy(cfg)
    out.common.threads = max(1, cfg.common.threads // cfg.common.lanes)
    out.common.lanes = 1
    out.common.progress = False
    return out


def train_in_lanes(cfg: TrainConfig, seed: int, base_out: Path, log=print) -> None:
    """Run every job of the seed that has not finished, up to `common.lanes` at a time. A job whose
    process fails stops the others; LaneError names it and its log."""
    import torch.distributed as dist

    from .seed_stages import JOB_INPUTS, job_finished

    if dist.is_available() and dist.is_initialized():
        raise ValueError(f"common.lanes={cfg.common.lanes} starts processes of its own, which torchrun's ranks "
                         f"would each start again; under torchrun set common.lanes=1")
    out = base_out / f"seed{seed}"
    lane = lane_config(cfg)

    def finished(job: str) -> bool:
        return job_finished(cfg, out, job)

    rank = {job: i for i, job in enumerate(LANE_ORDER)}
    pending = sorted((j for j in JOB_INPUTS if not finished(j)), key=lambda j: rank.get(j, len(rank)))
    running: dict[str, mp.process.BaseProcess] = {}
    spawn = mp.get_context("spawn")  # a fresh interpreter: no torch thread pool or RNG inherited
    try:
        while pending or running:
            for job, proc in list(running.items()):
                if proc.is_alive():
                    continue
                proc.join()
                del running[job]
                if proc.exitcode != 0 or not finished(job):
                    log_file = out / f"{job}.log.jsonl"
                    where = f"its log: {log_file}; " if log_file.exists() else ""
                    raise LaneError(f"seed {seed}, {job}: its lane process exited with {proc.exitcode} "
                                       f"({where}its traceback above; run the pipeline again to resume)")
            ready = [j for j in pending if all(finished(i) for i in JOB_INPUTS[j])]
            for job in ready[:cfg.common.lanes - len(running)]:
                pending.remove(job)
                proc = spawn.Process(target=_run_job, args=(lane, seed, base_out, job), name=f"lane {job}")
                proc.start()
                running[job] = proc
                log(f"[seed {seed}] {job}: started in a lane ({lane.common.threads} thread"
                    f"{'s' if lane.common.threads > 1 else ''}; {len(running)} running)")
            if pending and not running:
                raise LaneError(f"seed {seed}: {', '.join(pending)} wait for inputs no job makes")
            time.sleep(POLL_SECONDS)
    finally:
        for proc in running.values():  # interrupted or failed: stop the other lanes (their state files stay)
            proc.terminate()
            proc.join()
