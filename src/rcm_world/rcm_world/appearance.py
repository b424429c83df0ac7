"""How different unseen houses look: a linear probe of room type from panoramic features.

Real unseen Matterport scans look different from the training scans (new furniture, light and
decor), which is why R2R agents lose most of their success on val_unseen. The procedural world
imitates this with a per-house appearance on top of the shared encoder. This module measures the
effect: a ridge-regression probe reads the room type from a viewpoint's mean panorama feature; it
is fitted on most viewpoints of the training houses, then scored on the held-out viewpoints of the
same houses and on the viewpoints of the unseen (val_unseen and test) houses. A large drop from
held-out seen to unseen is the appearance gap. `standardise_per_house` asks what kind of gap it is:
the same probe on features standardised per house (each channel by its mean and std over all of the
house's views, which an agent could only know by exploring the house first). Where that closes the
gap, the houses differ by a per-channel shift and scale, which real scans do not. Pure numpy; no ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import House


@dataclass(frozen=True)
class ProbeConfig:
    ridge: float = 100.0  # L2 weight on standardised features; chosen so the seen fit is not interpolation
    fit_share: float = 0.7  # share of each training house's viewpoints the probe is fitted on


def room_type_probe(houses: list[House], features: list[np.ndarray], roles: list[str], rng: np.random.Generator,
                    cfg: ProbeConfig = ProbeConfig()) -> dict:
    """`features[i]`: house i's [viewpoints, 36, D] features, in viewpoint order; `roles[i]`: its split role."""
    regions = sorted({r.region for h in houses for r in h.rooms})
    index = {r: i for i, r in enumerate(regions)}
    sets: dict[str, tuple[list[np.ndarray], list[int]]] = {k: ([], []) for k in ("fit", "seen_heldout", "unseen")}
    for house, feats, role in zip(houses, features, roles):
        for v in house.viewpoints:
            if v.door >= 0:  # a doorway belongs to two rooms
                continue
            key = ("fit" if rng.random() < cfg.fit_share else "seen_heldout") if role == "train" else "unseen"
            sets[key][0].append(feats[v.idx].mean(0))
            sets[key][1].append(index[house.rooms[v.room].region])
    x_fit = np.array(sets["fit"][0], dtype=np.float64)
    mu, sd = x_fit.mean(0), x_fit.std(0) + 1e-6

    def design(x: list[np.ndarray]) -> np.ndarray:
        return np.c_[(np.array(x, dtype=np.float64) - mu) / sd, np.ones(len(x))]

    a = design(sets["fit"][0])
    targets = np.eye(len(regions))[sets["fit"][1]]
    w = np.linalg.solve(a.T @ a + cfg.ridge * np.eye(a.shape[1]), a.T @ targets)
    majority = int(np.bincount(sets["fit"][1]).argmax())
    out: dict = {"ridge": cfg.ridge, "room_types": len(regions)}
    for key, (x, y) in sets.items():
        out[f"{key}_viewpoints"] = len(y)
        out[f"{key}_pct"] = 100.0 * float(((design(x) @ w).argmax(1) == np.array(y)).mean()) if y else float("nan")
    out["unseen_majority_pct"] = 100.0 * float(np.mean(np.array(sets["unseen"][1]) == majority))
    return out


def standardise_per_house(features: np.ndarray) -> np.ndarray:
    """[viewpoints, 36, D] features of one house, each channel shifted and scaled to mean 0 and std 1
    over all of the house's views."""
    flat = features.reshape(-1, features.shape[-1]).astype(np.float64)
    return ((features - flat.mean(0)) / (flat.std(0) + 1e-6)).astype(np.float32)


def format_probe(p: dict) -> str:
    return (f"room-type probe on mean panorama features ({p['room_types']} types): held-out viewpoints of seen houses "
            f"{p['seen_heldout_pct']:.1f} %, unseen houses {p['unseen_pct']:.1f} % "
            f"(majority class {p['unseen_majority_pct']:.1f} %)")
