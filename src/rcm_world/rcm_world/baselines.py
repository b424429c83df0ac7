"""`rcm_baselines`: the two reference agents, evaluated on every split.

- Random walker (the paper's Random row as the issue states it): a uniformly random neighbour at each
  step, 5 steps, then STOP.
- Random heading (R2R's own protocol, Anderson et al. 2018): one random start heading, then 5 forward
  moves, each to the neighbour nearest the centre of a 60-degree view; when none is in view, turn
  right 30 degrees and look again. It walks away from the start instead of doubling back.
- Shortest-path oracle: the teacher action at every step (SR = SPL = nDTW = 1 by construction).
All run in the batched environment, so they exercise the same code path as learned agents.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from rcm_core.conventions import SPLITS, STOP
from rcm_core.dataset import R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.errors import DataError
from rcm_core.geometry import wrap_angle
from rcm_core.metrics import evaluate, format_table, parse_results

RANDOM_STEPS = 5
HALF_FOV = math.radians(30)  # the Matterport simulator's 60-degree horizontal field of view
TURN = math.radians(30)  # one "turn right" of the R2R action space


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


def forward_candidate(cand_headings: np.ndarray, heading: float) -> int:
    """Candidate index (1-based) of R2R's "forward": the neighbour nearest the view centre, turning right
    30 degrees until one is within the field of view; STOP when the viewpoint has no neighbour."""
    for k in range(round(2 * math.pi / TURN)):
        off = np.abs(wrap_angle(cand_headings - (heading + k * TURN)))
        if len(off) and off.min() <= HALF_FOV:
            return int(off.argmin()) + 1
    return STOP


def run_random_heading(env: PanoramicEnv, episodes: list, rng: np.random.Generator,
                       steps: int = RANDOM_STEPS, batch: int = 256) -> list[dict]:
    results = []
    for i in range(0, len(episodes), batch):
        chunk = episodes[i:i + batch]
        env.reset(chunk, headings=[float(h) for h in rng.uniform(0, 2 * math.pi, len(chunk))])
        for _ in range(steps):
            env.step([forward_candidate(env.candidates(st.episode.scan, st.node).heading, st.heading)
                      for st in env.states])
        env.step(np.zeros(len(chunk), int))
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
    ap.add_argument("--splits", nargs="+", default=list(SPLITS))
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
    heading_rng = np.random.default_rng([args.seed, 1])  # its own stream: the walker's draws stay as they were
    summary: dict[str, dict] = {}
    text = []
    for split in args.splits:
        eps = ds.splits[split]
        rows = {}
        agents = (("random walker", "random", run_random_walker(env, eps, rng)),
                  ("random heading (R2R protocol)", "heading", run_random_heading(env, eps, heading_rng)),
                  ("shortest-path oracle", "oracle", run_oracle(env, eps)))
        for name, key, res in agents:
            rows[name], _ = evaluate(parse_results(None, res), ds, split)
            if args.out:
                args.out.mkdir(parents=True, exist_ok=True)
                (args.out / f"{key}_{split}_results.json").write_text(json.dumps(res))
        summary[split] = rows
        text.append(format_table(rows, title=split))
    print("\n\n".join(text))
    if args.out:
        (args.out / "baselines.json").write_text(json.dumps(summary, indent=1))
        (args.out / "baselines.md").write_text("\n\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
