"""Benchmark of how two cores are best spent on the trainer's steps: one process at two threads, or
two processes at one thread each, side by side. For the supervised step, the RL step (sampled
rollout, R_intr from the critic, REINFORCE) and the critic's teacher-forced step, each a full
forward + backward + optimizer step at batch 64 in the default precision, and for one greedy
evaluation of val_unseen: steps per second alone at 2 threads, alone at 1 thread, and of both
processes together when two run side by side at 1 thread each. Medians of the timed steps; prints,
writes JSON.

    python bench/bench_lanes.py --data data/default --out bench/out/lanes.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import tempfile
import time
from pathlib import Path

KINDS = ("supervised", "rl", "critic", "evaluate val_unseen")


def worker(data: str, kind: str, threads: int, steps: int, warmup: int, start, queue) -> None:
    """Build a context at `threads`, warm up, wait for the others, then time `steps` steps of `kind`."""
    import torch
    from rcm_core.critic import token_nll
    from rcm_trainer.context import Context, batches
    from rcm_trainer.critic_stage import teacher_trajectories, token_batch
    from rcm_trainer.reinforce import rl_loss
    from rcm_trainer.supervised import sl_loss

    from rcm_trainer.config import load_config

    with tempfile.TemporaryDirectory() as tmp:
        ctx = Context.create(load_config(None, [f"common.data={data}", f"common.out={tmp}",
                                                "common.progress=false", f"common.threads={threads}"]))
        nav, critic = ctx.new_navigator(), ctx.new_critic().eval()
        agent = ctx.agent(nav)
        it = batches(ctx.dataset.splits["train"], ctx.cfg.common.batch_size, ctx.rng("bench"))
        gen = torch.Generator().manual_seed(0)
        trained = critic if kind == "critic" else nav
        opt = ctx.optimizer(trained, 1e-4, 5e-4)

        def loss() -> torch.Tensor:
            batch = next(it)
            if kind == "supervised":
                return sl_loss(agent, ctx, batch)
            if kind == "rl":
                return rl_loss(ctx, agent, critic, batch, gen, ctx.cfg.rl)[0]
            tokens, lengths = token_batch(ctx, [e.instruction for e in batch])
            panoramas, actions, n = teacher_trajectories(ctx.env, batch, ctx.device)
            with ctx.autocast():
                return token_nll(critic.token_log_probs(panoramas, actions, n, tokens, lengths), lengths)

        def one() -> None:
            if kind.startswith("evaluate"):
                ctx.evaluate_navigator(nav, "val_unseen")
                return
            trained.train()  # the RL step's critic stays in eval mode, as in the stage
            value = loss()
            opt.zero_grad()
            value.backward()
            opt.step()

        for _ in range(warmup):
            one()
        start.wait()
        times = []
        t0 = time.perf_counter()
        for _ in range(steps):
            t = time.perf_counter()
            one()
            times.append(time.perf_counter() - t)
        queue.put({"median_s": statistics.median(times), "wall_s": time.perf_counter() - t0, "steps": steps})


def run(data: str, kind: str, threads: int, processes: int, steps: int, warmup: int) -> dict:
    """`processes` workers of `kind` at `threads` each, started together: steps per second of them all."""
    spawn = mp.get_context("spawn")  # a fresh interpreter each: no OpenMP pool inherited
    start, queue = spawn.Barrier(processes), spawn.Queue()
    procs = [spawn.Process(target=worker, args=(data, kind, threads, steps, warmup, start, queue))
             for _ in range(processes)]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
        if p.exitcode:
            raise SystemExit(f"bench_lanes: a {kind} worker exited with {p.exitcode}")
    return {"threads": threads, "processes": processes,
            "median_step_s": statistics.median(r["median_s"] for r in results),
            "steps_per_s": sum(r["steps"] for r in results) / max(r["wall_s"] for r in results)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--out", type=Path, default=Path("bench/out/lanes.json"))
    ap.add_argument("--steps", type=int, default=30, help="timed steps per process (evaluations: a fifth)")
    ap.add_argument("--warmup", type=int, default=3)
    args = ap.parse_args()
    report = {"data": str(args.data), "steps": args.steps, "kinds": {}}
    for kind in KINDS:
        steps = max(2, args.steps // 5) if kind.startswith("evaluate") else args.steps
        warmup = 1 if kind.startswith("evaluate") else args.warmup
        modes = {"alone, 2 threads": run(str(args.data), kind, 2, 1, steps, warmup),
                 "alone, 1 thread": run(str(args.data), kind, 1, 1, steps, warmup),
                 "side by side, 1 thread each": run(str(args.data), kind, 1, 2, steps, warmup)}
        base = modes["alone, 2 threads"]["steps_per_s"]
        for m in modes.values():
            m["throughput_vs_2_threads"] = m["steps_per_s"] / base
        report["kinds"][kind] = modes
        print(f"{kind}: " + "  ".join(f"{name} {m['median_step_s'] * 1e3:.0f} ms/step, "
                                      f"x{m['throughput_vs_2_threads']:.2f} throughput" for name, m in modes.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
