"""Install script of rcm_interfaces_py (ament_python; see tools/ament_setup.py for the two layouts)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from ament_setup import ament_setup  # noqa: E402

ament_setup(
    __file__,
    "rcm_interfaces_py",
    "Message types, codecs, topic names and QoS of the RCM navigation stack",
    scripts={
    },
)
