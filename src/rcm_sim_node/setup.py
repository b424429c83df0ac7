"""Install script of rcm_sim_node (ament_python; see tools/ament_setup.py for the two layouts)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from ament_setup import ament_setup  # noqa: E402

ament_setup(
    __file__,
    "rcm_sim_node",
    "R2R-format world, procedural houses, batched panoramic environment, official metrics and the simulator node",
    scripts={
        "rcm_world": "rcm_sim_node.world.generate:main",
        "rcm_eval": "rcm_sim_node.evaluate_cli:main",
        "rcm_baselines": "rcm_sim_node.baselines:main",
        "rcm_sim_node": "rcm_sim_node.sim_node:main",
        "rcm_record": "rcm_sim_node.recorder:main",
        "rcm_replay": "rcm_sim_node.replay:main",
        "rcm_demo": "rcm_sim_node.demo:main",
        "rcm_say": "rcm_sim_node.say:main",
    },
)
