"""Starting the stack's nodes as separate processes (launch_ros is not on PyPI).

Every process gets `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` and the caller's `ROS_DOMAIN_ID`, so DDS
traffic stays on loopback and runs never see each other. Used by the demo, the integration tests
and the benchmark.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

MODULES = {
    "sim": "rcm_sim_node.sim_node",
    "navigator": "rcm_navigator_node.navigator_node",
    "critic": "rcm_critic_node.critic_node",
    "recorder": "rcm_bringup.recorder",
}


def ros_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def free_domain_id() -> int:
    """A domain id for one run; distinct runs on one machine pick different ones (10..99)."""
    return 10 + (os.getpid() * 7 + random.SystemRandom().randrange(90)) % 90


@dataclass
class NodeProcess:
    name: str
    proc: subprocess.Popen
    log: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        self.signal(sig)
        return self.reap(timeout)

    def signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def reap(self, timeout: float = 10.0) -> int:
        """Wait for the process to exit after `signal`, killing it after `timeout` seconds."""
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.proc.returncode

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@dataclass
class Stack:
    domain_id: int
    log_dir: Path
    procs: dict[str, NodeProcess] = field(default_factory=dict)

    def start(self, role: str, params: dict | None = None, args: list[str] | None = None,
              name: str | None = None) -> NodeProcess:
        name = name or role
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f"{name}.log"
        cmd = [sys.executable, "-m", MODULES[role], *(args or [])]
        if params:
            cmd += ["--ros-args"] + [x for k, v in params.items() for x in ("-p", f"{k}:={_param(v)}")]
        f = log.open("w")
        proc = subprocess.Popen(cmd, env=ros_env(self.domain_id), stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.procs[name] = NodeProcess(name, proc, log)
        return self.procs[name]

    def stop_all(self) -> None:
        """The nodes first, then the rest (the recorder last, so it keeps what they sent while stopping).
        Each group is signalled at once and then reaped: a node's shutdown takes most of a second."""
        nodes = [p for name, p in self.procs.items() if name in ("sim", "navigator", "critic")]
        rest = [p for p in self.procs.values() if p not in nodes]
        for group in (nodes, rest):
            for p in group:
                p.signal(signal.SIGTERM if p.name == "recorder" else signal.SIGINT)
            for p in group:
                p.reap()

    def wait(self, name: str, timeout: float) -> int | None:
        try:
            return self.procs[name].proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None


def _param(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if v else "''"
    return str(v)


def wait_for(predicate, timeout: float, period: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period)
    return predicate()


class DiagnosticsListener:
    """Reads /diagnostics of a domain in this process (its own rclpy context and spinning thread): the
    latest (level, message, key-values) of each node, so a launcher or a test waits for readiness from
    the nodes' health, not from their log lines.

        with DiagnosticsListener(domain_id) as diag:
            diag.wait_ready(["rcm_sim", "rcm_navigator"], 60)
    """

    def __init__(self, domain_id: int) -> None:
        self.domain_id = domain_id
        self.latest: dict[str, tuple[int, str, dict[str, str]]] = {}

    def __enter__(self) -> DiagnosticsListener:
        import threading

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rcm_interfaces_py.diagnostics import status_values

        from rcm_interfaces_py import topics as T

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node("rcm_diagnostics_listener", context=self.context)

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for name, level, text, values in status_values(msg):
                self.latest[name] = (level, text, values)

        self.node.create_subscription(DiagnosticArray, T.DIAGNOSTICS, on_diagnostics, T.qos(T.DIAGNOSTICS))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.executor.shutdown()
        self.thread.join(5.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def values(self, name: str) -> dict[str, str]:
        return self.latest.get(name, (0, "", {}))[2]

    def wait_ready(self, names: list[str], timeout: float) -> bool:
        return wait_for(lambda: all(self.values(n).get("ready") == "true" for n in names), timeout)
