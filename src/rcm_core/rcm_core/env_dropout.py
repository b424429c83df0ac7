"""Environmental dropout (Tan et al., R2R-EnvDrop, NAACL 2019): one channel mask per trajectory.

Element-wise dropout masks each view independently, so the model still sees every feature channel
somewhere along the path. Environmental dropout drops the same image-feature channels in every view
of every panorama of a trajectory (and in its action features), as if the whole path were seen in a
house that looks different: the procedural world's unseen houses differ from the seen ones by
per-house channel gains and shifts (rcm_world.render). The orientation features after the first
`feature_dim` channels are never dropped. Kept channels are scaled by 1 / (1 - p). Training-time
only; a measured deviation, off by default (`critic.env_dropout`, `supervised.env_dropout`).
"""

from __future__ import annotations

import numpy as np
import torch


def channel_masks(batch: int, feature_dim: int, p: float, rng: np.random.Generator) -> torch.Tensor:
    """[batch, feature_dim] inverted-dropout multipliers {0, 1 / (1 - p)}, one row per trajectory."""
    if not 0.0 <= p < 1.0:
        raise ValueError(f"environmental dropout p must be in [0, 1), got {p}")
    keep = rng.random((batch, feature_dim)) >= p
    return torch.from_numpy(keep.astype(np.float32) / (1.0 - p))


def apply_masks(x: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """x [B, ..., D+128]: multiply the first D channels by row b of `masks` [B, D] for every b."""
    d = masks.shape[1]
    shape = (masks.shape[0],) + (1,) * (x.dim() - 2) + (d,)
    image = x[..., :d] * masks.to(x.device, x.dtype).view(shape)
    return torch.cat([image, x[..., d:]], -1)


def drop_environment(panoramas: torch.Tensor, actions: torch.Tensor, feature_dim: int, p: float,
                     rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """The critic's inputs (panoramas [B, T, 36, D+128], actions [B, T, D+128]) with one mask per
    trajectory shared by both; unchanged at p = 0."""
    if p == 0.0:
        return panoramas, actions
    masks = channel_masks(panoramas.shape[0], feature_dim, p, rng)
    return apply_masks(panoramas, masks), apply_masks(actions, masks)
