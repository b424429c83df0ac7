"""Install script of rcm_critic_node (ament_python; see tools/ament_setup.py for the two layouts)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from ament_setup import ament_setup  # noqa: E402

ament_setup(
    __file__,
    "rcm_critic_node",
    "Matching critic (speaker) of RCM and the critic node",
    scripts={
        "rcm_critic_node": "rcm_critic_node.critic_node:main",
    },
)
