"""`rcm_navigator_node`: the reasoning navigator as a ROS 2 node (wraps `decider.Decider`).

Subscribes to `episode` (the simulator's latched announcement of the episode it serves, with its
instruction) and `observation`; publishes one `cmd_move` per observation of the announced episode.
An observation of an episode that was never announced is not answered and is reported on `status`;
an instruction with too few known words (`min_known_share`) is refused: the REFUSE move ends its
episode at once. In `beam` mode it searches a pre-explored map at an episode's first observation and has
the critic node re-rank the finished hypotheses through the `score_trajectory` service (without an
answer within `critic_timeout_s` it ranks by its own log probability and says so). Bad input (an
unusable instruction, features of the wrong size, an observation out of sequence) is logged and
reported on `status`; the node keeps serving.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rclpy.node import Node
from rcm_core.beam_config import BeamConfig
from rcm_core.conventions import MIN_KNOWN_SHARE
from rcm_core.errors import CheckpointError, DataError
from rcm_interfaces_py.codecs import MessageError, decode_episode, decode_observation, encode_move, encode_trajectory
from rcm_interfaces_py.diagnostics import Health
from rcm_interfaces_py.messages import MAX_SCORE_BATCH, CompletedTrajectory, InstructionError
from rcm_interfaces_py.runner import declare_parameters, publish_diagnostics, run_node
from std_msgs.msg import String

from rcm_interfaces_py import topics as T
from rcm_msgs.srv import ScoreTrajectory

if TYPE_CHECKING:  # the decider (and torch) load once the parameters are checked: a bad one fails in a second
    from .decider import Decision, ScoringRequest

UNANNOUNCED_GRACE_S = 1.0  # an observation may overtake its episode's announcement; after this it is reported

PARAMETERS = {
    "checkpoint": ("", "navigator checkpoint; empty = the shipped default trained on the default world"),
    "decision_mode": ("greedy", "greedy (argmax), sample, or beam (critic-reranked beam search over a map)"),
    "seed": (0, "seed for sampling"),
    "device": ("cpu", "torch device"),
    "threads": (1, "CPU threads for torch: one decision of one agent is latency-bound, and the stack's "
                   "nodes share the machine (2 threads contend: first decisions measured 3-20x slower)"),
    "map_data_dir": ("", "beam mode: R2R data directory of the pre-explored map (connectivity/, splits, features)"),
    "map_split": ("val_unseen", "beam mode: the split whose houses the map loads"),
    "map_feature_file": ("", "beam mode: feature file; empty = the one found in map_data_dir"),
    "beam_size": (BeamConfig.beam_size, "beam mode: hypotheses kept per step and finished ones re-ranked"),
    "speaker_weight": (BeamConfig.speaker_weight, "beam mode: lambda of lambda log p_critic + (1 - lambda) log pi"),
    "critic_timeout_s": (5.0, "beam mode: seconds to wait for the critic's scores before ranking without them"),
    "min_known_share": (MIN_KNOWN_SHARE, "refuse an instruction with a smaller share of its words in the vocabulary"),
}
# inclusive ranges; the critic scores at most MAX_SCORE_BATCH hypotheses per request
LIMITS = {"threads": (1, 256), "seed": (0, None), "beam_size": (1, MAX_SCORE_BATCH),
          "speaker_weight": (0.0, 1.0), "critic_timeout_s": (0.0, None), "min_known_share": (0.0, 1.0)}


class NavigatorNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_navigator")
        p = self.p = declare_parameters(self, PARAMETERS, LIMITS)
        import torch

        from .decider import BeamPlanner, Decider

        torch.set_num_threads(int(p["threads"]))
        planner = None
        if p["decision_mode"] == "beam":
            if not p["map_data_dir"]:
                raise ValueError("decision_mode 'beam' needs map_data_dir (the map to search)")
            planner = BeamPlanner(Path(p["map_data_dir"]), p["map_split"], Path(p["map_feature_file"]) if
                                  p["map_feature_file"] else None,
                                  BeamConfig(int(p["beam_size"]), float(p["speaker_weight"])))
        self.decider = Decider(p["checkpoint"] or None, p["decision_mode"], int(p["seed"]), p["device"], planner,
                               float(p["min_known_share"]))
        self.health = Health("rcm_navigator")  # /diagnostics: rejected messages by reason, decision latency
        self.unannounced: tuple[int, float] | None = None  # (episode, first seen) of a held observation
        self.scorer = self.create_client(ScoreTrajectory, T.SCORE_SERVICE)
        self.scoring = None  # (future, deadline, ScoringRequest) of the critic request in flight
        self.create_timer(0.1, self.check_scoring)
        self.create_timer(0.1, self.check_unannounced)
        self.pub_move = self.create_publisher(T.msg_class(T.MOVE), T.MOVE, T.qos(T.MOVE))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(T.msg_class(T.EPISODE), T.EPISODE, self.on_episode, T.qos(T.EPISODE))
        self.create_subscription(T.msg_class(T.OBSERVATION), T.OBSERVATION, self.on_observation, T.qos(T.OBSERVATION))
        self.health.ready = True
        self.health.values = {"mode": p["decision_mode"], "feature_dim": str(self.decider.feature_dim)}
        publish_diagnostics(self, self.health, self.describe)
        self.status(f"ready: {self.decider.checkpoint} (D = {self.decider.feature_dim}, {p['decision_mode']})",
                    warn=False)

    def describe(self) -> str:
        live = self.decider.live
        self.health.episode = live.episode if live is not None else None
        if live is None:
            return "waiting for an episode announcement"
        return f"refusing episode {live.episode}" if self.decider.refusal else f"serving episode {live.episode}"

    def status(self, text: str, warn: bool = True) -> None:
        if warn:  # separate call sites: rclpy refuses one call site logging at two severities
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        self.pub_status.publish(String(data=f"navigator: {text}"))

    def reject(self, reason: str, text: str) -> None:
        self.health.rejected[reason] += 1
        self.status(text)

    def on_episode(self, msg) -> None:
        before = self.decider.live
        try:
            decision = self.decider.announce(decode_episode(msg))
        except (MessageError, InstructionError) as e:
            self.reject("episode", f"ignored episode announcement: {e}")
            return
        if self.decider.live is not before and self.decider.refusal is not None:
            self.health.rejected["refused instruction"] += 1
        if self.unannounced is not None and self.unannounced[0] == self.decider.live.episode:
            self.unannounced = None  # the held observation was answered
        self.act(decision)

    def on_observation(self, msg) -> None:
        from .decider import WAIT_EPISODE

        start = time.perf_counter()
        try:
            obs = decode_observation(msg, expected_dim=self.decider.feature_dim)
            decision = self.decider.decide(obs)
        except (MessageError, ValueError) as e:
            self.reject("observation", f"ignored observation: {e}")
            return
        if decision.move is not None:
            self.health.latencies.append(time.perf_counter() - start)  # decode + decide
        if decision.waiting == WAIT_EPISODE and (self.unannounced is None or self.unannounced[0] != obs.episode):
            self.unannounced = (obs.episode, time.monotonic())
        self.act(decision)

    def check_unannounced(self) -> None:
        """Report an observation whose episode was not announced within the grace time (a stray or
        forged message, or a simulator that does not announce its episodes)."""
        if self.unannounced is None or time.monotonic() - self.unannounced[1] < UNANNOUNCED_GRACE_S:
            return
        episode, _ = self.unannounced
        self.unannounced = None
        live = self.decider.live
        if live is not None and live.episode == episode:
            return  # announced after all (and answered then)
        self.reject("unannounced episode", f"ignored observation of episode {episode}: no such episode was announced "
                    f"on {self.resolve_topic_name(T.EPISODE)}" + (f"; serving episode {live.episode}" if live else ""))

    def act(self, decision: Decision) -> None:
        """Publish the decision's move, report what it says, and send its scoring request (beam mode)."""
        if decision.notice:
            self.status(decision.notice)
        if decision.info:
            self.get_logger().info(decision.info)
        if decision.move is not None:
            self.pub_move.publish(encode_move(decision.move))
        if decision.scoring is not None:
            self.request_scores(decision.scoring)

    # ------------------------------------------------------------- beam mode: the critic re-ranks
    def request_scores(self, request: ScoringRequest) -> None:
        """Ask the critic to score a search's hypotheses, unless that request is already in flight. DDS
        may not have matched the critic's service yet: then the timer (`check_scoring`) sends the request
        once it appears, or ranks without the critic at the search's deadline (critic_timeout_s)."""
        if self.scoring is None or self.scoring[2] is not request:  # a new search: its deadline starts now
            self.scoring = (None, time.monotonic() + float(self.p["critic_timeout_s"]), request)
            if not self.scorer.service_is_ready():
                self.get_logger().info(f"beam: waiting up to {self.p['critic_timeout_s']} s for the "
                                       f"{T.SCORE_SERVICE} service")
        future, deadline, _ = self.scoring
        if future is not None or not self.scorer.service_is_ready():
            return  # in flight, or waiting for the service
        obs = request.observation
        srv_request = ScoreTrajectory.Request()
        srv_request.trajectories = [
            encode_trajectory(CompletedTrajectory(obs.episode, obs.instr_id, text, [obs.viewpoint], panos, acts))
            for panos, acts, text in request.items()]
        future = self.scorer.call_async(srv_request)
        self.scoring = (future, deadline, request)
        future.add_done_callback(self.on_scores)

    def on_scores(self, future) -> None:
        if self.scoring is None or self.scoring[0] is not future:
            return  # answered after its deadline
        request = self.scoring[2]
        if not self.decider.is_current(request):
            self.scoring = None  # a new instruction or episode replaced that search
            return
        response = future.result()
        if response is None or not response.ok:
            self.status(f"beam: the critic rejected the request: {getattr(response, 'reason', 'no response')}; "
                        "ranking by the navigator's log probability alone")
            self.finish_plan(request, None)
            return
        self.finish_plan(request, np.asarray(response.log_probs, np.float64))

    def check_scoring(self) -> None:
        if self.scoring is None:
            return
        future, deadline, request = self.scoring
        if not self.decider.is_current(request):
            self.scoring = None
        elif future is None and self.scorer.service_is_ready():
            self.request_scores(request)  # the critic's service appeared: ask it now
        elif time.monotonic() > deadline:
            why = f"no {T.SCORE_SERVICE} service (is the critic running?)" if future is None else \
                f"no critic scores within {self.p['critic_timeout_s']} s"
            self.status(f"beam: {why}; ranking by the navigator's log probability alone")
            self.finish_plan(request, None)

    def finish_plan(self, request: ScoringRequest, speaker_log_probs) -> None:
        self.scoring = None
        try:
            decision = self.decider.complete_plan(request, speaker_log_probs)
        except ValueError as e:  # scores that do not fit the hypotheses
            self.status(f"beam: {e}; ranking by the navigator's log probability alone")
            decision = self.decider.complete_plan(request, None)
        self.act(decision)


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_navigator_node", NavigatorNode, (CheckpointError, DataError, ValueError), argv)


if __name__ == "__main__":
    sys.exit(main())
