"""`rcm_critic_node`: the matching critic as a ROS 2 node.

Scores each completed trajectory on `trajectory` with the cycle-reconstruction reward
R_intr = p_beta(X | tau) ** (1 / |X|) and publishes it on `critic_score`. The same scoring is offered
as the service `score_trajectory` (rcm_msgs/srv/ScoreTrajectory, a batch of trajectories in the
topic's encoding -> reward, log p(X | tau) and token count each), for the navigator's beam re-ranking,
the trainer or any other node. An instruction with too few words in the critic's vocabulary
(`min_known_share`) is not scored: the topic answers NaN and the service ok = false, each with the
reason on `status`. Malformed input is logged and reported on `status` (and,
for the service, in the response); the node keeps serving.
"""

from __future__ import annotations

import math
import sys
import time

from rclpy.node import Node
from rcm_core.conventions import MIN_KNOWN_SHARE
from rcm_core.errors import CheckpointError
from rcm_core.vocabulary import coverage
from rcm_interfaces_py.codecs import MessageError, decode_trajectory, encode_score
from rcm_interfaces_py.diagnostics import Health
from rcm_interfaces_py.messages import MAX_SCORE_BATCH, CompletedTrajectory, CriticScore
from rcm_interfaces_py.runner import declare_parameters, publish_diagnostics, run_node
from std_msgs.msg import String

from rcm_interfaces_py import topics as T
from rcm_msgs.srv import ScoreTrajectory

PARAMETERS = {
    "checkpoint": ("", "critic checkpoint; empty = the shipped default trained on the default world"),
    "device": ("cpu", "torch device"),
    "threads": (1, "CPU threads for torch: scoring one trajectory is latency-bound, and the stack's nodes "
                   "share the machine"),
    "min_known_share": (MIN_KNOWN_SHARE, "decline to score an instruction with a smaller share of known words"),
}
LIMITS = {"threads": (1, 256), "min_known_share": (0.0, 1.0)}


class CriticNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_critic")
        p = self.p = declare_parameters(self, PARAMETERS, LIMITS)
        import torch  # with the scorer, once the parameters are checked: a bad one fails in a second

        from .scorer import TrajectoryScorer

        torch.set_num_threads(int(p["threads"]))
        self.scorer = TrajectoryScorer(p["checkpoint"] or None, p["device"])
        self.pub_score = self.create_publisher(T.msg_class(T.SCORE), T.SCORE, T.qos(T.SCORE))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(T.msg_class(T.TRAJECTORY), T.TRAJECTORY, self.on_trajectory, T.qos(T.TRAJECTORY))
        self.create_service(ScoreTrajectory, T.SCORE_SERVICE, self.on_score_request)
        self.health = Health("rcm_critic")  # /diagnostics: declined and rejected input, scoring latency
        self.health.ready = True
        self.health.values = {"scored": "0", "feature_dim": str(self.scorer.feature_dim)}
        publish_diagnostics(self, self.health, lambda: "scoring trajectories")
        self.get_logger().info(f"ready: {self.scorer.path} (D = {self.scorer.feature_dim})")

    def status(self, text: str, reason: str | None = None) -> None:
        if reason:
            self.health.rejected[reason] += 1
        self.get_logger().warning(text)
        self.pub_status.publish(String(data=f"critic: {text}"))

    def unreadable(self, instruction: str) -> str | None:
        """Why the critic declines to score this instruction, or None (the navigator names unknown words)."""
        return coverage(self.scorer.vocab, instruction).refusal(float(self.p["min_known_share"]))

    def on_trajectory(self, msg) -> None:
        start = time.perf_counter()
        try:
            traj = decode_trajectory(msg, expected_dim=self.scorer.feature_dim)
            refusal = self.unreadable(traj.instruction)
            score = math.nan if refusal else self.scorer.score(traj.panoramas, traj.actions, traj.instruction)
        except (MessageError, ValueError) as e:
            self.status(f"ignored trajectory: {e}", "trajectory")
            return
        if refusal:
            self.status(f"not scoring episode {traj.episode} ({traj.instr_id}): {refusal}", "unreadable instruction")
        else:
            self.health.latencies.append(time.perf_counter() - start)
            self.health.values["scored"] = str(int(self.health.values["scored"]) + 1)
        self.health.episode = traj.episode
        self.pub_score.publish(encode_score(CriticScore(traj.episode, traj.instr_id, score)))

    def on_score_request(self, request, response):
        n = len(request.trajectories)
        try:
            if not 1 <= n <= MAX_SCORE_BATCH:
                raise MessageError(f"{n} trajectories in one request; send 1 to {MAX_SCORE_BATCH}")
            trajs: list[CompletedTrajectory] = []
            for i, msg in enumerate(request.trajectories):
                try:
                    trajs.append(decode_trajectory(msg, expected_dim=self.scorer.feature_dim))
                except MessageError as e:
                    raise MessageError(f"entry {i}: {e}") from None
            for i, t in enumerate(trajs):
                refusal = self.unreadable(t.instruction)
                if refusal:
                    raise MessageError(f"entry {i}: not scoring {t.instruction[:60]!r}: {refusal}")
            scores, log_probs, tokens = self.scorer.score_batch([(t.panoramas, t.actions, t.instruction)
                                                                 for t in trajs])
        except (MessageError, ValueError) as e:
            self.status(f"rejected {T.SCORE_SERVICE} request: {e}", "service request")
            response.ok, response.reason = False, str(e)
            return response
        response.ok, response.scores, response.log_probs, response.tokens = True, scores, log_probs, tokens
        return response


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_critic_node", CriticNode, (CheckpointError, ValueError), argv)


if __name__ == "__main__":
    sys.exit(main())
