"""`rcm_demo`: the main job. Starts the simulator, navigator and critic nodes and the recorder as
separate processes (own domain id, loopback discovery), runs val_unseen episodes of the default world
with the shipped checkpoints (by default 20, drawn from the whole split), prints the metrics table,
writes the bag and a short report with a picture of one episode, and shuts everything down.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from rcm_core.metrics import SUMMARY_NAMES, format_table
from rcm_interfaces_py.results_log import read_results_log
from rcm_sim_node.simulator import EPISODE_ORDERS

from .launch import Stack, free_domain_id
from .replay import summary


def summarize_run(episodes: list[dict]) -> dict:
    keys = ("nav_error", "oracle_error", "success", "oracle_success", "path_length", "spl", "ndtw", "sdtw", "cls",
            "steps")
    out = {"episodes": len(episodes)}
    for k in keys:
        vals = [e[k] for e in episodes if not math.isnan(e[k])]
        out[k] = float(np.mean(vals)) if vals else math.nan
    scores = [e["critic_score"] for e in episodes if not math.isnan(e["critic_score"])]
    out["critic_score"] = float(np.mean(scores)) if scores else math.nan
    return out


def navigator_params(mode: str, data: Path, split: str) -> dict:
    """The navigator's parameters for a decision mode; beam mode searches the served world's map."""
    params = {"decision_mode": mode}
    if mode == "beam":
        params.update(map_data_dir=str(Path(data).resolve()), map_split=split)
    return params


def run_stack(data: Path, split: str, episodes: int, out: Path, navigator: str = "", critic: str = "",
              domain_id: int | None = None, record: bool = True, timeout: float = 600.0,
              extra_sim: dict | None = None, extra_navigator: dict | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    stack = Stack(domain_id or free_domain_id(), out / "logs")
    results_file = out / "results.jsonl"
    bag = out / "bag"
    if bag.exists():
        import shutil
        shutil.rmtree(bag)
    t0 = time.perf_counter()
    try:
        if record:
            stack.start("recorder", args=["-o", str(bag)])
        stack.start("critic", {"checkpoint": critic})
        stack.start("navigator", {"checkpoint": navigator, **(extra_navigator or {})})
        stack.start("sim", {"data_dir": str(data), "split": split, "num_episodes": episodes, "exit_when_done": True,
                            "results_file": str(results_file), "observers": int(record), "wait_for_critic": True,
                            **(extra_sim or {})})
        end = time.monotonic() + timeout
        code = None
        while code is None and time.monotonic() < end:
            code = stack.wait("sim", 0.5)
            for name, proc in stack.procs.items():  # a peer that died is an error now, not a timeout later
                if name != "sim" and not proc.alive():
                    raise RuntimeError(f"{name} exited with {proc.proc.returncode}: {proc.output()[-600:].strip()}")
        if code is None:
            raise RuntimeError(f"the simulator did not finish within {timeout:.0f} s; logs in {stack.log_dir}")
        if code != 0:
            raise RuntimeError(f"the simulator exited with {code}: {stack.procs['sim'].output()[-800:]}")
    finally:
        stack.stop_all()
    wall = time.perf_counter() - t0
    data_out = read_results_log(results_file)
    (out / "submission.json").write_text(json.dumps(data_out["results"]))  # what rcm_eval reads
    return {"summary": summarize_run(data_out["episodes"]), "episodes": data_out["episodes"],
            "results": data_out["results"], "bag": bag if record else None, "wall_seconds": wall,
            "decision_latency_s": data_out["decision_latency_s"], "published": data_out["published"],
            "logs": stack.log_dir, "domain_id": stack.domain_id}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rcm_demo", description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/default"))
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--order", choices=EPISODE_ORDERS, default="shuffled",
                    help="the simulator's episode_order: shuffled draws the episodes from the whole split; "
                         "sequential takes the split's first (one house's)")
    ap.add_argument("--navigator", default="", help="navigator checkpoint (default: the shipped one)")
    ap.add_argument("--critic", default="", help="critic checkpoint (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=Path("demo_out"))
    ap.add_argument("--domain-id", type=int)
    ap.add_argument("--decision-mode", choices=("greedy", "sample", "beam"), default="greedy",
                    help="the navigator's mode; beam searches the world's map and has the critic re-rank")
    args = ap.parse_args(argv)
    if not (args.data / "connectivity" / "scans.txt").exists():
        print(f"rcm_demo: no world at {args.data}; run `make world` (rcm_world --out {args.data})", file=sys.stderr)
        return 1
    try:
        run = run_stack(args.data, args.split, args.episodes, args.out, args.navigator, args.critic, args.domain_id,
                        extra_sim={"episode_order": args.order},
                        extra_navigator=navigator_params(args.decision_mode, args.data, args.split))
    except RuntimeError as e:
        print(f"rcm_demo: {e}", file=sys.stderr)
        return 1
    s = run["summary"]
    table = format_table({f"RCM navigator over DDS ({args.decision_mode})": s},
                         title=f"{args.split}, {s['episodes']} episodes, {args.order}")
    print(table)
    print(f"mean critic score: {s['critic_score']:.3f}; wall time {run['wall_seconds']:.1f} s; "
          f"domain id {run['domain_id']}")
    report = summary(run["bag"], args.out, args.data)
    text = report.read_text()
    report.write_text(f"# RCM demo\n\n{table}\n\nMean critic score {s['critic_score']:.3f}. Bag: `{run['bag']}`.\n\n"
                      + text.split("\n", 1)[1])
    (args.out / "metrics.json").write_text(json.dumps({"summary": s, "names": SUMMARY_NAMES,
                                                       "episodes": run["episodes"]}, indent=1, allow_nan=True))
    print(f"report: {report}\nbag: {run['bag']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
