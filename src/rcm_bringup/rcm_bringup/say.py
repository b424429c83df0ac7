"""`rcm_say "walk past the sofa and stop at the door"`: send a free-form instruction to a running stack
(the same as `ros2 topic pub --once instruction std_msgs/msg/String`), follow the agent as it moves
and print the episode result with the critic's score. A rejected instruction prints the simulator's
reason and exits 1, and so does an instruction the navigator refuses (too few words it knows).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
from rcm_interfaces_py.codecs import decode_episode, decode_observation, decode_result
from rcm_interfaces_py.messages import InstructionError, instruction_key, normalize_instruction
from std_msgs.msg import String

from rcm_interfaces_py import topics as T

REFUSAL_WAIT_S = 1.0  # how long a refused result waits for the navigator's status line (it names the words)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="rcm_say", description=__doc__.splitlines()[0])
    ap.add_argument("instruction")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the episode result")
    args, ros_args = ap.parse_known_args(argv[1:])
    try:  # the key the simulator will give the episode's observations
        key = instruction_key(normalize_instruction(args.instruction))
    except InstructionError:
        key = None
    rclpy.init(args=["rcm_say", *ros_args])
    node = rclpy.create_node("rcm_say")
    state: dict = {"episode": None, "result": None, "rejected": None, "sent": False, "refusals": {}}

    def on_episode(msg) -> None:  # the simulator's announcement of the episode our instruction started
        ep = decode_episode(msg)
        if state["sent"] and ep.free and ep.instruction_key == key and state["episode"] is None:
            state["episode"] = ep.episode

    def on_obs(msg) -> None:
        obs = decode_observation(msg)
        if obs.episode == state["episode"]:
            print(f"step {obs.step}: at {obs.viewpoint[:8]}, heading {math.degrees(obs.heading):.0f} deg, "
                  f"{len(obs.candidates)} directions", flush=True)

    def on_result(msg) -> None:
        res = decode_result(msg)
        if state["episode"] is not None and res.episode == state["episode"]:
            state["result"] = res

    def on_status(msg: String) -> None:
        if "rejected instruction" in msg.data and state["sent"] and state["episode"] is None:
            state["rejected"] = msg.data
        elif msg.data.startswith("navigator: refusing episode "):  # may overtake the announcement
            state["refusals"][msg.data.split()[3]] = msg.data

    pub = node.create_publisher(String, T.INSTRUCTION, T.qos(T.INSTRUCTION))
    node.create_subscription(T.msg_class(T.EPISODE), T.EPISODE, on_episode, T.qos(T.EPISODE))
    node.create_subscription(T.msg_class(T.OBSERVATION), T.OBSERVATION, on_obs, T.qos(T.OBSERVATION))
    node.create_subscription(T.msg_class(T.RESULT), T.RESULT, on_result, T.qos(T.RESULT))
    node.create_subscription(String, T.STATUS, on_status, T.qos(T.STATUS))
    try:
        end = time.monotonic() + 10.0
        peers = (T.EPISODE, T.OBSERVATION, T.RESULT, T.STATUS)  # the simulator's publishers we need
        while (pub.get_subscription_count() == 0 or not all(node.count_publishers(t) for t in peers)) \
                and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:  # let our subscriptions match before the episode starts
            rclpy.spin_once(node, timeout_sec=0.05)
        state["sent"] = True
        pub.publish(String(data=args.instruction))
        end = time.monotonic() + args.timeout
        while state["result"] is None and state["rejected"] is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        res = state["result"]
        # the navigator's reason comes on another topic than the refused result: no order between them
        end = time.monotonic() + REFUSAL_WAIT_S
        while res is not None and res.status == "refused" and str(res.episode) not in state["refusals"] \
                and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    if state["rejected"]:
        print(f"rcm_say: {state['rejected']}", file=sys.stderr)
        return 1
    if state["result"] is None:
        print(f"rcm_say: no episode result within {args.timeout:.0f} s (is the stack running in free mode?)",
              file=sys.stderr)
        return 1
    r = state["result"]
    if r.status == "refused":
        print(f"rcm_say: {state['refusals'].get(str(r.episode)) or r.reason}", file=sys.stderr)
        return 1
    score = r.metrics["critic_score"]
    print(f"{r.status} after {int(r.metrics['steps'])} moves: {' -> '.join(v[:8] for v in r.trajectory)}")
    print(f"critic score {'missing' if math.isnan(score) else f'{score:.3f}'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
