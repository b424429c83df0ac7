"""`rcm_critic_node`: the matching critic as a ROS 2 node.

Scores each completed trajectory on `trajectory` with the cycle-reconstruction reward
R_intr = p_beta(X | tau) ** (1 / |X|) and publishes it on `critic_score`. Malformed input is logged
and reported on `status`; the node keeps serving.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from rclpy.node import Node
from rcm_interfaces_py.codecs import MessageError, decode_trajectory, encode_score
from rcm_interfaces_py.messages import CriticScore
from rcm_interfaces_py.runner import declare_parameters, run_node
from rcm_navigator_node.checkpoint import CheckpointError, load_model
from std_msgs.msg import String

from rcm_interfaces_py import topics as T

from .speaker import CriticConfig, MatchingCritic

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

    @torch.no_grad()
    def score(self, panoramas, actions, instruction: str) -> float:
        tokens, lengths = self.vocab.batch([instruction])
        p = torch.from_numpy(panoramas).unsqueeze(0).to(self.device)
        a = torch.from_numpy(actions).unsqueeze(0).to(self.device)
        steps = torch.tensor([p.shape[1]])
        return float(self.model.intrinsic_reward(p, a, steps, torch.from_numpy(tokens).to(self.device),
                                                 torch.from_numpy(lengths))[0])


class CriticNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_critic")
        p = declare_parameters(self, PARAMETERS)
        self.scorer = TrajectoryScorer(p["checkpoint"] or None, p["device"])
        self.pub_score = self.create_publisher(T.msg_class(T.SCORE), T.SCORE, T.qos(T.SCORE))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(T.msg_class(T.TRAJECTORY), T.TRAJECTORY, self.on_trajectory, T.qos(T.TRAJECTORY))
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


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_critic_node", CriticNode, (CheckpointError, ValueError), argv)


if __name__ == "__main__":
    sys.exit(main())
