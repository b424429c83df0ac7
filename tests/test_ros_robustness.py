"""The ROS interface against what robotics users send, over real DDS between real processes (loopback,
a domain id per test): ordinary publishers, stray and forged messages, unreadable instructions, an
observer that goes away. The clients here use rclpy and std_msgs only, as a user's code would."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

from rcm_bringup.launch import DiagnosticsListener, Stack, ros_env, wait_for
from rcm_interfaces_py.results_log import read_results_log
from test_stack_integration import offline_greedy

# The one-line repro with rclpy's default publisher QoS (reliable, volatile, depth 10), except
# that it waits for a match instead of sleeping 2 s (discovery can take longer on a loaded CI machine):
# an incompatible subscription never matches, so this still fails on a QoS mismatch.
PLAIN_PUBLISHER = ("import rclpy,time,sys;from std_msgs.msg import String;rclpy.init();n=rclpy.create_node('u');"
                   "p=n.create_publisher(String,'instruction',10);end=time.monotonic()+20\n"
                   "while p.get_subscription_count()==0 and time.monotonic()<end: time.sleep(0.05)\n"
                   "time.sleep(0.5);p.publish(String(data=sys.argv[1]));time.sleep(2)")

# A latched publisher (transient_local, as a user's goal server might offer) that stays up.
LATCHED_PUBLISHER = """
import sys, time, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
n = rclpy.create_node('latched_goal')
p = n.create_publisher(String, 'instruction', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                          durability=DurabilityPolicy.TRANSIENT_LOCAL))
end = time.monotonic() + 20
while p.get_subscription_count() == 0 and time.monotonic() < end:  # as `ros2 topic pub` waits for a match
    rclpy.spin_once(n, timeout_sec=0.05)
p.publish(String(data=sys.argv[1]))
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.1)
"""

# Copies each real observation with another episode id (the live instruction key kept) and publishes it.
FORGER = """
import sys, time, rclpy
from std_msgs.msg import Float32MultiArray, Int32MultiArray
rclpy.init()
n = rclpy.create_node('forger')
pub = n.create_publisher(Float32MultiArray, 'observation', 10)
forged = [0]
def on_obs(msg):
    if forged[0] >= 6 or any(d.label == 'episode' and d.size == 999 for d in msg.layout.dim):
        return
    for d in msg.layout.dim:
        if d.label == 'episode':
            d.size = 999
    pub.publish(msg)
    forged[0] += 1
n.create_subscription(Float32MultiArray, 'observation', on_obs, 10)
n.create_subscription(Int32MultiArray, 'cmd_move', lambda m: None, 10)  # an observer: the sim waits for it
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.05)
print(forged[0])
"""

# An observer (as a recorder is): reads observation and cmd_move until killed.
OBSERVER = """
import rclpy
from std_msgs.msg import Float32MultiArray, Int32MultiArray
rclpy.init()
n = rclpy.create_node('observer')
n.create_subscription(Float32MultiArray, 'observation', lambda m: None, 10)
n.create_subscription(Int32MultiArray, 'cmd_move', lambda m: None, 10)
rclpy.spin(n)
"""


# An observer that reports on observer_ready (as rcm_record does) but says for its first seconds that
# its cmd_move subscription has matched no publisher yet (until 8 s after the graph shows the simulator
# and the navigator), as a recorder whose match is late would.
SLOW_OBSERVER = """
import sys, time, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray, Int32MultiArray, MultiArrayDimension
rclpy.init()
n = rclpy.create_node('slow_observer')
latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = n.create_publisher(Int32MultiArray, 'observer_ready', latched)
first = []
n.create_subscription(Float32MultiArray, 'observation', lambda m: first or first.append(time.time()), 10)
n.create_subscription(Int32MultiArray, 'cmd_move', lambda m: None, 10)
def report(moves):
    dims = [MultiArrayDimension(label='observer:slow@1'), MultiArrayDimension(label='observation', size=1),
            MultiArrayDimension(label='cmd_move', size=moves)]
    msg = Int32MultiArray(data=[1, moves])
    msg.layout.dim = dims
    pub.publish(msg)
