"""Install script of rcm_navigator_node (ament_python; see tools/ament_setup.py for the two layouts)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from ament_setup import ament_setup  # noqa: E402

ament_setup(
    __file__,
    "rcm_navigator_node",
    "Reasoning navigator policy of RCM and the navigator node",
    scripts={
        "rcm_navigator_node": "rcm_navigator_node.navigator_node:main",
    },
)
