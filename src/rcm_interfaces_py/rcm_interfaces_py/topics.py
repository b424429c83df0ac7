"""Topic names (relative, so `__ns` remapping works), their message types and QoS, defined once.

- instruction: std_msgs/String, reliable + transient_local, depth 1 (one-shot state: a late
  navigator still gets the current instruction).
- observation / cmd_move: reliable, volatile. Each decision is triggered by one observation and
  answered by one move, so neither may be dropped (best effort would stall an episode).
- episode_result, critic_score: reliable + transient_local, depth 50 (a late tool still sees recent
  results and scores: DDS can match the critic with a recorder seconds after the simulator, and a
  volatile score was then lost to the bag; the simulator takes only the score of the episode it is
  scoring, so a late joiner's history does not disturb it).
- trajectory / status: reliable, volatile.
"""

from __future__ import annotations

from dataclasses import dataclass

INSTRUCTION = "instruction"
OBSERVATION = "observation"
MOVE = "cmd_move"
RESULT = "episode_result"
TRAJECTORY = "trajectory"
SCORE = "critic_score"
STATUS = "status"
SCORE_SERVICE = "score_trajectory"


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str  # ROS type, e.g. "std_msgs/msg/String"
    latched: bool
    depth: int


TOPICS: dict[str, TopicSpec] = {
    INSTRUCTION: TopicSpec(INSTRUCTION, "std_msgs/msg/String", True, 1),
    OBSERVATION: TopicSpec(OBSERVATION, "std_msgs/msg/Float32MultiArray", False, 10),
    MOVE: TopicSpec(MOVE, "std_msgs/msg/Int32MultiArray", False, 10),
    RESULT: TopicSpec(RESULT, "std_msgs/msg/Float64MultiArray", True, 50),
    TRAJECTORY: TopicSpec(TRAJECTORY, "std_msgs/msg/Float32MultiArray", False, 10),
    SCORE: TopicSpec(SCORE, "std_msgs/msg/Float64MultiArray", True, 50),
    STATUS: TopicSpec(STATUS, "std_msgs/msg/String", False, 50),
}


def qos(name: str):
    """The rclpy QoS profile of a topic (imports rclpy lazily: the rest of this package is ROS-free)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = TOPICS[name]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched else DurabilityPolicy.VOLATILE)


def msg_class(name: str):
    from std_msgs import msg

    return getattr(msg, TOPICS[name].type_name.split("/")[-1])
