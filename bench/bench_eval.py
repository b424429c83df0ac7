"""Benchmark of one in-stage evaluation (greedy rollouts of val_seen and val_unseen, then the official
metrics), as `Context.evaluate_navigator` runs it at every `common.eval_every`: the rollouts with and
without the panorama-key cache (rcm_core.panorama_keys), and the metrics with their row-by-row DTW
against the full-table DTW computed twice per episode (nDTW and SDTW each ran one before). Each pair
is interleaved in one run, at one thread (a lane's share of two cores) and two; medians over the
repeats; the cached and uncached rollouts must give the same trajectories, and both metric paths the
same scores, or the benchmark fails. Prints, writes JSON.

    python bench/bench_eval.py --data data/default --out bench/out/eval.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rcm_core import metrics

NAVIGATOR = (Path(__file__).resolve().parents[1]
             / "src/rcm_navigator_node/rcm_navigator_node/assets/navigator_default.pt")
SPLITS = ("val_seen", "val_unseen")


def full_table_dtw(pred, ref, dist) -> float:
    """DTW as the metrics computed it before: a numpy (n + 1) x (m + 1) table, element by element."""
    n, m = len(pred), len(ref)
    table = np.full((n + 1, m + 1), np.inf)
    table[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            table[i, j] = dist(pred[i - 1], ref[j - 1]) + min(table[i - 1, j], table[i, j - 1], table[i - 1, j - 1])
    return float(table[n, m])


def metrics_before(results, dataset, split):
    """`metrics.evaluate` with the full-table DTW, once for nDTW and again inside SDTW."""
    row_dtw, sdtw = metrics.dtw, metrics.sdtw
    metrics.dtw = full_table_dtw
    metrics.sdtw = lambda pred, ref, dist, threshold=metrics.SUCCESS_DISTANCE, ndtw_value=None: sdtw(
        pred, ref, dist, threshold)
    try:
        return metrics.evaluate(results, dataset, split)
    finally:
        metrics.dtw, metrics.sdtw = row_dtw, sdtw


def timed(fn: Callable[[], object]) -> tuple[float, object]:
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--checkpoint", type=Path, default=NAVIGATOR)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=Path("bench/out/eval.json"))
    args = ap.parse_args()

    from rcm_trainer.context import Context

    from rcm_trainer.config import load_config

    report = {"machine": platform.processor() or platform.machine(), "torch": torch.__version__,
              "checkpoint": args.checkpoint.name, "repeats": args.repeats, "threads": {}}
    with tempfile.TemporaryDirectory() as tmp:
        ctx = Context.create(load_config(None, [f"common.data={args.data}", f"common.out={tmp}",
                                                "common.progress=false"]))
        model = ctx.load_navigator(args.checkpoint).eval()
        agent = ctx.agent(model)
        report["precision"] = ctx.precision
        for threads in args.threads:
            torch.set_num_threads(threads)
            times: dict[str, list[float]] = {}
            for rep in range(args.repeats + 1):  # the first round warms up and is not counted
                for split in SPLITS:
                    eps = ctx.dataset.splits[split]
                    with torch.no_grad():
                        t_plain, plain = timed(lambda e=eps: agent.rollout_all(ctx.env, e, cache_keys=False))
                        t_cached, cached = timed(lambda e=eps: agent.rollout_all(ctx.env, e))
                    if cached != plain:
                        raise SystemExit(f"bench_eval: the cached rollout of {split} walks differently")
                    res = metrics.parse_results(None, plain)
                    t_before, before = timed(lambda r=res, s=split: metrics_before(r, ctx.dataset, s))
                    t_after, after = timed(lambda r=res, s=split: metrics.evaluate(r, ctx.dataset, s))
                    if [s.as_dict() for s in before[1]] != [s.as_dict() for s in after[1]]:
                        raise SystemExit(f"bench_eval: the metrics of {split} differ between the DTWs")
                    if rep:
                        for key, t in (("rollout, keys every decision", t_plain), ("rollout, cached keys", t_cached),
                                       ("metrics, full-table DTW twice", t_before),
                                       ("metrics, row-by-row DTW once", t_after)):
                            times.setdefault(f"{split} {key}", []).append(t)
            med = {k: statistics.median(v) for k, v in times.items()}
            before = sum(med[f"{s} rollout, keys every decision"] + med[f"{s} metrics, full-table DTW twice"]
                         for s in SPLITS)
            after = sum(med[f"{s} rollout, cached keys"] + med[f"{s} metrics, row-by-row DTW once"] for s in SPLITS)
            report["threads"][str(threads)] = {"median_s": med, "evaluation_before_s": before,
                                               "evaluation_after_s": after, "ratio": before / after}
            print(f"threads {threads}:")
            for k, v in med.items():
                print(f"  {k:48s} {v:7.3f} s")
            print(f"  one evaluation (both splits): {before:.2f} s -> {after:.2f} s, {before / after:.2f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
