"""Topic names (relative, so `__ns` remapping works), their message types and QoS, defined once.

- instruction: std_msgs/String, the user's goal (free mode), read by the simulator only, through a
  reliable + volatile subscription: it matches any reliable publisher, volatile (`ros2 topic pub`,
  rclpy's default QoS) or transient_local. (A goal latched before the simulator started is not
  replayed to it: a transient_local twin subscription would do that, but would make every volatile
  publisher log an "incompatible QoS" warning.)
- episode: the simulator's announcement of the episode it serves, with its instruction
  (Int32MultiArray, codecs.py), reliable + transient_local, depth 1: a late navigator still gets the
  live episode, and the navigator follows no instruction but the announced one.
- observation / cmd_move: reliable, volatile. Each decision is triggered by one observation and
  answered by one move, so neither may be dropped (best effort would stall an episode).
- episode_result, critic_score: reliable + transient_local, depth 50 (a late tool still sees recent
  results and scores: DDS can match the critic with a recorder seconds after the simulator, and a
  volatile score was then lost to the bag; the simulator takes only the score of the episode it is
  scoring, so a late joiner's history does not disturb it).
- trajectory / status: reliable, volatile.
- pose (geometry_msgs/PoseStamped), path (nav_msgs/Path: the episode walked so far), reference_path
  (nav_msgs/Path: the dataset episode's reference; empty in free mode) and map_markers
  (visualization_msgs/MarkerArray: the house's graph, room labels, the goal), all in frame `map`
  (visualization.py); the paths and markers latched (depth 1), so a display that opens late shows them.
- observer_ready (std_msgs/Int32MultiArray, codecs.py): a recorder's report of how many publishers
  each of its subscriptions has matched (from DDS matched events), latched depth 1 per observer. The
  graph shows a subscription before every publisher has matched it; the simulator starts the first
  episode only when each reporting observer has matched every publisher it sees on the volatile
  topics (CONFIRMED_TOPICS), so no early message is lost to the bag.
- /diagnostics (diagnostic_msgs/DiagnosticArray): each node's health at 1 Hz, the ROS convention's
  absolute topic (diagnostics.py).
"""

from __future__ import annotations

from dataclasses import dataclass

INSTRUCTION = "instruction"
EPISODE = "episode"
OBSERVATION = "observation"
MOVE = "cmd_move"
RESULT = "episode_result"
TRAJECTORY = "trajectory"
SCORE = "critic_score"
STATUS = "status"
POSE = "pose"
PATH = "path"
REFERENCE_PATH = "reference_path"
MARKERS = "map_markers"
OBSERVER_READY = "observer_ready"
DIAGNOSTICS = "/diagnostics"
SCORE_SERVICE = "score_trajectory"


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str  # ROS type, e.g. "std_msgs/msg/String"
    latched: bool
    depth: int


TOPICS: dict[str, TopicSpec] = {
    INSTRUCTION: TopicSpec(INSTRUCTION, "std_msgs/msg/String", False, 10),
    EPISODE: TopicSpec(EPISODE, "std_msgs/msg/Int32MultiArray", True, 1),
    OBSERVATION: TopicSpec(OBSERVATION, "std_msgs/msg/Float32MultiArray", False, 10),
    MOVE: TopicSpec(MOVE, "std_msgs/msg/Int32MultiArray", False, 10),
    RESULT: TopicSpec(RESULT, "std_msgs/msg/Float64MultiArray", True, 50),
    TRAJECTORY: TopicSpec(TRAJECTORY, "std_msgs/msg/Float32MultiArray", False, 10),
    SCORE: TopicSpec(SCORE, "std_msgs/msg/Float64MultiArray", True, 50),
    STATUS: TopicSpec(STATUS, "std_msgs/msg/String", False, 50),
    POSE: TopicSpec(POSE, "geometry_msgs/msg/PoseStamped", False, 10),
    PATH: TopicSpec(PATH, "nav_msgs/msg/Path", True, 1),
    REFERENCE_PATH: TopicSpec(REFERENCE_PATH, "nav_msgs/msg/Path", True, 1),
    MARKERS: TopicSpec(MARKERS, "visualization_msgs/msg/MarkerArray", True, 1),
    OBSERVER_READY: TopicSpec(OBSERVER_READY, "std_msgs/msg/Int32MultiArray", True, 1),
    DIAGNOSTICS: TopicSpec(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", False, 10),
}
# volatile topics whose early messages a late-matching observer would lose: what observer_ready confirms
CONFIRMED_TOPICS = (OBSERVATION, MOVE, TRAJECTORY, STATUS, POSE)
# the message packages a type name may come from (a bag's type names are input: nothing else is imported)
MESSAGE_PACKAGES = ("std_msgs", "geometry_msgs", "nav_msgs", "visualization_msgs", "diagnostic_msgs")


def qos(name: str):
    """The rclpy QoS profile of a topic (imports rclpy lazily: the rest of this package is ROS-free)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = TOPICS[name]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched else DurabilityPolicy.VOLATILE)


def msg_class(name: str):
    return message_class(TOPICS[name].type_name)


def message_class(type_name: str):
    """The Python class of a ROS type name ("pkg/msg/Name") from MESSAGE_PACKAGES, or None."""
    import importlib

    pkg, kind, name = (type_name.split("/") + ["", ""])[:3]
    if pkg not in MESSAGE_PACKAGES or kind != "msg" or not (name.isidentifier() and name[:1].isupper()):
        return None
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name, None)
    return cls if isinstance(cls, type) else None
