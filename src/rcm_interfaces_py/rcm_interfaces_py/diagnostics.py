"""Machine-readable health on `/diagnostics` (diagnostic_msgs/DiagnosticArray, the ROS convention):
one DiagnosticStatus per node, published at 1 Hz, that a launcher, a test or `rqt_robot_monitor`
reads instead of log lines.

Each status is named after its node (e.g. `rcm_sim`), level OK once the node serves (WARN while it
waits for a peer or has refused input in the last period, ERROR never: a node that cannot serve
exits). Its key-value pairs always include `ready` ("true"/"false"), `episode` (the one served, or
"-"), `rejected.<reason>` counts since start, and decision-latency figures where the node decides
(`latency_ms.p50`, `latency_ms.max` over the last LATENCY_WINDOW decisions).
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

LATENCY_WINDOW = 256
OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN


class Health:
    """A node's running health figures: bounded (a window of latencies, counters by reason)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.ready = False
        self.episode: int | None = None
        self.rejected: Counter[str] = Counter()
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.values: dict[str, str] = {}  # node-specific figures
        self._rejected_seen = 0

    def message(self, stamp: Time, text: str, level: bytes | None = None) -> DiagnosticArray:
        total = sum(self.rejected.values())
        if level is None:
            level = OK if self.ready and total == self._rejected_seen else WARN
        self._rejected_seen = total
        pairs = {"ready": str(self.ready).lower(), "episode": "-" if self.episode is None else str(self.episode),
                 **{f"rejected.{k}": str(v) for k, v in sorted(self.rejected.items())}, **self.values}
        if self.latencies:
            ordered = sorted(self.latencies)
            pairs["latency_ms.p50"] = f"{1e3 * ordered[len(ordered) // 2]:.2f}"
            pairs["latency_ms.max"] = f"{1e3 * ordered[-1]:.2f}"
        status = DiagnosticStatus(level=level, name=self.name, message=text, hardware_id="",
                                  values=[KeyValue(key=k, value=v) for k, v in pairs.items()])
        return DiagnosticArray(header=Header(stamp=stamp), status=[status])


def status_values(array: DiagnosticArray) -> Iterable[tuple[str, int, str, dict[str, str]]]:
    """(name, level, message, key-values) of each status in a DiagnosticArray (for readers and tests)."""
    for s in array.status:
        yield s.name, int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level), \
            s.message, {kv.key: kv.value for kv in s.values}
