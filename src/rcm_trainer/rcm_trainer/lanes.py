"""Training a seed's stages side by side: `common.lanes` processes at once, each training one stage at
`common.threads // common.lanes` threads, started as soon as the stages it starts from have written
their checkpoints (`pipeline.STAGE_INPUTS`).

Why: on 2 cores, two one-thread processes do 1.2-1.4x the work of one two-thread process on the
trainer's steps (`bench/bench_lanes.py`): much of a step is Python and small kernels that one thread
runs as fast as two. Each stage seeds the global RNG with `pipeline.stage_seed` and every lane
starts with the same threads, so a stage trains the same models whichever lane, and whatever order,
runs it: a seed in lanes equals the same seed run in one process at those threads
(tests/test_lanes.py). A stage's checkpoint is written whole or not at all, so an interrupted run
resumes, in lanes or not, from the stages that finished (and a stage from its state file).
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import time
from pathlib import Path

from .config import TrainConfig

POLL_SECONDS = 0.5


def _train_stage(cfg: TrainConfig, seed: int, base_out: Path, stage: str) -> None:
    """A lane's process: train `stage` of the seed from its inputs' checkpoints, and save it."""
    from .pipeline import SeedStages, seed_context
    SeedStages(seed_context(cfg, seed, base_out)).get(stage)


def lane_config(cfg: TrainConfig) -> TrainConfig:
    """What each lane trains with: its share of the threads, one lane (no lanes inside lanes) and no
    progress bar (the lanes' bars would overwrite each other)."""
    out = copy.deepcopy(cfg)
    out.common.threads = max(1, cfg.common.threads // cfg.common.lanes)
    out.common.lanes = 1
    out.common.progress = False
    return out


def train_in_lanes(cfg: TrainConfig, seed: int, base_out: Path, log=print) -> None:
    """Train every stage of the seed whose checkpoint is missing, up to `common.lanes` at a time. A
    stage whose process fails stops the others; RuntimeError names it and its log."""
    from .pipeline import STAGE_INPUTS, stage_output

    out = base_out / f"seed{seed}"
    lane = lane_config(cfg)

    def finished(stage: str) -> bool:
        return (stage == "augment" and not cfg.augment.enabled) or stage_output(out, stage).exists()

    pending = [s for s in STAGE_INPUTS if not finished(s)]
    running: dict[str, mp.process.BaseProcess] = {}
    spawn = mp.get_context("spawn")  # a fresh interpreter: no torch thread pool or RNG inherited
    try:
        while pending or running:
            for stage, proc in list(running.items()):
                if proc.is_alive():
                    continue
                proc.join()
                del running[stage]
                if proc.exitcode != 0 or not finished(stage):
                    raise RuntimeError(f"seed {seed}, stage {stage}: its lane process exited with {proc.exitcode} "
                                       f"(its log: {out / (stage + '.log.jsonl')}; run the pipeline again to resume)")
            ready = [s for s in pending if all(finished(i) for i in STAGE_INPUTS[s])]
            for stage in ready[:cfg.common.lanes - len(running)]:
                pending.remove(stage)
                proc = spawn.Process(target=_train_stage, args=(lane, seed, base_out, stage), name=f"lane {stage}")
                proc.start()
                running[stage] = proc
                log(f"[seed {seed}] {stage}: started in a lane ({lane.common.threads} thread"
                    f"{'s' if lane.common.threads > 1 else ''}; {len(running)} running)")
            if pending and not running:
                raise RuntimeError(f"seed {seed}: stages {', '.join(pending)} wait for inputs no stage makes")
            time.sleep(POLL_SECONDS)
    finally:
        for proc in running.values():  # interrupted or failed: stop the other lanes (their state files stay)
            proc.terminate()
            proc.join()
