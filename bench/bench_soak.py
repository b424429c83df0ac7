"""Soak benchmark of the ROS 2 stack: thousands of dataset episodes through the simulator, navigator and
critic (separate processes, real DDS, a recorder optional), sampling each node's resident memory as
the run goes. Per-episode work must be constant: RSS flat after warm-up, the results file growing
by one line per episode. Prints and writes JSON.

    python bench/bench_soak.py --episodes 2000 --out bench/out/soak.json [--data data/default]

RSS is read from /proc/<pid>/status (VmRSS) every `--every` seconds; "start" is the first sample at
or after `--warmup` finished episodes (default: one pass over the split, by when every instruction
length and candidate count has been seen once and oneDNN's primitive caches hold their shapes), "end"
the last sample before the simulator exits. `--reanalyse soak.json` recomputes the figures from a
saved run's samples (e.g. with another warm-up).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

from rcm_bringup.launch import Stack, free_domain_id
from rcm_core.dataset import R2RDataset


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def count_lines(path: Path) -> int:
    if not path.exists():
        return 0
    with path.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))


NODES = ("sim", "navigator", "critic")


def rss_summary(samples: list[dict], warmup: int) -> dict:
    """RSS per node at the first sample after `warmup` finished episodes and at the last sample."""
    warm = next((s for s in samples if s["episodes"] >= warmup), samples[0])
    last = samples[-1]
    return {"warmup_episodes": warmup,
            "rss_mb": {n: {"start": warm[n], "end": last[n], "growth": last[n] - warm[n]} for n in NODES},
            "rss_start_at_episode": warm["episodes"], "rss_end_at_episode": last["episodes"]}


def soak(data: Path, split: str, episodes: int, work: Path, warmup: int, every: float, timeout: float) -> dict:
    n_split = len(R2RDataset(data, (split,), load_features=False).splits[split])
    results = work / "soak.jsonl"
    stack = Stack(free_domain_id(), work / "logs")
    nodes = NODES
    samples: list[dict] = []
    t0 = time.perf_counter()
    try:
        stack.start("critic")
        stack.start("navigator")
        stack.start("sim", {"data_dir": str(data), "split": split, "num_episodes": episodes,
                            "cycles": math.ceil(episodes / n_split), "exit_when_done": True,
                            "wait_for_critic": True, "results_file": str(results)})
        end = time.monotonic() + timeout
        while stack.wait("sim", every) is None:
            done = count_lines(results)
            samples.append({"t": time.perf_counter() - t0, "episodes": done,
                            **{n: rss_mb(stack.procs[n].proc.pid) for n in nodes},
                            "results_file_mb": results.stat().st_size / 1e6 if results.exists() else 0.0})
            if time.monotonic() > end:
                raise RuntimeError(f"soak did not finish within {timeout:.0f} s ({done} episodes)")
    finally:
        stack.stop_all()
    wall = time.perf_counter() - t0
    lines = results.read_text().splitlines()
    records = [json.loads(line) for line in lines]
    warmup = n_split if warmup < 0 else warmup
    latencies = [x for r in records for x in r["decision_latency_s"]]
    first = [r["decision_latency_s"][0] for r in records if r["decision_latency_s"]]
    later = [x for r in records for x in r["decision_latency_s"][1:]]
    statuses: dict[str, int] = {}
    for r in records:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1

    def pct(values: list[float], q: float) -> float:
        ordered = sorted(values)
        return 1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]

    return {
        "data": str(data), "split": split, "episodes": len(records), "statuses": statuses,
        "wall_seconds": wall, "episodes_per_s": len(records) / wall,
        **rss_summary(samples, warmup),
        "results_file_mb": results.stat().st_size / 1e6,
        "results_file_bytes_per_episode": results.stat().st_size / max(1, len(records)),
        "decision_latency_ms": {"p50": statistics.median(latencies) * 1e3, "p99": pct(latencies, 0.99),
                                "first_p50": statistics.median(first) * 1e3, "first_p99": pct(first, 0.99),
                                "later_p50": statistics.median(later) * 1e3, "later_p99": pct(later, 0.99)},
        "samples": samples,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=-1,
                    help="finished episodes before the start RSS sample (default -1: one pass over the split)")
    ap.add_argument("--reanalyse", type=Path, help="recompute the RSS figures of a saved soak.json")
    ap.add_argument("--every", type=float, default=2.0, help="seconds between RSS samples")
    ap.add_argument("--timeout", type=float, default=3600.0)
    ap.add_argument("--work", type=Path, default=Path("bench/out/soak_run"))
    ap.add_argument("--out", type=Path, default=Path("bench/out/soak.json"))
    args = ap.parse_args()
    if args.reanalyse:
        report = json.loads(args.reanalyse.read_text())
        warmup = args.warmup if args.warmup >= 0 else \
            len(R2RDataset(Path(report["data"]), (report["split"],), load_features=False).splits[report["split"]])
        report.update(rss_summary(report["samples"], warmup))
    else:
        args.work.mkdir(parents=True, exist_ok=True)
        report = soak(args.data, args.split, args.episodes, args.work, args.warmup, args.every, args.timeout)
    for n, r in report["rss_mb"].items():
        print(f"{n}: RSS {r['start']:.1f} MB at episode {report['rss_start_at_episode']} -> {r['end']:.1f} MB at "
              f"episode {report['rss_end_at_episode']} ({r['growth']:+.1f} MB)")
    lat = report["decision_latency_ms"]
    print(f"{report['episodes']} episodes in {report['wall_seconds']:.0f} s ({report['episodes_per_s']:.2f}/s), "
          f"statuses {report['statuses']}; results file {report['results_file_mb']:.2f} MB "
          f"({report['results_file_bytes_per_episode']:.0f} B per episode, appended)")
    print(f"decision latency p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms; first of an episode p50 "
          f"{lat['first_p50']:.1f} / p99 {lat['first_p99']:.1f} ms; later p50 {lat['later_p50']:.1f} / "
          f"p99 {lat['later_p99']:.1f} ms")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