report(0)
end = time.monotonic() + 120
while (n.count_publishers('observation') == 0 or n.count_publishers('cmd_move') == 0) and time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.05)
end = time.monotonic() + float(sys.argv[1])  # from when the graph is complete: longer than any settle
while time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.05)
report(1)
confirmed = time.time()
end = time.monotonic() + 60
while not first and time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.05)
print(confirmed, first[0] if first else 'none')
"""


def _logs(stack: Stack) -> str:
    return "\n".join(f"--- {name}\n{p.output()[-2000:]}" for name, p in stack.procs.items())


def _episodes(path: Path) -> list[dict]:
    return read_results_log(path)["episodes"] if path.exists() else []


def test_ordinary_publishers_drive_free_episodes_and_a_late_navigator_gets_the_live_one(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, domain_id: int) -> None:
    env = ros_env(domain_id)
    results = tmp_path / "free.jsonl"
    stack = Stack(domain_id, tmp_path / "logs")
    latched = None
    diag = DiagnosticsListener(domain_id).__enter__()
    try:
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "mode": "free",
                                  "critic_timeout_s": 0.2, "results_file": str(results)})
        assert diag.wait_ready(["rcm_sim"], 60), _logs(stack)
        assert diag.latest["rcm_sim"][1] == "idle: send an instruction" and diag.values("rcm_sim")["mode"] == "free"
        latched = subprocess.Popen([sys.executable, "-c", LATCHED_PUBLISHER, "walk to the door and stop", "60"],
                                   env=env)
        # the simulator takes the latched goal and waits for a navigator; one that starts later still
        # gets the live episode's instruction (the latched announcement)
        assert wait_for(lambda: "free episode 1 " in sim.output(), 60), _logs(stack)
        time.sleep(1.0)
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        assert wait_for(lambda: len(_episodes(results)) == 1, 60), _logs(stack)
        first = _episodes(results)[0]
        assert first["instr_id"] == "free1" and first["status"] in ("stopped", "step_limit"), first
        # the repro: a plain volatile publisher (rclpy's default QoS)
        plain = subprocess.run([sys.executable, "-c", PLAIN_PUBLISHER, "turn left and walk into the hallway"],
                               env=env, timeout=60)
        assert plain.returncode == 0
        assert wait_for(lambda: len(_episodes(results)) == 2, 30), _logs(stack)
        second = _episodes(results)[1]
        assert second["instr_id"] == "free2" and second["status"] in ("stopped", "step_limit"), second
        assert "incompatible" not in sim.output().lower(), sim.output()
        assert sim.output().count("free episode") == 2
    finally:
        diag.__exit__(None, None, None)
        if latched is not None:
            latched.kill()
            latched.wait()
        stack.stop_all()


def test_a_stray_instruction_cannot_change_a_dataset_episode(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                            domain_id: int) -> None:
    results = tmp_path / "r.jsonl"
    n = 12
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        # the split served 6 times over: a run long enough for the stray message to arrive during it
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 6 * n,
                                  "cycles": 6, "critic_timeout_s": 0.1, "move_timeout_s": 5.0,
                                  "exit_when_done": True, "results_file": str(results)})
        assert wait_for(lambda: "episode 1 " in sim.output(), 60), _logs(stack)
        stray = subprocess.run([sys.executable, "-c", PLAIN_PUBLISHER, "walk to the door and stop"],
                               env=ros_env(domain_id), timeout=60)
        assert stray.returncode == 0
        assert wait_for(lambda: "rejected instruction 'walk to the door and stop': this simulator serves"
                        in sim.output(), 20), _logs(stack)
        assert stack.wait("sim", 180) == 0, _logs(stack)
    finally:
        stack.stop_all()
    assert sim.output().index("rejected instruction") < sim.output().index("done: served")  # during the run
    eps = _episodes(results)
    assert len(eps) == 6 * n
    assert [e["status"] for e in eps if e["status"] not in ("stopped", "step_limit")] == [], eps
    # every episode walked exactly as the offline evaluator walks it with its own instruction
    _, offline = offline_greedy(tiny_world, tiny_models["navigator"], "val_unseen", n)
    assert {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in read_results_log(results)["results"]} == offline


def test_a_forged_observation_is_refused_while_the_live_episode_is_served(tiny_world: Path, tiny_models: dict,
                                                                          tmp_path: Path, domain_id: int) -> None:
    results = tmp_path / "r.jsonl"
    n = 3
    stack = Stack(domain_id, tmp_path / "logs")
    forger = None
    diag = DiagnosticsListener(domain_id).__enter__()
    try:
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        assert diag.wait_ready(["rcm_navigator"], 60), _logs(stack)  # readiness from /diagnostics
        forger = subprocess.Popen([sys.executable, "-c", FORGER, "60"], env=ros_env(domain_id),
                                  stdout=subprocess.PIPE, text=True)
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": n,
                                  "critic_timeout_s": 0.1, "move_timeout_s": 5.0, "exit_when_done": True,
                                  "observers": 1, "results_file": str(results)})  # waits for the forger
        assert stack.wait("sim", 120) == 0, _logs(stack)
        assert wait_for(lambda: "ignored observation of episode 999" in nav.output(), 10), _logs(stack)
        # machine-readable health: the refusal counted by reason, the decisions timed
        assert wait_for(lambda: int(diag.values("rcm_navigator").get("rejected.unannounced episode", 0)) >= 1, 10)
        assert float(diag.values("rcm_navigator")["latency_ms.p50"]) > 0.0
    finally:
        diag.__exit__(None, None, None)
        if forger is not None:
            forger.kill()
        stack.stop_all()
    eps = _episodes(results)
    assert len(eps) == n and all(e["status"] in ("stopped", "step_limit") for e in eps), (eps, _logs(stack))
    assert "move for episode 999" not in sim.output()  # the navigator never answered the forged episode
    _, offline = offline_greedy(tiny_world, tiny_models["navigator"], "val_unseen", n)
    assert {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in read_results_log(results)["results"]} == offline


def test_unreadable_instructions_are_refused_and_unknown_words_named(tiny_world: Path, tiny_models: dict,
                                                                     tmp_path: Path, domain_id: int) -> None:
    results = tmp_path / "free.jsonl"
    env = ros_env(domain_id)
    stack = Stack(domain_id, tmp_path / "logs")
    try:
        stack.start("critic", {"checkpoint": str(tiny_models["critic"])})
        nav = stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "mode": "free",
                            "wait_for_critic": True, "critic_timeout_s": 10.0, "results_file": str(results)})

        def say(text: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "rcm_bringup.say", text, "--timeout", "30"], env=env,
                                  capture_output=True, text=True, timeout=90)

        chinese = say("向左转，走进厨房，在冰箱旁边停下。")
        assert chinese.returncode == 1, chinese.stdout + chinese.stderr + _logs(stack)
        # the navigator's status line (with the counts) or, if it lost the race, the result's reason
        assert "it has no words the tokenizer reads" in chinese.stderr, chinese.stderr
        assert wait_for(lambda: "refusing episode 1 (free1): it has no words the tokenizer reads" in nav.output(), 10)
        ok = say("walk to the door and stop near the zyzzyva")
        assert ok.returncode == 0, ok.stderr + _logs(stack)
        assert "'zyzzyva'" in nav.output() and "not in the vocabulary" in nav.output()
        assert "critic score 0." in ok.stdout
    finally:
        stack.stop_all()
    first, second = _episodes(results)[:2]
    assert first["status"] == "refused" and first["steps"] == 0.0 and math.isnan(first["critic_score"]), first
    assert second["status"] in ("stopped", "step_limit") and 0.0 <= second["critic_score"] <= 1.0, second


def test_an_observer_that_goes_away_does_not_stall_later_episodes(tiny_world: Path, tiny_models: dict,
                                                                  tmp_path: Path, domain_id: int) -> None:
    results = tmp_path / "r.jsonl"
    n = 4
    stack = Stack(domain_id, tmp_path / "logs")
    observer = subprocess.Popen([sys.executable, "-c", OBSERVER], env=ros_env(domain_id))
    try:
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": n,
                                  "critic_timeout_s": 0.1, "observers": 1, "wait_for_navigator_s": 30.0,
                                  "exit_when_done": True, "results_file": str(results)})
        assert wait_for(lambda: len(_episodes(results)) >= 1, 60), _logs(stack)
        observer.kill()
        observer.wait()
        gone = time.monotonic()
        assert stack.wait("sim", 120) == 0, _logs(stack)
        # before the fix each later episode waited the full 30 s for the lost observer
        assert time.monotonic() - gone < 25, _logs(stack)
    finally:
        observer.kill()
        stack.stop_all()
    assert len(_episodes(results)) == n
    assert "without" not in sim.output(), sim.output()


def test_the_first_episode_waits_for_a_reporting_observer_to_match_the_moves(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, domain_id: int) -> None:
    results = tmp_path / "r.jsonl"
    stack = Stack(domain_id, tmp_path / "logs")
    diag = DiagnosticsListener(domain_id).__enter__()
    observer = None
    try:
        stack.start("navigator", {"checkpoint": str(tiny_models["navigator"])})
        assert diag.wait_ready(["rcm_navigator"], 60), _logs(stack)
        observer = subprocess.Popen([sys.executable, "-c", SLOW_OBSERVER, "8"], env=ros_env(domain_id),
                                    stdout=subprocess.PIPE, text=True)
        sim = stack.start("sim", {"data_dir": str(tiny_world), "split": "val_unseen", "num_episodes": 1,
                                  "critic_timeout_s": 0.1, "observers": 1, "wait_for_navigator_s": 40.0,
                                  "exit_when_done": True, "results_file": str(results)})
        assert stack.wait("sim", 120) == 0, _logs(stack)
        out, _ = observer.communicate(timeout=60)
    finally:
        diag.__exit__(None, None, None)
        if observer is not None:
            observer.kill()
        stack.stop_all()
    confirmed, first_observation = out.split()
    # the episode waited for the report of the match, not the graph and a settle of 1 s
    assert float(first_observation) > float(confirmed), (out, _logs(stack))
    assert len(_episodes(results)) == 1 and "without" not in sim.output(), sim.output()
