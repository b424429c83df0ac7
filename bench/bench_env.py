"""Benchmark: environment throughput (agent-steps/s, batch 64) at D = the default and D = 2048, and load time.

Also the start-up cost of 100 houses' graphs: reading 100 connectivity files against computing
their all-pairs shortest paths (the issue asks that the latter not dominate start-up).

Prints the figures and writes JSON. Medians over repeats measured in one run; absolute numbers drift
on shared machines, so compare the ratios. Usage:
    python bench/bench_env.py --data data/default --out bench/out/env.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from rcm_core.conventions import SPLITS
from rcm_core.dataset import R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.graph import NavGraph
from rcm_core.r2r_io import write_connectivity
from rcm_world.generate import PRESETS, connectivity_records, generate, scan_id
from rcm_world.layout import build_house


def load(data: Path, repeats: int = 3) -> tuple[R2RDataset, float, float]:
    """The dataset, its load time, and the part of it spent on all-pairs shortest paths (medians)."""
    totals, paths = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        ds = R2RDataset(data, SPLITS)
        t_paths = time.perf_counter()
        for g in ds.graphs.values():
            g.distances  # noqa: B018  (all-pairs distances are part of being ready)
        end = time.perf_counter()
        totals.append(end - t)
        paths.append(end - t_paths)
    return ds, statistics.median(totals), statistics.median(paths)


def throughput(ds: R2RDataset, batch: int, repeats: int, seed: int = 0) -> dict:
    env = PanoramicEnv(ds)
    rng = np.random.default_rng(seed)
    eps = ds.splits["train"]
    rates = []
    for _ in range(repeats):
        chosen = [eps[int(i)] for i in rng.integers(len(eps), size=batch)]
        t = time.perf_counter()
        obs = env.reset(chosen)
        steps = 0
        while not env.all_done:
            n = obs.cand_mask.sum(1) - 1
            act = np.where(obs.done, 0, 1 + (rng.random(batch) * n).astype(int))
            steps += int((~obs.done).sum())
            obs = env.step(act)
        rates.append(steps / (time.perf_counter() - t))
    return {"batch": batch, "repeats": repeats, "agent_steps_per_s_median": statistics.median(rates),
            "agent_steps_per_s_min": min(rates), "agent_steps_per_s_max": max(rates)}


def hundred_houses(houses: int = 100, repeats: int = 3) -> dict:
    """Seconds to read `houses` connectivity files and to solve their all-pairs shortest paths."""
    with tempfile.TemporaryDirectory() as tmp:
        scans = [scan_id(0, i) for i in range(houses)]
        sizes = []
        for i, scan in enumerate(scans):
            records = connectivity_records(build_house(scan, np.random.default_rng([0, i])))
            sizes.append(sum(r.included for r in records))
            write_connectivity(Path(tmp) / f"{scan}_connectivity.json", records)
        read, solve = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            graphs = [NavGraph.load(Path(tmp), scan) for scan in scans]
            read.append(time.perf_counter() - t)
            t = time.perf_counter()
            for g in graphs:
                g.distances  # noqa: B018  (solved once, here)
            solve.append(time.perf_counter() - t)
    r, s = statistics.median(read), statistics.median(solve)
    return {"houses": houses, "viewpoints": sum(sizes), "repeats": repeats, "read_seconds_median": r,
            "shortest_paths_seconds_median": s, "shortest_paths_share_of_startup": s / (r + s)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--out", type=Path, default=Path("bench/out/env.json"))
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--skip-2048", action="store_true")
    args = ap.parse_args()
    report: dict = {"machine": platform.processor() or platform.machine(), "python": platform.python_version()}
    report["graphs_100_houses"] = hundred = hundred_houses()
    ds, seconds, paths = load(args.data)
    report[f"D{ds.feature_dim}"] = {"load_seconds": seconds, "shortest_paths_seconds": paths,
                                    "viewpoints": len(ds.feature_index),
                                    "feature_file": str(ds.feature_file), **throughput(ds, args.batch, args.repeats)}
    del ds
    if not args.skip_2048:
        with tempfile.TemporaryDirectory() as tmp:
            preset = replace(PRESETS["default"], render=replace(PRESETS["default"].render, feature_dim=2048))
            t = time.perf_counter()
            generate(Path(tmp), preset, seed=0, feature_format="hdf5", verbose=False)
            gen = time.perf_counter() - t
            ds, seconds, paths = load(Path(tmp))
            report["D2048"] = {"load_seconds": seconds, "shortest_paths_seconds": paths,
                               "generation_seconds": gen, "format": "hdf5",
                               "viewpoints": len(ds.feature_index), **throughput(ds, args.batch, args.repeats)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"100 houses ({hundred['viewpoints']} viewpoints): read {hundred['read_seconds_median']:.2f} s, "
          f"all-pairs shortest paths {hundred['shortest_paths_seconds_median']:.2f} s "
          f"({100 * hundred['shortest_paths_share_of_startup']:.0f} % of the two)")
    for key, val in report.items():
        if key.startswith("D"):
            print(f"{key}: load {val['load_seconds']:.2f} s (shortest paths {val['shortest_paths_seconds']:.2f} s), "
                  f"{val['agent_steps_per_s_median']:.0f} agent-steps/s "
                  f"(batch {val['batch']}, median of {val['repeats']})")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
