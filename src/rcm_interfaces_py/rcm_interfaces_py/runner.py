"""What every node of the stack shares: parameter declaration, and the one `main()` (init, construct,
spin, clean shutdown in `finally`).

A construction error of the expected kinds (bad parameter, missing file) becomes one readable line on
stderr and exit status 1, not a traceback. rclpy is imported here lazily, so the rest of this package
stays ROS-free.
"""

from __future__ import annotations

import sys
from collections.abc import Callable


def declare_parameters(node, parameters: dict[str, tuple[object, str]]) -> dict[str, object]:
    """Declare each `name: (default, description)` on the node; return the values in effect."""
    from rcl_interfaces.msg import ParameterDescriptor

    for name, (default, text) in parameters.items():
        node.declare_parameter(name, default, ParameterDescriptor(description=text))
    return {name: node.get_parameter(name).value for name in parameters}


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
