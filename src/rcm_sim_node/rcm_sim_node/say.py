"""`rcm_say "walk past the sofa and stop at the door"`: send a free-form instruction to a running stack
(the same as `ros2 topic pub --once instruction std_msgs/msg/String`), then print the moves' result:
the episode result with the critic's score.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
from rcm_interfaces_py.codecs import decode_result
from std_msgs.msg import String

from rcm_interfaces_py import topics as T


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="rcm_say", description=__doc__.splitlines()[0])
    ap.add_argument("instruction")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the episode result")
    args, ros_args = ap.parse_known_args(argv[1:])
    rclpy.init(args=["rcm_say", *ros_args])
    node = rclpy.create_node("rcm_say")
    got: dict = {"seen": -1}

    def on_result(msg) -> None:
        res = decode_result(msg)
        if "sent" not in got:
            got["seen"] = max(got["seen"], res.episode)  # latched results of earlier episodes
        elif res.episode > got["seen"] and res.status != "superseded":
            got["result"] = res

    pub = node.create_publisher(String, T.INSTRUCTION, T.qos(T.INSTRUCTION))
    node.create_subscription(T.msg_class(T.RESULT), T.RESULT, on_result, T.qos(T.RESULT))
    try:
        end = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:  # collect the latched results first
            rclpy.spin_once(node, timeout_sec=0.05)
        got["sent"] = True
        pub.publish(String(data=args.instruction))
        end = time.monotonic() + args.timeout
        while "result" not in got and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    if "result" not in got:
        print(f"rcm_say: no episode result within {args.timeout:.0f} s (is the stack running in free mode?)",
              file=sys.stderr)
        return 1
    r = got["result"]
    score = r.metrics["critic_score"]
    print(f"{r.status} after {int(r.metrics['steps'])} moves: {' -> '.join(v[:8] for v in r.trajectory)}")
    print(f"critic score {'missing' if math.isnan(score) else f'{score:.3f}'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
