"""The one home of every constant the packages share (docs/conventions.md explains each).

Panorama, action space, splits, success radius, episode limit, input bounds and the models' sizes
are defined here and imported everywhere else, so no two places can disagree.
"""

from __future__ import annotations

# --- panorama (Matterport3DSimulator discretisation) -------------------------------------------
NUM_VIEWS = 36  # 12 headings x 3 elevations; views 0-11 at -30 deg, 12-23 at 0, 24-35 at +30
VIEWS_PER_ROW = 12
VIEW_STEP_DEG = 30.0  # heading and elevation step between neighbouring views
ORIENT_DIM = 128  # [sin h, cos h, sin e, cos e] tiled 32 times

# --- action space -------------------------------------------------------------------------------
STOP = 0  # candidate 0: an all-zero feature; candidates 1..n are the navigable neighbours
DEFAULT_MAX_STEPS = 10  # RCM's episode limit: a forced stop after this many moves

# --- data -----------------------------------------------------------------------------------------
SPLITS = ("train", "val_seen", "val_unseen", "test")
SUCCESS_DISTANCE = 3.0  # metres: R2R's success radius (graph distance to the goal)
MAX_FEATURE_DIM = 16384  # bound on D read from input: 36 x 16384 float32 = 2.4 MB per panorama
MIN_KNOWN_SHARE = 0.5  # the nodes refuse an instruction with a smaller share of words in their vocabulary

# --- batching -------------------------------------------------------------------------------------
EVAL_CHUNK = 256  # episodes per batched rollout when evaluating or scoring a whole split (256: +8 % over 128)

# --- model sizes (the paper's appendix values) ------------------------------------------------------
EMBEDDING_DIM = 300
HIDDEN = 512  # language LSTM, trajectory LSTM, critic decoder
HISTORY_ATTENTION_DIM = 256
TEXT_ATTENTION_DIM = 512
VISUAL_ATTENTION_DIM = 256
ACTION_DIM = 256  # W_c and W_u project to this
DROPOUT = 0.5


def input_dim(feature_dim: int) -> int:
    """Width of a panorama view or candidate fed to the models: image feature D + orientation."""
    return feature_dim + ORIENT_DIM
