"""Benchmark of training throughput, in one run: episodes per second of the supervised stage (also with
supervised.names_contrast = 1, and its cost as a ratio to the plain stage), the RL
stage (sampling, critic scores, loss, update) and greedy evaluation of val_unseen (the shipped
navigator where its D fits, else an untrained one), at D = the default world's and
D = 2048, in each precision; the achieved GFLOP/s as a fraction of this machine's fp32 and bf16
matmul rates, measured in the same run on the trainer's own matmul shapes. Prints, writes JSON.

    python bench/bench_train.py --data data/default --out bench/out/train.json

Run it on an idle machine: under load the matmul rates collapse and the ratios mean nothing.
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
import torch
from rcm_core.checkpoint import read_checkpoint
from rcm_core.model import native_bf16
from rcm_trainer.context import Context, batches
from rcm_trainer.critic_stage import critic_scores
from rcm_trainer.reinforce import advantages, reinforce_loss
from rcm_trainer.supervised import sl_loss
from rcm_world.generate import PRESETS, generate
from torch.utils.flop_counter import FlopCounterMode

from rcm_trainer.config import load_config

SHIPPED = Path(__file__).resolve().parents[1] / "src/rcm_navigator_node/rcm_navigator_node/assets/navigator_default.pt"
# (m, k, n) of the trainer's big matmuls: panorama keys, textual keys, the LSTM cell's input projection
SHAPES = ((2304, 640, 256), (4096, 512, 512), (1024, 1280, 2048), (2048, 2048, 2048))


def matmul_rates(bf16: bool, repeats: int = 20) -> dict:
    """GFLOP/s of fp32 matmuls at SHAPES (median of `repeats`), and of bf16 ones where `bf16` (the CPU
    runs bf16 natively): elsewhere torch emulates them on one thread (minutes per shape), and the trainer's
    `precision: auto` runs fp32 there anyway."""
    out = {}
    for dtype in (torch.float32, torch.bfloat16) if bf16 else (torch.float32,):
        rates = {}
        for m, k, n in SHAPES:
            a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
            a @ b
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                a @ b
                times.append(time.perf_counter() - t)
            rates[f"{m}x{k}x{n}"] = 2 * m * k * n / statistics.median(times) / 1e9
        out["fp32" if dtype == torch.float32 else "bf16"] = {"shapes": rates, "best": max(rates.values())}
    return out


def _timed(step, iterations: int) -> tuple[float, float]:
    """(median seconds of `step`, GFLOP counted in one run of it) after one warm-up."""
    step()
    with FlopCounterMode(display=False) as counter:
        step()
    times = []
    for _ in range(iterations):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return statistics.median(times), counter.get_total_flops() / 1e9


def bench(data: Path, out: Path, iterations: int, precision: str, batch: int) -> dict:
    ctx = Context.create(load_config(None, [f"common.data={data}", f"common.out={out}", "common.progress=false",
                                            f"common.precision={precision}", f"common.batch_size={batch}"]))
    nav, critic = ctx.new_navigator(), ctx.new_critic()
    critic.eval()
    agent = ctx.agent(nav)
    opt = ctx.optimizer(nav, 1e-4, ctx.cfg.supervised.weight_decay)
    it = batches(ctx.dataset.splits["train"], batch, ctx.rng("bench"))
    gen = torch.Generator().manual_seed(0)

    swap_rng = np.random.default_rng(0)

    def sl_step(names_contrast: float = 0.0) -> None:
        loss = sl_loss(agent, ctx, next(it), names_contrast=names_contrast, swap_rng=swap_rng)
        opt.zero_grad()
        loss.backward()
        opt.step()

    def rl_step() -> None:
        episodes = next(it)
        ro = agent.rollout(ctx.env, episodes, "sample", generator=gen, record_critic=True)
        r = critic_scores(ctx, critic, ro.critic_inputs(), [e.instruction for e in episodes]).numpy()
        loss = reinforce_loss(ro, advantages(ro, r, ctx.cfg.rl), ctx.device)
        opt.zero_grad()
        loss.backward()
        opt.step()

    split = ctx.dataset.splits["val_unseen"]
    # Greedy evaluation of a trained navigator where one fits (an untrained one stops early at random,
    # which would flatter the figure): the shipped checkpoint was trained on the default world.
    evaluated, eval_model = nav, "untrained"
    if SHIPPED.is_file() and read_checkpoint(SHIPPED, "navigator")["feature_dim"] == ctx.dataset.feature_dim:
        evaluated, eval_model = ctx.load_navigator(SHIPPED).float(), "shipped navigator"
    eval_agent = ctx.agent(evaluated)
    steps: list[float] = []

    def eval_split() -> None:
        evaluated.eval()
        with torch.no_grad():
            results = eval_agent.rollout_all(ctx.env, split, "greedy")
        steps.append(sum(len(r["trajectory"]) - 1 for r in results) / len(results))

    result = {"feature_dim": ctx.dataset.feature_dim, "precision": ctx.precision, "batch": batch,
              "eval_model": eval_model}
    for name, step, episodes in (("supervised", sl_step, batch),
                                 ("supervised_names_contrast", lambda: sl_step(1.0), batch), ("rl", rl_step, batch),
                                 ("greedy_eval", eval_split, len(split))):
        seconds, gflop = _timed(step, iterations if name != "greedy_eval" else max(2, iterations // 2))
        result[name] = {"episodes_per_s": episodes / seconds, "seconds_median": seconds, "episodes": episodes,
                        "gflop": gflop, "achieved_gflops": gflop / seconds}
    result["greedy_eval"]["mean_moves_per_episode"] = steps[-1]
    return result


def _cpu_model() -> str:
    """The CPU's model name (Linux), so that figures from different machines are told apart."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--out", type=Path, default=Path("bench/out/train.json"))
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--precisions", nargs="+", help="default: fp32, and bf16 where the CPU runs it natively")
    ap.add_argument("--skip-2048", action="store_true", help="only the default world's D")
    args = ap.parse_args()
    native = native_bf16("cpu")
    if not args.precisions:
        args.precisions = ["fp32", "bf16"] if native else ["fp32"]
    torch.set_num_threads(2)
    rates = matmul_rates(native)
    report = {"machine": platform.processor() or platform.machine(), "cpu": _cpu_model(),
              "native_bf16": native, "threads": torch.get_num_threads(),
              "torch": torch.__version__, "matmul_gflops": rates, "runs": []}
    bf16_best = rates["bf16"]["best"] if "bf16" in rates else None
    print(f"matmul GFLOP/s at the trainer's shapes: fp32 best {rates['fp32']['best']:.0f}, bf16 best "
          + (f"{bf16_best:.0f}" if bf16_best else "- (no native bf16 on this CPU)"))
    with tempfile.TemporaryDirectory() as tmp:
        worlds = [args.data]
        if not args.skip_2048:
            d2048 = Path(tmp) / "d2048"
            preset = PRESETS["default"]
            generate(d2048, replace(preset, render=replace(preset.render, feature_dim=2048)), feature_format="hdf5",
                     verbose=False)
            worlds.append(d2048)
        for k, world in enumerate(worlds):
            for precision in args.precisions:
                run = bench(world, Path(tmp) / f"run{k}{precision}", args.iterations, precision, args.batch)
                report["runs"].append(run)
                run["names_contrast_cost"] = (run["supervised_names_contrast"]["seconds_median"]
                                              / run["supervised"]["seconds_median"])
                for stage in ("supervised", "supervised_names_contrast", "rl", "greedy_eval"):
                    r = run[stage]
                    r["fraction_of_fp32_matmul"] = r["achieved_gflops"] / rates["fp32"]["best"]
                    r["fraction_of_bf16_matmul"] = r["achieved_gflops"] / bf16_best if bf16_best else None
                    print(f"D={run['feature_dim']} {precision} {stage}: {r['episodes_per_s']:.1f} episodes/s, "
                          f"{r['achieved_gflops']:.0f} GFLOP/s = {100 * r['fraction_of_fp32_matmul']:.0f}% of fp32"
                          + (f" / {100 * r['fraction_of_bf16_matmul']:.0f}% of bf16" if bf16_best else "")
                          + " matmul", flush=True)
                print(f"D={run['feature_dim']} {precision}: the names contrast costs {run['names_contrast_cost']:.2f}x "
                      "a supervised iteration", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
