"""Benchmark of training throughput: episodes per second of the supervised and the RL stage (batch 64,
paper-sized models) at D = the default and D = 2048, the achieved fraction of this machine's own dense
matmul throughput, and the whole pipeline's wall time (from results/pipeline_time.json). Prints, writes JSON.

    python bench/bench_train.py --data data/default --out bench/out/train.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
from rcm_core.rollout import NavigatorAgent
from rcm_trainer.context import Context, batches
from rcm_trainer.critic_stage import critic_scores
from rcm_trainer.reinforce import advantages, reinforce_loss
from rcm_trainer.supervised import sl_loss
from torch.utils.flop_counter import FlopCounterMode

from rcm_trainer.config import load_config


def matmul_gflops(n: int = 2048, repeats: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * n**3 / statistics.median(times) / 1e9


def bench(data: Path, out: Path, iterations: int) -> dict:
    ctx = Context.create(load_config(None, [f"common.data={data}", f"common.out={out}", "common.progress=false"]))
    nav, critic = ctx.new_navigator(), ctx.new_critic()
    agent = NavigatorAgent(nav, ctx.vocab)
    opt = ctx.optimizer(nav, 1e-4)
    it = batches(ctx.dataset.splits["train"], 64, ctx.rng("bench"))
    gen = torch.Generator().manual_seed(0)

    def sl_step() -> None:
        loss = sl_loss(agent, ctx, next(it))
        opt.zero_grad()
        loss.backward()
        opt.step()

    def rl_step() -> None:
        batch = next(it)
        ro = agent.rollout(ctx.env, batch, "sample", generator=gen, record_critic=True)
        r = critic_scores(ctx, critic, ro.critic_inputs(), [e.instruction for e in batch]).numpy()
        loss = reinforce_loss(ro, advantages(ro, r, ctx.cfg.rl), ctx.device)
        opt.zero_grad()
        loss.backward()
        opt.step()

    result = {"feature_dim": ctx.dataset.feature_dim}
    for name, step in (("supervised", sl_step), ("rl", rl_step)):
        step()  # warm-up
        with FlopCounterMode(display=False) as counter:
            t = time.perf_counter()
            step()
            counted = time.perf_counter() - t
        times = []
        for _ in range(iterations):
            t = time.perf_counter()
            step()
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        result[name] = {"episodes_per_s": 64 / med, "seconds_per_iteration_median": med,
                        "gflop_per_iteration": counter.get_total_flops() / 1e9,
                        "achieved_gflops": counter.get_total_flops() / 1e9 / med,
                        "flop_counted_iteration_seconds": counted}
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--out", type=Path, default=Path("bench/out/train.json"))
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--pipeline-time", type=Path, default=Path("results/pipeline_time.json"),
                    help="the pipeline_time.json of a timed `rcm_train pipeline` run")
    args = ap.parse_args()
    torch.set_num_threads(2)
    peak = matmul_gflops()
    report = {"matmul_gflops_fp32_2048": peak, "threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        report["default"] = bench(args.data, Path(tmp) / "a", args.iterations)
        from rcm_world.generate import PRESETS, generate
        d2048 = Path(tmp) / "d2048"
        preset = PRESETS["default"]
        generate(d2048, replace(preset, render=replace(preset.render, feature_dim=2048)), feature_format="hdf5",
                 verbose=False)
        report["D2048"] = bench(d2048, Path(tmp) / "b", args.iterations)
    for key in ("default", "D2048"):
        for stage in ("supervised", "rl"):
            r = report[key][stage]
            r["fraction_of_matmul_peak"] = r["achieved_gflops"] / peak
            print(f"D={report[key]['feature_dim']} {stage}: {r['episodes_per_s']:.1f} episodes/s, "
                  f"{r['achieved_gflops']:.1f} GFLOP/s = {100 * r['fraction_of_matmul_peak']:.1f}% of the "
                  f"{peak:.1f} GFLOP/s dense matmul")
    timing = args.pipeline_time
    if timing.exists():
        report["pipeline"] = json.loads(timing.read_text())
        print(f"pipeline: {report['pipeline']['wall_seconds']:.0f} s for seeds {report['pipeline']['seeds']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
