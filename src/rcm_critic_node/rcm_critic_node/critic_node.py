"""`rcm_critic_node`: the matching critic as a ROS 2 node.

Scores each completed trajectory on `trajectory` with the cycle-reconstruction reward
R_intr = p_beta(X | tau) ** (1 / |X|) and publishes it on `critic_score`. The same scoring is offered
as the service `score_trajectory` (rcm_msgs/srv/ScoreTrajectory, a batch of trajectories in the
topic's encoding -> reward, log p(X | tau) and token count each), for the navigator's beam re-ranking,
the trainer or any other node. Malformed input is logged and reported on `status` (and, for the
service, in the response); the node keeps serving.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from rclpy.node import Node
from rcm_interfaces_py.codecs import MessageError, decode_trajectory, encode_score
from rcm_interfaces_py.messages import MAX_SCORE_BATCH, CompletedTrajectory, CriticScore
from rcm_interfaces_py.runner import declare_parameters, run_node
from rcm_navigator_node.checkpoint import CheckpointError, load_model
from std_msgs.msg import String

from rcm_interfaces_py import topics as T
from rcm_msgs.srv import ScoreTrajectory

from .speaker import CriticConfig, MatchingCritic, length_normalised

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "assets" / "critic_default.pt"
PARAMETERS = {
    "checkpoint": ("", "critic checkpoint; empty = the shipped default trained on the default world"),
    "device": ("cpu", "torch device"),
}


class TrajectoryScorer:
    """ROS-free: a loaded critic that scores (trajectory, instruction) pairs."""

    def __init__(self, checkpoint: Path | None = None, device: str = "cpu") -> None:
        self.path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        model, self.vocab, blob = load_model(self.path, "critic", MatchingCritic, CriticConfig)
        self.device = torch.device(device)
        self.model = model.to(self.device).float().eval()
        self.feature_dim = int(blob["feature_dim"])

    def score(self, panoramas, actions, instruction: str) -> float:
        return self.score_batch([(panoramas, actions, instruction)])[0][0]

    @torch.no_grad()
    def score_batch(self, items: list[tuple]) -> tuple[list[float], list[float], list[int]]:
        """(panoramas [T, 36, F], actions [T, F], instruction) each -> (R_intr, log p(X | tau), |X|) lists."""
        tokens, lengths = self.vocab.batch([text for _, _, text in items])
        steps = torch.tensor([len(a) for _, a, _ in items])
        t_max, f = int(steps.max()), items[0][1].shape[1]
        panos = torch.zeros(len(items), t_max, items[0][0].shape[1], f)
        acts = torch.zeros(len(items), t_max, f)
        for i, (p, a, _) in enumerate(items):
            panos[i, : len(a)], acts[i, : len(a)] = torch.from_numpy(p), torch.from_numpy(a)
        lengths_t = torch.from_numpy(lengths)
        log_probs = self.model.instruction_log_prob(panos.to(self.device), acts.to(self.device), steps,
                                                    torch.from_numpy(tokens).to(self.device), lengths_t).cpu()
        # R_intr as MatchingCritic.intrinsic_reward computes it, from the same decoder pass
        scores = length_normalised(log_probs, lengths_t)
        return scores.tolist(), log_probs.tolist(), [int(n) for n in lengths]


class CriticNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_critic")
        p = declare_parameters(self, PARAMETERS)
        self.scorer = TrajectoryScorer(p["checkpoint"] or None, p["device"])
        self.pub_score = self.create_publisher(T.msg_class(T.SCORE), T.SCORE, T.qos(T.SCORE))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(T.msg_class(T.TRAJECTORY), T.TRAJECTORY, self.on_trajectory, T.qos(T.TRAJECTORY))
        self.create_service(ScoreTrajectory, T.SCORE_SERVICE, self.on_score_request)
        self.get_logger().info(f"ready: {self.scorer.path} (D = {self.scorer.feature_dim})")

    def on_trajectory(self, msg) -> None:
        try:
            traj = decode_trajectory(msg, expected_dim=self.scorer.feature_dim)
            score = self.scorer.score(traj.panoramas, traj.actions, traj.instruction)
        except (MessageError, ValueError) as e:
            self.get_logger().warning(f"ignored trajectory: {e}")
            self.pub_status.publish(String(data=f"critic: ignored trajectory: {e}"))
            return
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
            scores, log_probs, tokens = self.scorer.score_batch([(t.panoramas, t.actions, t.instruction)
                                                                 for t in trajs])
        except (MessageError, ValueError) as e:
            self.get_logger().warning(f"rejected {T.SCORE_SERVICE} request: {e}")
            self.pub_status.publish(String(data=f"critic: rejected {T.SCORE_SERVICE} request: {e}"))
            response.ok, response.reason = False, str(e)
            return response
        response.ok, response.scores, response.log_probs, response.tokens = True, scores, log_probs, tokens
        return response


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_critic_node", CriticNode, (CheckpointError, ValueError), argv)


if __name__ == "__main__":
    sys.exit(main())
