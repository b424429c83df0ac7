"""`rcm_sim_node`: the simulator as a ROS 2 node (wraps `simulator.Simulator`).

Dataset mode runs the split's episodes one after another: announces each on `episode` (latched,
with its instruction), publishes the observations, applies valid moves, and on STOP or at the step
limit publishes the completed trajectory for the critic, then the episode result with the official
metrics and the critic's score (NaN, status reason "critic score missing", when no score arrives in
time). A user's instruction during a dataset run is refused with the reason on `status`: it never
changes the live episode. Free mode starts a goal-free episode whenever an instruction arrives on
`instruction` (from any reliable publisher, volatile or latched). Invalid input is logged, reported
on `status`, and ignored; the node keeps serving. Per-episode work and memory are constant: the
results file is appended to, and only running aggregates are kept.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from rclpy.node import Node
from rcm_core.dataset import R2RDataset
from rcm_core.errors import DataError
from rcm_interfaces_py.codecs import (
    MessageError,
    decode_move,
    decode_observer_report,
    decode_score,
    encode_episode,
    encode_observation,
    encode_result,
    encode_trajectory,
)
from rcm_interfaces_py.diagnostics import Health
from rcm_interfaces_py.messages import (
    MAX_STEPS,
    InstructionError,
    Observation,
    ObserverReport,
    normalize_instruction,
    unmatched,
)
from rcm_interfaces_py.results_log import ResultsLog, add_metrics, summary_line
from rcm_interfaces_py.runner import declare_parameters, publish_diagnostics, run_node
from rcm_interfaces_py.visualization import graph_markers, path_message, pose_stamped
from std_msgs.msg import String

from rcm_interfaces_py import topics as T

from .simulator import EPISODE_ORDERS, MoveRejected, Simulator

PARAMETERS = {
    "data_dir": ("", "R2R-format data directory; empty = the procedural world (generated once into the cache)"),
    "world_preset": ("default", "procedural preset used when data_dir is empty (default, tiny)"),
    "world_seed": (0, "seed of the procedural world"),
    "split": ("val_unseen", "split served in dataset mode"),
    "feature_file": ("", "feature file (.tsv/.h5); empty = the single file in <data_dir>/img_features"),
    "max_steps": (10, "actions per episode before a forced stop"),
    "episode_order": ("sequential", f"{' or '.join(EPISODE_ORDERS)} (shuffled: a permutation seeded 0)"),
    "num_episodes": (0, "episodes to serve in dataset mode (0 = the whole split, times cycles)"),
    "cycles": (1, "dataset mode: serve the split this many times over (soak runs)"),
    "mode": ("dataset", "dataset: serve the split; free: start an episode per instruction message"),
    "scan": ("", "free mode: scan to start in (empty = the first scan)"),
    "start_viewpoint": ("", "free mode: start viewpoint (empty = where the last episode ended)"),
    "move_timeout_s": (10.0, "seconds to wait for a move before the episode is timed out as failed"),
    "republish_s": (1.0, "re-send the current observation when no move came within this many seconds"),
    "critic_timeout_s": (3.0, "seconds to wait for the critic's score before publishing without it"),
    "wait_for_navigator_s": (60.0, "seconds to wait for a navigator before an episode starts"),
    "wait_for_critic": (False, "also wait for a critic subscribed to trajectory before an episode starts"),
    "observers": (0, "dataset mode: extra subscribers (e.g. a recorder) on observation and cmd_move to wait for "
                     "before the first episode (later episodes wait for the navigator only); those that report "
                     "on observer_ready (rcm_record) are also awaited until they have matched every publisher"),
    "exit_when_done": (False, "dataset mode: shut down after the last episode"),
    "results_file": ("", "append one JSON line per episode here: its R2R submission entry, metrics, latencies"),
}
MAX_OBSERVERS = 64  # observer reports kept (a report is keyed by node name and pid)
# inclusive ranges (None = unbounded); a step limit above MAX_STEPS could not travel in a trajectory message
LIMITS = {"max_steps": (1, MAX_STEPS), "num_episodes": (0, None), "cycles": (1, 1000), "world_seed": (0, None),
          "move_timeout_s": (0.001, None), "republish_s": (0.001, None), "critic_timeout_s": (0.0, None),
          "wait_for_navigator_s": (0.0, None), "observers": (0, None)}


def world_dir(preset: str, seed: int) -> Path:
    """The procedural world, generated deterministically on first use (nothing is downloaded)."""
    root = Path(os.environ.get("RCM_WORLD_CACHE", Path.home() / ".cache" / "rcm_nav" / "worlds"))
    out = root / f"{preset}-seed{seed}"
    if not (out / "stats.json").exists():
        from rcm_world.generate import PRESETS, generate
        if preset not in PRESETS:
            raise ValueError(f"world_preset {preset!r} is not one of {sorted(PRESETS)}")
        generate(out, PRESETS[preset], seed, verbose=False)
    return out


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_sim")
        p = self.p = declare_parameters(self, PARAMETERS, LIMITS)
        data = Path(p["data_dir"]) if p["data_dir"] else world_dir(p["world_preset"], int(p["world_seed"]))
        dataset_mode = p["mode"] == "dataset"
        if p["mode"] not in ("dataset", "free"):
            raise ValueError(f"parameter mode={p['mode']!r} is not 'dataset' or 'free'")
        ds = R2RDataset(data, (p["split"],), feature_file=p["feature_file"] or None)
        self.sim = Simulator(ds, p["split"] if dataset_mode else None, int(p["max_steps"]), p["episode_order"],
                             int(p["num_episodes"]), cycles=int(p["cycles"]))
        self.dataset_mode = dataset_mode
        self.pub_episode = self.create_publisher(T.msg_class(T.EPISODE), T.EPISODE, T.qos(T.EPISODE))
        self.pub_obs = self.create_publisher(T.msg_class(T.OBSERVATION), T.OBSERVATION, T.qos(T.OBSERVATION))
        self.pub_traj = self.create_publisher(T.msg_class(T.TRAJECTORY), T.TRAJECTORY, T.qos(T.TRAJECTORY))
        self.pub_result = self.create_publisher(T.msg_class(T.RESULT), T.RESULT, T.qos(T.RESULT))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(T.msg_class(T.MOVE), T.MOVE, self.on_move, T.qos(T.MOVE))
        self.create_subscription(T.msg_class(T.SCORE), T.SCORE, self.on_score, T.qos(T.SCORE))
        # volatile: matches every reliable publisher, volatile or transient_local (a transient_local
        # twin would also replay a goal latched before this node started, but every volatile publisher
        # would then log an "incompatible QoS" warning)
        self.create_subscription(String, T.INSTRUCTION, self.on_instruction, T.qos(T.INSTRUCTION))
        self.create_subscription(T.msg_class(T.OBSERVER_READY), T.OBSERVER_READY, self.on_observer_report,
                                 T.qos(T.OBSERVER_READY))
        self.observer_reports: dict[str, ObserverReport] = {}
        self.phase = "waiting" if dataset_mode else "idle"
        self.ready_since: float | None = None
        self.pending_obs: Observation | None = None
        self.deadline = time.monotonic() + float(p["wait_for_navigator_s"])
        self.pending_result = None
        self.log = ResultsLog(p["results_file"]) if p["results_file"] else None
        self.episode_latencies: list[float] = []  # this episode's decisions only
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.health = Health("rcm_sim")  # /diagnostics: rejected messages by reason, decision latency
        self.pub_pose = self.create_publisher(T.msg_class(T.POSE), T.POSE, T.qos(T.POSE))
        self.pub_path = self.create_publisher(T.msg_class(T.PATH), T.PATH, T.qos(T.PATH))
        self.pub_reference = self.create_publisher(T.msg_class(T.REFERENCE_PATH), T.REFERENCE_PATH,
                                                   T.qos(T.REFERENCE_PATH))
        self.pub_markers = self.create_publisher(T.msg_class(T.MARKERS), T.MARKERS, T.qos(T.MARKERS))
        self.obs_sent = self.obs_resent = 0.0
        self.last_obs_msg = None
        self.published = {"observation": 0, "moves_received": 0, "episode": 0, "trajectory": 0,
                          "episode_result": 0}
        self.finished_episodes = 0
        self.done = False
        self.create_timer(0.02, self.tick)
        self.health.ready = True
        self.health.values = {"mode": p["mode"], "split": p["split"] if dataset_mode else "-"}
        self.report_health = publish_diagnostics(self, self.health, self.describe)
        self.status(f"ready: {len(self.sim.queue)} episodes of {p['split']} from {data}" if dataset_mode
                    else f"ready (free mode): send an instruction on {self.resolve_topic_name(T.INSTRUCTION)}")

    # -------------------------------------------------------------- helpers
    def status(self, text: str, warn: bool = False) -> None:
        if warn:  # separate call sites: rclpy refuses one call site logging at two severities
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        self.pub_status.publish(String(data=text))

    def publish_obs(self, obs: Observation) -> None:
        self.show_pose()
        self.obs_sent = self.obs_resent = time.perf_counter()
        self.last_obs_msg = encode_observation(obs)
        self.pub_obs.publish(self.last_obs_msg)
        self.published["observation"] += 1
        self.phase = "acting"
        self.deadline = time.monotonic() + float(self.p["move_timeout_s"])

    def describe(self) -> str:
        """The /diagnostics message: what the simulator is doing."""
        self.health.episode = self.sim.active.serial if self.sim.active is not None else None
        self.health.values["phase"] = self.phase
        self.health.values["episodes_finished"] = str(self.finished_episodes)
        return {"waiting": "waiting for a navigator", "idle": "idle: send an instruction",
                "finished": "finished"}.get(self.phase, f"serving episode {self.health.episode}")

    def announce(self) -> None:
        """Latch the active episode on `episode` (the navigator follows its instruction and no other),
        and show its house, goal and reference path on the visualisation topics."""
        self.pub_episode.publish(encode_episode(self.sim.announcement()))
        self.published["episode"] += 1
        stamp = self.get_clock().now().to_msg()
        scene = self.sim.scene()
        self.pub_markers.publish(graph_markers(stamp, scene.scan, scene.positions, scene.edges, scene.rooms,
                                               scene.goal))
        self.pub_reference.publish(path_message(stamp, scene.reference))

    def show_pose(self) -> None:
        """The agent's pose and the path walked so far, in the map frame."""
        stamp = self.get_clock().now().to_msg()
        walked = self.sim.poses_walked()
        self.pub_pose.publish(pose_stamped(stamp, *walked[-1]))
        self.pub_path.publish(path_message(stamp, walked))

    def start_next(self) -> None:
        obs = self.sim.start_next()
        if obs is None:
            self.phase = "finished"
            totals = summary_line(self.finished_episodes, self.sums, self.counts)
            self.status(f"done: served {self.sim.served} episodes ({totals})")
            self.report_health()  # the final figures, before an exit_when_done shutdown
            self.done = True
            return
        self.announce()
        self.publish_obs(obs)

    def end_episode(self, status: str, reason: str = "") -> None:
        self.show_pose()  # where it ended (a final move has no observation)
        traj = self.sim.trajectory()
        if status == "refused":
            reason = reason or self.sim.refusal_reason()
        if status in ("timeout", "refused") or len(traj.panoramas) == 0:
            self.publish_result(self.sim.finish(status, reason))
            return
        self.pub_traj.publish(encode_trajectory(traj))
        self.published["trajectory"] += 1
        self.pending_result = (traj.episode, status, reason)
        self.phase = "scoring"
        self.deadline = time.monotonic() + float(self.p["critic_timeout_s"])

    def publish_result(self, res) -> None:
        self.pub_result.publish(encode_result(res))
        self.published["episode_result"] += 1
        self.finished_episodes += 1
        add_metrics(self.sums, self.counts, res.metrics)
        if self.log is not None:
            self.log.append({**self.sim.results_entry(res), "episode": res.episode, "status": res.status,
                             "reason": res.reason, **res.metrics, "decision_latency_s": self.episode_latencies,
                             "published": dict(self.published)})
        self.episode_latencies = []
        m = res.metrics
        self.status(f"episode {res.episode} ({res.instr_id}) {res.status}: NE {m['nav_error']:.2f} m, "
                    f"success {m['success']}, steps {int(m['steps'])}, critic {m['critic_score']:.3f}"
                    + (f" [{res.reason}]" if res.reason else ""))
        self.phase = "between"
        self.deadline = time.monotonic()

    def reject(self, reason: str, text: str) -> None:
        self.health.rejected[reason] += 1
        self.status(text, warn=True)

    # ------------------------------------------------------------ callbacks
    def on_move(self, msg) -> None:
        received = time.perf_counter()
        self.published["moves_received"] += 1
        try:
            cmd = decode_move(msg)
            obs = self.sim.apply(cmd)
        except (MessageError, MoveRejected) as e:
            self.reject("move", f"rejected move: {e}")
            return
        self.episode_latencies.append(received - self.obs_sent)  # observation published -> its move received
        self.health.latencies.append(received - self.obs_sent)
        if obs is not None:
            self.publish_obs(obs)
        else:
            self.end_episode(self.sim.end_status())

    def on_score(self, msg) -> None:
        try:
            score = decode_score(msg)
        except MessageError as e:
            self.reject("critic score", f"rejected critic score: {e}")
            return
        if self.phase == "scoring" and self.pending_result and score.episode == self.pending_result[0]:
            _, status, reason = self.pending_result
            self.pending_result = None
            if math.isnan(score.score):
                reason = reason or "the critic declined to score the instruction (see its status)"
            self.publish_result(self.sim.finish(status, reason, score.score))

    def on_observer_report(self, msg) -> None:
        try:
            report = decode_observer_report(msg)
        except MessageError as e:
            self.reject("observer report", f"rejected observer report: {e}")
            return
        if report.observer in self.observer_reports or len(self.observer_reports) < MAX_OBSERVERS:
            self.observer_reports[report.observer] = report
        else:
            self.reject("observer report", f"ignored the report of {report.observer!r}: more than {MAX_OBSERVERS} "
                        "observers have reported")

    def on_instruction(self, msg: String) -> None:
        try:
            text = normalize_instruction(msg.data)
        except InstructionError as e:
            self.reject("instruction", f"rejected instruction: {e}")
            return
        if self.dataset_mode:
            self.reject("instruction", f"rejected instruction {text[:60]!r}: this simulator serves the "
                        f"{self.p['split']} episodes (dataset mode); the live episode goes on. Start it with "
                        "mode:=free to follow your own instructions")
            return
        if text != msg.data.strip():
            self.status("instruction normalised: control characters or repeated white space removed", warn=True)
        if self.sim.active is not None:
            self.publish_result(self.sim.finish("superseded", "a new instruction arrived"))
        first = self.sim.last_position is None  # parameters pick the first start; later ones continue
        try:
            obs = self.sim.start_free(text, (self.p["scan"] or None) if first else None,
                                      (self.p["start_viewpoint"] or None) if first else None)
        except ValueError as e:
            self.reject("instruction", f"cannot start a free episode: {e}")
            return
        self.status(f"free episode {obs.episode} from {obs.viewpoint}: {text[:80]!r}")
        self.announce()  # latched: a navigator that starts later still gets it
        self.pending_obs = obs  # published once a navigator listens (a volatile message would be lost)
        self.phase = "starting"
        self.deadline = time.monotonic() + float(self.p["wait_for_navigator_s"])

    def missing_peers(self, observers: bool) -> list[str]:
        """What the next episode still waits for: a navigator, the `observers` (before the first
        episode only: one that leaves must not stall the rest of the run), a critic (`wait_for_critic`)."""
        extra = int(self.p["observers"]) if observers else 0
        missing = []
        obs_readers = self.pub_obs.get_subscription_count()
        if obs_readers == 0 or self.count_publishers(T.MOVE) == 0:
            missing.append("a navigator (subscribed to observation, publishing cmd_move)")
        # observers read observation beside the navigator and cmd_move beside this node
        seen = min(obs_readers - 1, self.count_subscribers(T.MOVE) - 1)
        if extra and seen < extra:
            missing.append(f"observers ({max(0, seen)} of {extra} on observation and cmd_move)")
        elif extra:
            missing += self.unconfirmed_observers()
        if self.p["wait_for_critic"] and self.pub_traj.get_subscription_count() <= extra:
            missing.append("a critic (subscribed to trajectory)")
        return missing

    def unconfirmed_observers(self) -> list[str]:
        """Observers that report on observer_ready but have not matched every publisher this node sees
        on the confirmed topics (one report per publisher on observer_ready must have none missing)."""
        reporters = self.count_publishers(T.OBSERVER_READY)
        if reporters == 0:
            return []
        publishers = {t: self.count_publishers(t) for t in T.CONFIRMED_TOPICS}
        gaps = {r.observer: unmatched(r, publishers) for r in self.observer_reports.values()}
        if sum(not g for g in gaps.values()) >= reporters:
            return []
        waiting = [f"{name}: {', '.join(g)}" for name, g in gaps.items() if g]
        return [f"observers matched on every topic ({sum(not g for g in gaps.values())} of {reporters} reporting"
                + (f"; {'; '.join(waiting)[:300]}" if waiting else "") + ")"]

    def tick(self) -> None:
        now = time.monotonic()
        if self.phase == "waiting":
            missing = self.missing_peers(observers=self.finished_episodes == 0)
            ready = not missing
            if not ready:
                self.ready_since = None
            elif self.ready_since is None:
                self.ready_since = now  # the graph is complete here; give the others a moment to match too
            # The graph lists a subscription before every publisher has matched it: a recorder once lost
            # the first 4 episodes' moves, matched 1.2 s after the graph was complete. Observers that
            # report their matches (rcm_record) are confirmed above; while any observer does not, 3 s.
            settle = 0.0
            if self.sim.served == 0:
                settle = 3.0 if int(self.p["observers"]) > self.count_publishers(T.OBSERVER_READY) else 1.0
            if (ready and now - self.ready_since >= settle) or now > self.deadline:
                if not ready:
                    self.status(f"starting episode {self.sim.served + 1} after {self.p['wait_for_navigator_s']} s "
                                f"without {', '.join(missing)}", warn=True)
                self.start_next()
        elif self.phase == "starting":
            if not self.missing_peers(observers=self.finished_episodes == 0) or now > self.deadline:
                obs, self.pending_obs = self.pending_obs, None
                self.publish_obs(obs)
        elif self.phase == "acting" and time.perf_counter() - self.obs_resent > float(self.p["republish_s"]) \
                and now <= self.deadline:
            # a reliable message can still miss a reader that matched after it was sent: send it again
            self.obs_resent = time.perf_counter()
            self.pub_obs.publish(self.last_obs_msg)
            self.published["observation"] += 1
        elif self.phase == "acting" and now > self.deadline:
            self.status(f"episode {self.sim.active.serial}: no move within {self.p['move_timeout_s']} s; "
                        "timed out as failed", warn=True)
            self.end_episode("timeout", "navigator did not answer")
        elif self.phase == "scoring" and now > self.deadline:
            _, status, _ = self.pending_result
            self.pending_result = None
            self.publish_result(self.sim.finish(status, "critic score missing"))
        elif self.phase == "between" and self.dataset_mode and self.sim.remaining <= 0:
            self.start_next()  # the last one is over: finish now, not after waiting for a navigator
        elif self.phase == "between" and self.dataset_mode:
            # the next episode waits for a navigator too (one may have died and be restarting)
            self.phase, self.ready_since = "waiting", None
            self.deadline = now + float(self.p["wait_for_navigator_s"])
        elif self.phase == "between":
            self.phase = "idle"


def _finished(node: SimNode) -> bool:
    if node.done and node.p["exit_when_done"]:
        time.sleep(0.3)  # let reliable results reach late subscribers before the node goes
        return True
    return False


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_sim_node", SimNode, (DataError, ValueError, OSError), argv, _finished)


if __name__ == "__main__":
    sys.exit(main())
