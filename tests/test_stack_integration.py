"""The ROS 2 stack as separate processes over real DDS (loopback, a domain id per test): dataset
episodes, parity with the offline evaluator, the recorder and replay, free mode, and the faults."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import next_domain_id
from rcm_bringup.demo import run_stack, summarize_run
from rcm_bringup.launch import Stack, ros_env, wait_for
from rcm_bringup.replay import read_results, topic_counts
from rcm_core.checkpoint import load_model
from rcm_core.dataset import R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_core.metrics import score_episode
from rcm_core.model import Navigator, NavigatorConfig
from rcm_core.rollout import NavigatorAgent
from rcm_interfaces_py.results_log import read_results_log


def offline_greedy(data: Path, checkpoint: Path, split: str, n: int) -> tuple[list[dict], dict[str, list[str]]]:
    ds = R2RDataset(data, (split,))
    model, vocab, _ = load_model(checkpoint, "navigator", Navigator, NavigatorConfig, ds.feature_dim)
    model.eval()
    eps = ds.splits[split][:n]
    with torch.no_grad():
        res = NavigatorAgent(model, vocab).rollout(PanoramicEnv(ds), eps, "greedy").results
    trajs = {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in res}
    return [score_episode(e, trajs[e.instr_id], ds).as_dict() for e in eps], trajs


def test_dataset_mode_parity_recorder_and_replay(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                 domain_id: int) -> None:
    n = len(R2RDataset(tiny_world, ("val_unseen",), load_features=False).splits["val_unseen"])
    run = run_stack(tiny_world, "val_unseen", n, tmp_path / "run", str(tiny_models["navigator"]),
                    str(tiny_models["critic"]), domain_id, timeout=180,
                    extra_sim={"critic_timeout_s": 10.0})  # a loaded CI machine can be slow to score
    eps = run["episodes"]
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(run["logs"].glob("*.log")))
    assert len(eps) == n and all(e["status"] in ("stopped", "step_limit") for e in eps), logs
    # parity: the same trajectories and metrics as the offline evaluator, greedy
    offline, trajs = offline_greedy(tiny_world, tiny_models["navigator"], "val_unseen", n)
    dds = {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in run["results"]}
    assert dds == trajs, logs
    want = summarize_run([{**o, "critic_score": math.nan} for o in offline])
    for key in ("nav_error", "success", "oracle_success", "path_length", "spl", "ndtw", "sdtw", "cls"):
        assert run["summary"][key] == pytest.approx(want[key], abs=1e-9), key
    assert all(0.0 <= e["critic_score"] <= 1.0 for e in eps), [e["critic_score"] for e in eps] + [logs]
    # the recorder: every topic, counts equal to what was published
    counts = {k.lstrip("/"): v for k, v in topic_counts(run["bag"]).items()}
    published = run["published"]
    decisions = sum(int(e["steps"]) + (e["status"] == "stopped") for e in eps)
    assert counts["observation"] == published["observation"] >= decisions, (counts, published, decisions, logs)
    assert counts["cmd_move"] == published["moves_received"] >= decisions, (counts, published, decisions, logs)
    for topic in ("episode", "episode_result", "trajectory"):
        assert counts[topic] == published[topic] == n, (topic, counts, published, logs)
    assert counts["critic_score"] == n, (counts, logs)
    # the recorder reported its matches: one report has the simulator's and the navigator's publishers
    reports = observer_reports(run["bag"])
    assert any(all(r.matched[t] >= 1 for t in ("observation", "cmd_move", "trajectory")) for r in reports), reports
    meta = (run["bag"] / "metadata.yaml").read_text()
    assert "version: 9" in meta and "mcap" in meta and "transient_local" in meta.lower().replace("durability: 1", "")
    assert [r["instr_id"] for r in read_results(run["bag"])] == [e["instr_id"] for e in eps]
    check_visualisation(run["bag"], tiny_world, run["results"])
    # replay as fast as possible into a fresh domain; a listener counts what arrives
    replay_domain = next_domain_id()
    listener = subprocess.Popen([sys.executable, "-c", LISTENER, "observation", "3"], env=ros_env(replay_domain),
                                stdout=subprocess.PIPE, text=True)
    time.sleep(2.0)
    rep = subprocess.run([sys.executable, "-m", "rcm_bringup.replay", str(run["bag"]), "--fast", "--summary",
                          str(tmp_path / "summary"), "--data", str(tiny_world)], env=ros_env(replay_domain),
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    out, _ = listener.communicate(timeout=60)
    assert int(out.strip()) == counts["observation"], (out, counts, rep.stdout, rep.stderr)
    assert (tmp_path / "summary" / "episode.png").stat().st_size > 1000
    assert "| 1 |" in (tmp_path / "summary" / "summary.md").read_text()


def observer_reports(bag: Path) -> list:
    """The recorder's observer_ready reports in a bag, decoded by the simulator's decoder."""
    from rcm_interfaces_py.codecs import decode_observer_report
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        return [decode_observer_report(store.deserialize_cdr(raw, conn.msgtype))
                for conn, _, raw in reader.messages() if conn.topic.lstrip("/") == "observer_ready"]


def check_visualisation(bag: Path, data: Path, results: list[dict]) -> None:
    """The bag's standard visualisation topics show the run: the poses follow the episodes'
    trajectories in order, the markers draw each house's whole graph, all stamped in frame map."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    ds = R2RDataset(data, ("val_unseen",), load_features=False)
    by_id = {e.instr_id: e for e in ds.splits["val_unseen"]}
    poses, markers, paths = [], [], []
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            topic = conn.topic.lstrip("/")
            if topic in ("pose", "map_markers", "path"):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                {"pose": poses, "map_markers": markers, "path": paths}[topic].append(msg)
    assert poses and markers and paths
    assert {p.header.frame_id for p in poses + markers[0].markers[:1] + paths} == {"map"}
    assert all(p.header.stamp.sec > 0 for p in poses)

    def collapse(points: list) -> list:
        return [p for k, p in enumerate(points) if k == 0 or not np.allclose(p, points[k - 1])]

    walked = []
    for r in results:
        g = ds.graph(by_id[r["instr_id"]].scan)
        walked += [g.positions[g.index[t[0]]] for t in r["trajectory"]]
    seen = [np.array([p.pose.position.x, p.pose.position.y, p.pose.position.z]) for p in poses]
    assert len(collapse(seen)) == len(collapse(walked)) and np.allclose(collapse(seen), collapse(walked))
    for array in markers:
        scan = array.markers[1].ns
        g = ds.graph(scan)
        spheres = next(m for m in array.markers if m.type == 7)  # SPHERE_LIST
        lines = next(m for m in array.markers if m.type == 5)  # LINE_LIST
        assert len(spheres.points) == len(g.ids)
        assert len(lines.points) == 2 * sum(len(n) for n in g.neighbors) // 2
        assert array.markers[0].action == 3  # DELETEALL: a new house replaces the last
        assert any(m.type == 9 and m.text for m in array.markers)  # room labels (TEXT_VIEW_FACING)
    assert {m.markers[1].ns for m in markers} == {by_id[r["instr_id"]].scan for r in results}


