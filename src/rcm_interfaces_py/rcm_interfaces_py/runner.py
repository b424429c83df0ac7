"""What every node of the stack shares: parameter declaration, and the one `main()` (init, construct,
spin, clean shutdown in `finally`).

A construction error of the expected kinds (bad parameter, missing file) becomes one readable line on
stderr and exit status 1, not a traceback. rclpy is imported here lazily, so the rest of this package
stays ROS-free.
"""

from __future__ import annotations

import sys
from collections.abc import Callable


class ParameterError(ValueError):
    """A parameter of the wrong type or out of its range; the text names the parameter, the value and
    what is allowed."""


_KINDS = {bool: "a boolean (true/false)", int: "an integer", float: "a number", str: "a string"}


def check_parameter(name: str, value: object, default: object,
                    limits: tuple[float | None, float | None] | None = None) -> object:
    """`value` as the type of `default` (an integer is accepted where a number is declared), within
    `limits` (inclusive; None = unbounded). Raises ParameterError."""
    kind = type(default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if type(value) is not kind:
        raise ParameterError(f"parameter {name}: {value!r} is not {_KINDS[kind]}")
    low, high = limits or (None, None)
    if (low is not None and value < low) or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"<= {high}" if low is None else f"in [{low}, {high}]"
        raise ParameterError(f"parameter {name}: {value!r} is out of range (allowed: {allowed})")
    return value


def declare_parameters(node, parameters: dict[str, tuple[object, str]],
                       limits: dict[str, tuple[float | None, float | None]] | None = None) -> dict[str, object]:
    """Declare each `name: (default, description)` on the node; return the values in effect, checked
    by `check_parameter` (a wrong type or an out-of-range value raises ParameterError: one line, not a
    traceback). Parameters are declared with dynamic typing so that the check, not rclpy, judges them."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for name, (default, text) in parameters.items():
        node.declare_parameter(name, default, ParameterDescriptor(description=text, dynamic_typing=True))
        values[name] = check_parameter(name, node.get_parameter(name).value, default, (limits or {}).get(name))
    return values


def run_node(program: str, factory: Callable[[], object], errors: tuple[type[BaseException], ...],
             argv: list[str] | None = None, finished: Callable[[object], bool] | None = None) -> int:
    """Spin the node made by `factory` until shutdown (or until `finished(node)` is true)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        node = factory()
        if finished is None:
            rclpy.spin(node)
        else:
            while rclpy.ok() and not finished(node):
                rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    except errors as e:
        print(f"{program}: {e}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def publish_diagnostics(node, health, describe: Callable[[], str], period_s: float = 1.0) -> Callable[[], None]:
    """Publish `health` (diagnostics.Health) on /diagnostics every `period_s`, with `describe()` as its
    message, and once right away (a launcher waiting for readiness need not wait a period). Returns
    the publishing function, for a node to report a change at once."""
    from diagnostic_msgs.msg import DiagnosticArray

    from . import topics as T

    pub = node.create_publisher(DiagnosticArray, T.DIAGNOSTICS, T.qos(T.DIAGNOSTICS))

    def tick() -> None:
        pub.publish(health.message(node.get_clock().now().to_msg(), describe()))

    node.create_timer(period_s, tick)
    tick()
    return tick
