"""`rcm_baselines`: the two reference agents, evaluated on every split.

- Random walker (the paper's Random row): a uniformly random neighbour at each step, 5 steps, then STOP.
- Shortest-path oracle: the teacher action at every step (SR = SPL = nDTW = 1 by construction).
Both run in the batched environment, so they exercise the same code path as learned agents.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .dataset import R2RDataset
from .env import STOP, PanoramicEnv
from .errors import DataError
from .metrics import evaluate, format_table, parse_results

RANDOM_STEPS = 5


def run_random_walker(env: PanoramicEnv, episodes: list, rng: np.random.Generator,
                      steps: int = RANDOM_STEPS, batch: int = 256) -> list[dict]:
    results = []
    for i in range(0, len(episodes), batch):
        obs = env.reset(episodes[i:i + batch])
        for _ in range(steps):
            n = obs.cand_mask.sum(1) - 1  # neighbours, excluding STOP
            env.step(np.where(n > 0, 1 + (rng.random(len(n)) * np.maximum(n, 1)).astype(int), STOP))
            obs = env.observe()
        env.step(np.zeros(len(obs.done), int))
        results += env.results()
    return results


def run_oracle(env: PanoramicEnv, episodes: list, batch: int = 256) -> list[dict]:
    results = []
    for i in range(0, len(episodes), batch):
        obs = env.reset(episodes[i:i + batch])
        while not env.all_done:
            obs = env.step(obs.teacher)
        results += env.results()
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rcm_baselines", description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--splits", nargs="+", default=["train", "val_seen", "val_unseen", "test"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="folder for results files, tables (md) and JSON")
    args = ap.parse_args(argv)
    try:
        ds = R2RDataset(args.data, tuple(args.splits))
    except (DataError, OSError) as e:
        print(f"rcm_baselines: {e}", file=sys.stderr)
        return 1
    env = PanoramicEnv(ds, max_steps=max(10, RANDOM_STEPS))
    rng = np.random.default_rng(args.seed)
    summary: dict[str, dict] = {}
    text = []
    for split in args.splits:
        eps = ds.splits[split]
        rows = {}
        agents = (("random walker", run_random_walker(env, eps, rng)), ("shortest-path oracle", run_oracle(env, eps)))
        for name, res in agents:
            rows[name], _ = evaluate(parse_results(None, res), ds, split)
            if args.out:
                args.out.mkdir(parents=True, exist_ok=True)
                (args.out / f"{name.split()[0]}_{split}_results.json").write_text(json.dumps(res))
        summary[split] = rows
        text.append(format_table(rows, title=split))
    print("\n\n".join(text))
    if args.out:
        (args.out / "baselines.json").write_text(json.dumps(summary, indent=1))
        (args.out / "baselines.md").write_text("\n\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
