"""`rcm_replay`: republish a recorded bag (original timing or as fast as possible) and/or summarise it.

`--summary` decodes the bag's episode results and writes a markdown report; with `--data` it also
draws a top-down picture of one episode (the reference path when the episode has one, the agent's
path, the rooms when the world ships scene files).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from rosbags.rosbag2 import Reader

from rcm_interfaces_py import topics as T


def read_results(bag: Path) -> list[dict]:
    """Episode results of a bag, decoded with the stack's own codec."""
    from rclpy.serialization import deserialize_message
    from rcm_interfaces_py.codecs import decode_result
    from std_msgs.msg import Float64MultiArray

    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/" + T.RESULT) or c.topic == T.RESULT]
        for _, stamp, raw in reader.messages(conns):
            res = decode_result(deserialize_message(bytes(raw), Float64MultiArray))
            out.append({"stamp": stamp, "episode": res.episode, "instr_id": res.instr_id, "status": res.status,
                        "reason": res.reason, "trajectory": res.trajectory, **res.metrics})
    return out


def topic_counts(bag: Path) -> dict[str, int]:
    with Reader(bag) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def summary(bag: Path, out: Path, data: Path | None = None) -> Path:
    results = read_results(bag)
    counts = topic_counts(bag)
    lines = [f"# Episode summary of {bag}", "", "| topic | messages |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in sorted(counts.items())]
    lines += ["", "| episode | instr_id | status | steps | NE (m) | success | SPL | critic score |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results:
        fmt = lambda v, p=2: "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{p}f}"  # noqa: E731
        lines.append(f"| {r['episode']} | {r['instr_id']} | {r['status']} | {int(r['steps'])} | {fmt(r['nav_error'])} "
                     f"| {fmt(r['success'], 0)} | {fmt(r['spl'])} | {fmt(r['critic_score'], 3)} |")
    out.mkdir(parents=True, exist_ok=True)
    if data is not None and results:
        picture = draw_one(results[0], data, out / "episode.png")
        if picture is not None:
            lines += ["", f"![episode {results[0]['instr_id']}]({picture.name})"]
    report = out / "summary.md"
    report.write_text("\n".join(lines) + "\n")
    return report


def draw_one(result: dict, data: Path, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rcm_core.dataset import Episode, R2RDataset
    from rcm_world.drawing import draw_episode

    splits = tuple(s for s in ("val_unseen", "val_seen", "test", "train") if (data / f"R2R_{s}.json").exists())
    ds = R2RDataset(data, splits, load_features=False)
    episode = next((e for s in splits for e in ds.splits[s] if e.instr_id == result["instr_id"]), None)
    if episode is None:  # a free-mode episode: no reference path
        scan = next((s for s in ds.all_scans if result["trajectory"][0] in ds.graph(s).index), None)
        if scan is None:
            return None
        episode = Episode(result["instr_id"], -1, scan, (result["trajectory"][0],), 0.0, "(free-mode instruction)")
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    draw_episode(ds, episode, result["trajectory"], ax, data / "scenes",
                       f"{result['instr_id']}: {result['status']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def replay(bag: Path, fast: bool, ros_args: list[str], wait_s: float = 5.0) -> int:
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    rclpy.init(args=["rcm_replay", *ros_args])
    node = rclpy.create_node("rcm_replay")
    sent = 0
    try:
        with Reader(bag) as reader:
            pubs = {}
            for c in reader.connections:
                cls = T.message_class(c.msgtype)
                if cls is None:
                    continue
                qos_list = c.ext.offered_qos_profiles
                latched = bool(qos_list) and qos_list[0].durability.name == "TRANSIENT_LOCAL"
                depth = qos_list[0].depth if qos_list else 10
                # Latched topics keep their recorded depth for late joiners; the others keep every message,
                # so a burst (--fast) is not overwritten in the history (KEEP_LAST drops under bursts).
                profile = QoSProfile(depth=max(depth, 1), reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL) if latched else \
                    QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
                pubs[c.id] = node.create_publisher(cls, c.topic.lstrip("/"), profile)
            end = time.monotonic() + wait_s  # discovery: give subscribers the chance to match first
            while time.monotonic() < end and not any(p.get_subscription_count() for p in pubs.values()):
                time.sleep(0.05)
            time.sleep(0.5)
            start_wall, start_bag = time.monotonic(), None
            for conn, stamp, raw in reader.messages():
                if conn.id not in pubs:
                    continue
                if not fast:
                    start_bag = stamp if start_bag is None else start_bag
                    delay = (stamp - start_bag) / 1e9 - (time.monotonic() - start_wall)
                    if delay > 0:
                        time.sleep(delay)
                pubs[conn.id].publish(bytes(raw))
                sent += 1
            time.sleep(0.5)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    print(f"rcm_replay: republished {sent} messages from {bag}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="rcm_replay", description=__doc__.splitlines()[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("--fast", action="store_true", help="as fast as possible instead of the original timing")
    ap.add_argument("--summary", type=Path, help="write summary.md (and episode.png with --data) to this folder")
    ap.add_argument("--data", type=Path, help="the world's data directory, for the drawing")
    ap.add_argument("--no-publish", action="store_true", help="only summarise")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds to wait for a subscriber before publishing")
    args, ros_args = ap.parse_known_args(argv[1:])
    if not (args.bag / "metadata.yaml").exists():
        print(f"rcm_replay: {args.bag} is not a rosbag2 folder (no metadata.yaml)", file=sys.stderr)
        return 1
    if args.summary:
        print(f"rcm_replay: wrote {summary(args.bag, args.summary, args.data)}")
    if not args.no_publish:
        return replay(args.bag, args.fast, ros_args, args.wait)
    return 0


if __name__ == "__main__":
    sys.exit(main())
