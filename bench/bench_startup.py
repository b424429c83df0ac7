"""Benchmark of the nodes' start-up: each node alone, from process start to its 'ready' line, and to its
exit on a bad parameter (the one-line refusal). Medians and spreads of `--runs` runs of each; prints and
writes JSON.

    python bench/bench_startup.py --out bench/out/startup.json [--data data/default] [--runs 5] [--src DIR]

`--src DIR` runs the nodes of another checkout's `src/` (its packages first on PYTHONPATH), to compare
two versions in one sitting.

The navigator and the critic load the shipped checkpoints; the simulator serves `--data` (the tiny world,
generated into a temporary folder, when that is absent). Each node runs alone in a domain of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rcm_bringup.launch import MODULES, Stack, free_domain_id, ros_env, wait_for
from rcm_world.generate import PRESETS, generate

# a parameter each node refuses (out of its range), and what the node must say
BAD = {"sim": ("max_steps:=0", "parameter max_steps"), "navigator": ("beam_size:=65", "parameter beam_size"),
       "critic": ("threads:=0", "parameter threads")}


def time_to_ready(role: str, params: dict, work: Path, timeout: float = 120.0) -> float:
    stack = Stack(free_domain_id(), work / role)
    t0 = time.perf_counter()
    proc = stack.start(role, params)
    try:
        wait_for(lambda: "ready" in proc.output() or not proc.alive(), timeout, period=0.01)
        seconds = time.perf_counter() - t0
        if "ready" not in proc.output():
            raise SystemExit(f"bench_startup: {role} did not become ready:\n{proc.output()}")
        return seconds
    finally:
        stack.stop_all()


def time_to_refusal(role: str) -> float:
    param, needle = BAD[role]
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", MODULES[role], "--ros-args", "-p", param],
                         env=ros_env(free_domain_id()), capture_output=True, text=True, timeout=120)
    seconds = time.perf_counter() - t0
    if run.returncode != 1 or needle not in run.stderr:
        raise SystemExit(f"bench_startup: {role} did not refuse {param}: rc {run.returncode}, {run.stderr.strip()}")
    return seconds


def _summary(xs: list[float]) -> dict:
    return {"median_s": statistics.median(xs), "min_s": min(xs), "max_s": max(xs), "runs": xs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/startup.json"))
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--src", type=Path, help="another checkout's src/ whose nodes to time")
    args = ap.parse_args()
    if args.src:  # Stack and ros_env pass this environment on to the nodes
        packages = [str(p) for p in sorted(args.src.resolve().iterdir()) if (p / "setup.py").exists()]
        os.environ["PYTHONPATH"] = os.pathsep.join(packages + [os.environ.get("PYTHONPATH", "")])
    report: dict = {"runs": args.runs, "src": str(args.src or "this interpreter's packages")}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        data = args.data
        if not (data / "connectivity" / "scans.txt").exists():
            data = work / "tiny"
            generate(data, PRESETS["tiny"], seed=0, verbose=False)
        report["sim_data"] = str(data)
        params = {"sim": {"data_dir": str(data), "split": "val_unseen"}, "navigator": {}, "critic": {}}
        for role in ("sim", "navigator", "critic"):
            ready = [time_to_ready(role, params[role], work / str(k)) for k in range(args.runs)]
            refused = [time_to_refusal(role) for _ in range(args.runs)]
            r, f = _summary(ready), _summary(refused)
            report[role] = {"to_ready": r, "to_refusal": f, "refused_parameter": BAD[role][0]}
            print(f"{role}: ready after {r['median_s']:.2f} s (median of {args.runs}; "
                  f"{r['min_s']:.2f}-{r['max_s']:.2f}), refuses {BAD[role][0]} after "
                  f"{f['median_s']:.2f} s ({f['min_s']:.2f}-{f['max_s']:.2f})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