LISTENER = """
import sys, time, rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcm_interfaces_py import topics as T
rclpy.init()
node = rclpy.create_node('listener')
keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
count = [0]
last = [time.monotonic()]
def cb(msg):
    count[0] += 1
    last[0] = time.monotonic()
node.create_subscription(T.msg_class(sys.argv[1]), sys.argv[1], cb, keep_all)
idle = float(sys.argv[2])
start = time.monotonic()
while time.monotonic() - (last[0] if count[0] else start) < (idle if count[0] else 60):
    rclpy.spin_once(node, timeout_sec=0.05)
print(count[0])
node.destroy_node()
rclpy.shutdown()
"""


def _statuses(stack: Stack) -> str:
    return "\n".join(p.output() for p in stack.procs.values())


def test_free_mode_and_bad_instructions(tiny_world: Path, tiny_models: dict, tmp_path: Path, domain_id: int) -> None:
    stack = Stack(domain_id, tmp_path / "logs")
    env = ros_env(domain_id)
    try:
        stack.start("critic", {"checkpoint": str(tiny_models["critic"])})
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "mode": "free",
                            "wait_for_critic": True, "critic_timeout_s": 10.0,
                            "results_file": str(tmp_path / "free.json")})
        assert wait_for(lambda: "ready (free mode)" in stack.procs["sim"].output(), 60)
        assert wait_for(lambda: "ready:" in stack.procs["navigator"].output(), 60)
        assert wait_for(lambda: "ready:" in stack.procs["critic"].output(), 60)
        def say(text: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "rcm_bringup.say", text, "--timeout", str(timeout)],
                                  env=env, capture_output=True, text=True, timeout=90)

        ok = say("Walk past the sofa, turn left into the kitchen and stop by the fridge.")
        assert ok.returncode == 0, ok.stderr + _statuses(stack)
        assert "critic score 0." in ok.stdout and "moves" in ok.stdout
        for k, (bad, reason) in enumerate((("", "is empty"), ("   \t  ", "is empty"))):
            r = say(bad, timeout=5.0)
            assert r.returncode == 1 and "rejected instruction" in r.stderr  # no episode starts
            sim_log = stack.procs["sim"].output()
            assert sim_log.count(f"rejected instruction: instruction {reason}") >= 1 + k
        big = subprocess.run([sys.executable, "-c", PUBLISH], input="x" * 1_000_000, env=env, text=True, timeout=60)
        assert big.returncode == 0
        assert wait_for(lambda: "rejected instruction: instruction of 1000000 characters exceeds 4096"
                        in stack.procs["sim"].output(), 20)
        # control characters and non-ASCII text: normalised, reported, and served
        weird = subprocess.run([sys.executable, "-c", PUBLISH], input="Gehe zur Küche\x07 und\x00 halte an — 停止",
                               env=env, text=True, timeout=60)
        assert weird.returncode == 0
        assert wait_for(lambda: "instruction normalised" in stack.procs["sim"].output(), 20)
        # no word of it is in the vocabulary: the navigator refuses it, the episode ends as refused
        assert wait_for(lambda: "refusing episode 2 (free2): " in stack.procs["navigator"].output(), 20)
        assert wait_for(lambda: "(free2) refused" in stack.procs["sim"].output(), 30)
        again = say("Turn around and walk into the hallway.")
        assert again.returncode == 0
        done = read_results_log(tmp_path / "free.json")["episodes"]
        assert len(done) >= 3 and all(math.isnan(e["success"]) for e in done)  # no goal, no success metric
        assert all(p.alive() for p in stack.procs.values())
    finally:
        stack.stop_all()


