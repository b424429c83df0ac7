"""Install script of rcm_trainer (ament_python; see tools/ament_setup.py for the two layouts)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from ament_setup import ament_setup  # noqa: E402

ament_setup(
    __file__,
    "rcm_trainer",
    "Offline trainer for RCM + SIL: critic pre-training, SL, RL, SIL, evaluation and ablations",
    scripts={
        "rcm_train": "rcm_trainer.cli:main",
    },
)
