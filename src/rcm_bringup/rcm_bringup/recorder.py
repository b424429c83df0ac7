"""`rcm_record`: record every topic of the stack into one rosbag2 bag (MCAP storage, metadata v9).

Messages are taken raw (serialized CDR) and written as they are, each topic with the QoS its
publishers offer (latched topics as transient_local), so `ros2 bag play` recreates the publishers
faithfully. Subscriptions keep all messages (KEEP_ALL) so bursts are not overwritten. SIGINT or
SIGTERM closes the bag complete and readable. Episode boundaries are the `episode_result` messages
(and observations with step 0); `rcm_replay --summary` lists them.

On `observer_ready` (latched) the recorder reports how many publishers each subscription has matched,
from DDS matched events, whenever that changes: the graph lists a subscription before every publisher
has matched it, and a simulator waiting for observers starts only once they have (topics.py).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.event_handler import QoSSubscriptionMatchedInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcm_interfaces_py.codecs import encode_observer_report
from rcm_interfaces_py.messages import ObserverReport
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rcm_interfaces_py import topics as T

_INFINITE = QosTime(sec=2147483647, nsec=4294967295)


def bag_qos(spec: T.TopicSpec) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=spec.depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if spec.latched else QosDurability.VOLATILE,
               deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


class Recorder(Node):
    def __init__(self, output: Path) -> None:
        super().__init__("rcm_recorder")
        self.writer = Writer(output, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        store = get_typestore(Stores.ROS2_JAZZY)
        self.counts: dict[str, int] = {}
        self.connections = {}
        # created before the subscriptions: a simulator that sees them sees this observer's reports too
        self.pub_ready = self.create_publisher(T.msg_class(T.OBSERVER_READY), T.OBSERVER_READY,
                                               T.qos(T.OBSERVER_READY))
        self.report = ObserverReport(f"{self.get_fully_qualified_name()}@{os.getpid()}", {})
        for name, spec in T.TOPICS.items():
            topic = self.resolve_topic_name(name)
            self.connections[name] = self.writer.add_connection(topic, spec.type_name, typestore=store,
                                                                offered_qos_profiles=[bag_qos(spec)])
            profile = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched
                                 else DurabilityPolicy.VOLATILE)
            self.report.matched[name] = 0
            self.create_subscription(T.msg_class(name), name, lambda raw, n=name: self.on_message(n, raw), profile,
                                     raw=True, event_callbacks=SubscriptionEventCallbacks(
                                         matched=lambda info, n=name: self.on_matched(n, info)))
            self.counts[name] = 0
        self.pub_ready.publish(encode_observer_report(self.report))
        self.output = output
        self.get_logger().info(f"recording {len(T.TOPICS)} topics to {output}")

    def on_message(self, name: str, raw: bytes) -> None:
        self.writer.write(self.connections[name], time.time_ns(), raw)
        self.counts[name] += 1

    def on_matched(self, name: str, info: QoSSubscriptionMatchedInfo) -> None:
        if self.report.matched[name] != info.current_count:
            self.report.matched[name] = info.current_count
            self.pub_ready.publish(encode_observer_report(self.report))

    def close(self) -> None:
        self.writer.close()
        self.get_logger().info(f"closed {self.output}: " + ", ".join(f"{k} {v}" for k, v in self.counts.items()))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="rcm_record", description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, help="bag folder (must not exist); default bags/rcm_<time>")
    args, ros_args = ap.parse_known_args(argv[1:])
    output = args.output or Path("bags") / f"rcm_{datetime.now():%Y%m%d_%H%M%S}"
    if output.exists():
        print(f"rcm_record: {output} already exists", file=sys.stderr)
        return 1
    output.parent.mkdir(parents=True, exist_ok=True)
    rclpy.init(args=[argv[0], *ros_args])
    node = Recorder(output)
    stop = {"now": False}

    def on_signal(signum, frame) -> None:  # SIGTERM and SIGINT both end the recording cleanly
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        while not stop["now"] and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    finally:
        node.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    print(os.fspath(output))
    return 0


if __name__ == "__main__":
    sys.exit(main())