PUBLISH = """
import sys, time, rclpy
from std_msgs.msg import String
from rcm_interfaces_py import topics as T
text = sys.stdin.read()
rclpy.init()
node = rclpy.create_node('publish_once')
pub = node.create_publisher(String, T.INSTRUCTION, T.qos(T.INSTRUCTION))
end = time.monotonic() + 10
while pub.get_subscription_count() < 1 and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
pub.publish(String(data=text))
time.sleep(2.0)
node.destroy_node()
rclpy.shutdown()
"""

BAD_MOVER = """
import sys, time, rclpy
from rcm_interfaces_py import topics as T
from rcm_interfaces_py.codecs import decode_observation, encode_move
from rcm_interfaces_py.messages import MoveCommand
rclpy.init()
node = rclpy.create_node('bad_mover')
pub = node.create_publisher(T.msg_class(T.MOVE), T.MOVE, T.qos(T.MOVE))
seen = []
node.create_subscription(T.msg_class(T.OBSERVATION), T.OBSERVATION, lambda m: seen.append(decode_observation(m)),
                         T.qos(T.OBSERVATION))
end = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
pub.publish(encode_move(MoveCommand(0, 0, 0)))  # before any episode (the sim waits 1 s once all are matched)
end = time.monotonic() + 60
while not seen and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
o = seen[-1]
for cmd in (MoveCommand(o.episode + 5, o.step, 0), MoveCommand(o.episode, o.step + 3, 0),
            MoveCommand(o.episode, o.step, len(o.candidates) + 1)):
    pub.publish(encode_move(cmd))
    time.sleep(0.2)
    rclpy.spin_once(node, timeout_sec=0.05)
pub.publish(encode_move(MoveCommand(o.episode, o.step, 0)))  # a valid STOP ends the episode
time.sleep(1.0)
node.destroy_node()
rclpy.shutdown()
"""


def test_bad_moves_wrong_features_and_absent_critic(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                    domain_id: int) -> None:
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 2,
                                  "move_timeout_s": 4.0, "critic_timeout_s": 0.5, "wait_for_navigator_s": 30.0,
                                  "exit_when_done": True, "results_file": str(tmp_path / "r.json")})
        mover = subprocess.Popen([sys.executable, "-c", BAD_MOVER], env=ros_env(domain_id))
        assert mover.wait(90) == 0
        assert stack.wait("sim", 60) == 0, sim.output()
    finally:
        stack.stop_all()
    log = sim.output()
    assert "arrived while no episode is running" in log or "no episode is running" in log
    assert "but episode 1 is running" in log
    assert "future move for step 3" in log
    assert "out of range" in log
    eps = read_results_log(tmp_path / "r.json")["episodes"]
    assert eps[0]["status"] == "stopped" and eps[0]["reason"] == "critic score missing"
    assert math.isnan(eps[0]["critic_score"]) and eps[0]["steps"] == 0
    assert eps[1]["status"] == "timeout" and eps[1]["success"] == 0.0  # nobody answered the second one
    assert "starting episode 3" not in log  # the last episode over, it finishes without waiting for a navigator


