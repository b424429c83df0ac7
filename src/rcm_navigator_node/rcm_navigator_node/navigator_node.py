"""`rcm_navigator_node`: the reasoning navigator as a ROS 2 node (wraps `decider.Decider`).

Subscribes to `instruction` (std_msgs/String) and `observation`; publishes one `cmd_move` per
observation. Bad input (an unusable instruction, features of the wrong size, an observation out of
sequence) is logged and reported on `status`; the node keeps serving.
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from rcm_interfaces_py.codecs import MessageError, decode_observation, encode_move
from rcm_interfaces_py.messages import InstructionError
from rcm_interfaces_py.runner import declare_parameters, run_node
from std_msgs.msg import String

from rcm_interfaces_py import topics as T

from .checkpoint import CheckpointError
from .decider import Decider

PARAMETERS = {
    "checkpoint": ("", "navigator checkpoint; empty = the shipped default trained on the default world"),
    "decision_mode": ("greedy", "greedy (argmax) or sample"),
    "seed": (0, "seed for sampling"),
    "device": ("cpu", "torch device"),
}


class NavigatorNode(Node):
    def __init__(self) -> None:
        super().__init__("rcm_navigator")
        p = declare_parameters(self, PARAMETERS)
        self.decider = Decider(p["checkpoint"] or None, p["decision_mode"], int(p["seed"]), p["device"])
        self.pub_move = self.create_publisher(T.msg_class(T.MOVE), T.MOVE, T.qos(T.MOVE))
        self.pub_status = self.create_publisher(String, T.STATUS, T.qos(T.STATUS))
        self.create_subscription(String, T.INSTRUCTION, self.on_instruction, T.qos(T.INSTRUCTION))
        self.create_subscription(T.msg_class(T.OBSERVATION), T.OBSERVATION, self.on_observation, T.qos(T.OBSERVATION))
        self.get_logger().info(f"ready: {self.decider.checkpoint} (D = {self.decider.feature_dim}, "
                               f"{p['decision_mode']})")

    def status(self, text: str) -> None:
        self.get_logger().warning(text)
        self.pub_status.publish(String(data=f"navigator: {text}"))

    def on_instruction(self, msg: String) -> None:
        try:
            move = self.decider.set_instruction(msg.data)
        except InstructionError as e:
            self.status(f"ignored instruction: {e}")
            return
        unknown, total = self.decider.unknown_words
        if total and unknown * 2 > total:
            self.status(f"instruction: {unknown} of {total} words are not in the vocabulary")
        if move is not None:
            self.pub_move.publish(encode_move(move))

    def on_observation(self, msg) -> None:
        try:
            obs = decode_observation(msg, expected_dim=self.decider.feature_dim)
            move = self.decider.decide(obs)
        except (MessageError, ValueError) as e:
            self.status(f"ignored observation: {e}")
            return
        if move is not None:
            self.pub_move.publish(encode_move(move))


def main(argv: list[str] | None = None) -> int:
    return run_node("rcm_navigator_node", NavigatorNode, (CheckpointError, ValueError), argv)


if __name__ == "__main__":
    sys.exit(main())
