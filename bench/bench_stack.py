"""Benchmark of the ROS 2 stack: per-step decision latency through the graph (observation published ->
move received, p50 / p99) at D = the default and D = 2048, episodes per second through the whole stack,
node start-up to ready, and the same step's in-process model time for comparison; and, with the shipped
checkpoints on the default world, greedy against beam mode (an episode's first decision holds the search
and the critic service call). Prints and writes JSON.

    python bench/bench_stack.py --out bench/out/stack.json [--data data/default]
Latency models are the paper-sized navigator and critic, untrained (timing does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from rcm_bringup.demo import navigator_params, run_stack
from rcm_navigator_node.decider import Decider
from rcm_sim_node.simulator import Simulator
from rcm_trainer.context import Context
from rcm_world.generate import PRESETS, generate

from rcm_trainer.config import load_config


def _ready_seconds(log: Path) -> float | None:
    """Process start (first log line of rclpy is later) to the node's 'ready' line, from the log stamps."""
    text = log.read_text()
    stamps = re.findall(r"\[(\d+\.\d+)\] \[\w+\]: ready", text)
    return float(stamps[0]) if stamps else None


def _first_and_rest(latencies: list[float], episodes: list[dict]) -> tuple[list[float], list[float]]:
    """Split the per-decision latencies (in order) into each episode's first decision and the others."""
    first, rest, i = [], [], 0
    for e in episodes:
        n = int(e["steps"]) + (e["status"] == "stopped")  # decisions answered: moves plus a final STOP
        first += latencies[i:i + 1]
        rest += latencies[i + 1:i + n]
        i += n
    return first, rest


def _ms(values: list[float], q: float) -> float:
    """The q-th percentile in ms; NaN for none (an untrained navigator may stop at every first step)."""
    return float(np.percentile(values, q) * 1e3) if values else float("nan")


def bench_beam(data: Path, episodes: int, work: Path) -> dict:
    """The shipped checkpoints on the default world, greedy and beam mode over the same episodes."""
    out = {}
    for mode in ("greedy", "beam"):
        run = run_stack(data, "val_unseen", episodes, work / f"beam_{mode}", record=False,
                        extra_navigator=navigator_params(mode, data, "val_unseen"))
        first, rest = _first_and_rest(run["decision_latency_s"], run["episodes"])
        out[mode] = {"first_decision_ms_p50": statistics.median(first) * 1e3,
                     "later_decisions_ms_p50": statistics.median(rest) * 1e3 if rest else None,
                     "episodes_per_s": len(run["episodes"]) / run["wall_seconds"],
                     "success_rate": run["summary"]["success"], "path_length_m": run["summary"]["path_length"]}
    return out


def bench_dim(dim: int, episodes: int, work: Path) -> dict:
    preset = PRESETS["tiny"] if dim is None else replace(PRESETS["tiny"], render=replace(PRESETS["tiny"].render,
                                                                                     feature_dim=dim))
    data = work / f"world{dim}"
    generate(data, preset, seed=0, verbose=False)
    ctx = Context.create(load_config(None, [f"common.data={data}", f"common.out={work / f'ck{dim}'}"]))
    nav_path, critic_path = ctx.out / "nav.pt", ctx.out / "critic.pt"
    ctx.save(nav_path, "navigator", ctx.new_navigator())
    ctx.save(critic_path, "critic", ctx.new_critic())
    # in-process model time for the same kind of step
    sim = Simulator(ctx.dataset, "val_unseen", 10)
    torch.set_num_threads(1)  # as the navigator node runs it (its `threads` parameter)
    decider = Decider(nav_path)
    times = []
    for _ in range(3):
        obs = sim.start_next()
        if obs is None:
            break
        decider.announce(sim.announcement())
        while obs is not None:
            t = time.perf_counter()
            move = decider.decide(obs).move
            times.append(time.perf_counter() - t)
            obs = sim.apply(move)
        sim.finish("stopped")
    t0 = time.time()
    cycles = -(-episodes // len(ctx.dataset.splits["val_unseen"]))  # the tiny world's split, served again
    run = run_stack(data, "val_unseen", episodes, work / f"run{dim}", str(nav_path), str(critic_path), record=False,
                    extra_sim={"cycles": cycles})
    lat = np.array(run["decision_latency_s"])
    first, rest = _first_and_rest(run["decision_latency_s"], run["episodes"])
    ready = {name: _ready_seconds(run["logs"] / f"{name}.log") for name in ("sim", "navigator", "critic")}
    return {
        "feature_dim": dim, "episodes": len(run["episodes"]), "decisions": int(lat.size),
        "decision_latency_ms_p50": float(np.percentile(lat, 50) * 1e3),
        "decision_latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
        "first_decision_ms_p50": _ms(first, 50), "first_decision_ms_p99": _ms(first, 99),
        "later_decisions_ms_p50": _ms(rest, 50), "later_decisions_ms_p99": _ms(rest, 99),
        "in_process_model_ms_p50": statistics.median(times) * 1e3,
        "episodes_per_s": len(run["episodes"]) / run["wall_seconds"],
        "stack_wall_seconds": run["wall_seconds"],
        "startup_to_ready_s": {k: (v - t0 if v else None) for k, v in ready.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/stack.json"))
    ap.add_argument("--episodes", type=int, default=60, help="per feature size (the tiny world's 12, served again)")
    ap.add_argument("--data", type=Path, default=Path("data/default"),
                    help="the default world, for greedy vs beam mode with the shipped checkpoints")
    args = ap.parse_args()
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        for dim in (PRESETS["default"].render.feature_dim, 2048):
            report[f"D{dim}"] = bench_dim(dim, args.episodes, Path(tmp))
            r = report[f"D{dim}"]
            print(f"D={dim}: decision latency p50 {r['decision_latency_ms_p50']:.1f} ms, p99 "
                  f"{r['decision_latency_ms_p99']:.1f} ms; first of an episode p50 {r['first_decision_ms_p50']:.1f} / "
                  f"p99 {r['first_decision_ms_p99']:.1f} ms, later p50 {r['later_decisions_ms_p50']:.1f} / p99 "
                  f"{r['later_decisions_ms_p99']:.1f} ms (in-process model {r['in_process_model_ms_p50']:.1f} ms); "
                  f"{r['episodes_per_s']:.2f} episodes/s; ready after {r['startup_to_ready_s']}")
        if (args.data / "connectivity" / "scans.txt").exists():
            report["beam_mode"] = bench_beam(args.data, args.episodes, Path(tmp))
            for mode, r in report["beam_mode"].items():
                later = r["later_decisions_ms_p50"]
                print(f"shipped models, {mode}: first decision p50 {r['first_decision_ms_p50']:.1f} ms, later "
                      f"decisions p50 {'-' if later is None else f'{later:.1f}'} ms; "
                      f"{r['episodes_per_s']:.2f} episodes/s; SR {100 * r['success_rate']:.0f} %, "
                      f"PL {r['path_length_m']:.1f} m")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
