"""Pipeline v17, seeds 0 and 2: v16's Speaker-Follower stage (`sl_seq2seq_aug`) continued from its loop
state at 1500 to v17's cap (supervised.speaker_follower_iterations 2000, patience 12), one job at one
thread, as a lane runs it. Usage (from the repository root): continue_sf.py SEED"""
import sys
from pathlib import Path

from rcm_trainer.seed_stages import SeedStages, run_job, seed_context

from rcm_trainer.config import load_config

seed = int(sys.argv[1])
base = Path("runs/v17")
cfg = load_config(None, ["common.data=data/default", f"common.out={base}", "rl.iterations=600", "rl.patience=100",
                         "supervised.speaker_follower_iterations=2000", "common.progress=false",
                         "common.threads=1", "common.lanes=1"])
stages = SeedStages(seed_context(cfg, seed, base))
for job in ("sl_seq2seq_aug", "eval sl_seq2seq_aug"):
    run_job(stages, job)