def test_wrong_feature_size_is_reported(tiny_models: dict, tmp_path: Path, domain_id: int) -> None:
    from dataclasses import replace

    from rcm_world.generate import PRESETS, generate
    world16 = tmp_path / "w16"
    generate(world16, replace(PRESETS["tiny"], render=replace(PRESETS["tiny"].render, feature_dim=16)), verbose=False)
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        sim = stack.start("sim", {"data_dir": str(world16), "split": "val_unseen", "num_episodes": 1,
                                  "move_timeout_s": 3.0, "critic_timeout_s": 0.2, "exit_when_done": True})
        assert stack.wait("sim", 90) == 0, sim.output()
        assert nav.alive()
    finally:
        stack.stop_all()
    assert "feature dimension 16, the loaded model expects 32" in nav.output()
    assert "timed out as failed" in sim.output()


def test_navigator_killed_mid_episode_then_restarted(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                    domain_id: int) -> None:
    stack = Stack(domain_id, tmp_path / "logs")
    results = tmp_path / "r.json"
    try:
        stack.start("critic", {"checkpoint": str(tiny_models["critic"])})
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 8,
                                  "move_timeout_s": 3.0, "exit_when_done": True, "results_file": str(results)})
        assert wait_for(lambda: "ready:" in nav.output(), 60)
        assert wait_for(lambda: results.exists() and results.read_text().strip(), 60)  # the first episode is served
        os.killpg(nav.proc.pid, signal.SIGKILL)
        nav.proc.wait()
        assert wait_for(lambda: "timed out as failed" in sim.output(), 30) or stack.wait("sim", 0) == 0
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])}, name="navigator2")
        assert stack.wait("sim", 120) == 0, sim.output()
    finally:
        stack.stop_all()
    eps = read_results_log(results)["episodes"]
    assert len(eps) == 8
    statuses = [e["status"] for e in eps]
    assert "timeout" in statuses
    assert statuses[-1] in ("stopped", "step_limit")  # served normally after the restart
    assert all(e["success"] == 0.0 for e in eps if e["status"] == "timeout")


def test_recorder_sigterm_leaves_a_readable_bag(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                domain_id: int) -> None:
    stack = Stack(domain_id, tmp_path / "logs")
    bag = tmp_path / "bag"
    try:
        rec = stack.start("recorder", args=["-o", str(bag)])
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 50,
                                  "critic_timeout_s": 0.1, "observers": 1})  # the recorder is an observer
        assert wait_for(lambda: "episode 2 " in sim.output(), 90), sim.output()
        rec.proc.send_signal(signal.SIGTERM)  # mid-run
        assert rec.proc.wait(30) == 0
    finally:
        stack.stop_all()
    counts = topic_counts(bag)
    assert counts["/observation"] > 0 and counts["/episode_result"] >= 2
    assert len(read_results(bag)) == counts["/episode_result"]
    assert np.isfinite([r["nav_error"] for r in read_results(bag)]).all()


SCORE_CLIENT = """
import json, sys
import numpy as np, rclpy
from rcm_msgs.srv import ScoreTrajectory
from rcm_interfaces_py.codecs import encode_trajectory
from rcm_interfaces_py.messages import CompletedTrajectory
from rcm_interfaces_py import topics as T
batches = json.loads(sys.stdin.read())
rclpy.init()
node = rclpy.create_node("score_client")
client = node.create_client(ScoreTrajectory, T.SCORE_SERVICE)
assert client.wait_for_service(timeout_sec=60)
out = []
for batch in batches:
    req = ScoreTrajectory.Request()
    req.trajectories = [encode_trajectory(CompletedTrajectory(0, "x", e["instruction"], ["a"], np.load(e["panos"]),
                                                              np.load(e["acts"]))) for e in batch]
    future = client.call_async(req)
    rclpy.spin_until_future_complete(node, future, timeout_sec=30)
    r = future.result()
    out.append({"ok": r.ok, "reason": r.reason, "scores": list(r.scores), "log_probs": list(r.log_probs),
                "tokens": [int(t) for t in r.tokens]})
print(json.dumps(out))
node.destroy_node()
rclpy.shutdown()
"""


def test_critic_scoring_service(tiny_models: dict, tmp_path: Path, domain_id: int) -> None:
    from rcm_critic_node.scorer import TrajectoryScorer

    scorer = TrajectoryScorer(tiny_models["critic"])
    f = scorer.feature_dim + 128
    rng = np.random.default_rng(1)
    entries, items = {}, []
    for name, t, dim, text in (("a", 3, f, "walk to the kitchen"), ("b", 6, f, "go up the stairs and stop"),
                               ("wrong", 2, f + 8, "stop")):
        p, a = rng.standard_normal((t, 36, dim)).astype(np.float32), rng.standard_normal((t, dim)).astype(np.float32)
        np.save(tmp_path / f"{name}_p.npy", p)
        np.save(tmp_path / f"{name}_a.npy", a)
        entries[name] = {"instruction": text, "panos": str(tmp_path / f"{name}_p.npy"),
                         "acts": str(tmp_path / f"{name}_a.npy")}
        items.append((p, a, text))
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        critic = stack.start("critic", {"checkpoint": str(tiny_models["critic"])})
        assert wait_for(lambda: "ready:" in critic.output(), 60)
        batches = [[entries["a"], entries["b"]], [entries["a"], entries["wrong"]], [], [entries["b"]]]
        done = subprocess.run([sys.executable, "-c", SCORE_CLIENT], input=json.dumps(batches), env=ros_env(domain_id),
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        good, wrong, empty, again = json.loads(done.stdout)
        want = scorer.score_batch(items[:2])
        assert good["ok"] and good["scores"] == pytest.approx(want[0], rel=1e-5)
        assert good["log_probs"] == pytest.approx(want[1], rel=1e-5) and good["tokens"] == want[2]
        assert not wrong["ok"] and "entry 1" in wrong["reason"] and "feature size" in wrong["reason"]
        assert not wrong["scores"]
        assert not empty["ok"] and "0 trajectories" in empty["reason"]
        assert again["ok"] and again["scores"] == pytest.approx(want[0][1:], rel=1e-5)  # still serving
        assert "rejected score_trajectory request: entry 1" in critic.output() and critic.alive()
    finally:
        stack.stop_all()


def test_beam_mode_over_dds_walks_the_path_the_trainer_chooses(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                               domain_id: int) -> None:
    from conftest import small_config
    from rcm_trainer.beam_eval import beam_search
    from rcm_trainer.context import Context

    n = 6
    beam = {"decision_mode": "beam", "map_data_dir": str(tiny_world), "map_split": "val_unseen"}
    run = run_stack(tiny_world, "val_unseen", n, tmp_path / "run", str(tiny_models["navigator"]),
                    str(tiny_models["critic"]), domain_id, record=False, timeout=180, extra_navigator=beam)
    ctx = Context.create(small_config(tiny_world, tmp_path / "offline"))
    eps = ctx.dataset.splits["val_unseen"][:n]
    offline = beam_search(ctx, ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"]),
                          eps)
    dds = {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in run["results"]}
    assert dds == {r["instr_id"]: r["chosen_path"] for r in offline}
    log = (run["logs"] / "navigator.log").read_text()
    assert log.count("beam: episode") == n and "without the critic" not in log


def test_beam_mode_without_a_critic_ranks_by_the_navigator(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                           domain_id: int) -> None:
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"]), "decision_mode": "beam",
                                        "map_data_dir": str(tiny_world), "map_split": "val_unseen"})
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 2,
                                  "critic_timeout_s": 0.3, "exit_when_done": True,
                                  "results_file": str(tmp_path / "r.json")})
        assert stack.wait("sim", 120) == 0, sim.output()
        assert nav.alive()
    finally:
        stack.stop_all()
    eps = read_results_log(tmp_path / "r.json")["episodes"]
    assert [e["status"] in ("stopped", "step_limit") for e in eps] == [True, True]
    log = nav.output()
    assert log.count("no score_trajectory service") == 2 and log.count("(without the critic)") == 2


def test_beam_mode_waits_for_a_critic_that_starts_late(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                       domain_id: int) -> None:
    """The critic's service may be discovered after the first observation (it once lost the first episodes'
    re-ranking under load): the navigator waits for it within critic_timeout_s instead of ranking without it."""
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"]), "decision_mode": "beam",
                                        "map_data_dir": str(tiny_world), "map_split": "val_unseen",
                                        "critic_timeout_s": 30.0})
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 2,
                                  "critic_timeout_s": 0.5, "move_timeout_s": 60.0, "exit_when_done": True,
                                  "results_file": str(tmp_path / "r.json")})
        # the first search is done and waits for the service: only now does the critic start
        assert wait_for(lambda: "waiting up to" in nav.output(), 90), nav.output() + sim.output()
        stack.start("critic", {"checkpoint": str(tiny_models["critic"])})
        assert stack.wait("sim", 120) == 0, sim.output()
    finally:
        stack.stop_all()
    log = nav.output()
    assert log.count("beam: episode") == 2, log
    assert "without the critic" not in log and "no score_trajectory service" not in log, log
