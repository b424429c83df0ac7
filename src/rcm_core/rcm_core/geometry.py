"""Panorama geometry of the Matterport3DSimulator conventions (docs/conventions.md).

Heading is clockwise from +y, elevation up from the horizon; view ix 0-11 at -30 deg, 12-23 at 0,
24-35 at +30, heading (ix % 12) * 30 deg. Orientation feature = [sin h, cos h, sin e, cos e] x 32.
"""

from __future__ import annotations

import math

import numpy as np

from .conventions import NUM_VIEWS, ORIENT_DIM, VIEW_STEP_DEG, VIEWS_PER_ROW

VIEW_HEADINGS = np.array([(ix % VIEWS_PER_ROW) * math.radians(VIEW_STEP_DEG) for ix in range(NUM_VIEWS)])
VIEW_ELEVATIONS = np.array([math.radians(VIEW_STEP_DEG) * (ix // VIEWS_PER_ROW - 1) for ix in range(NUM_VIEWS)])


def direction(src: np.ndarray, dst: np.ndarray) -> tuple[float, float]:
    """(heading, elevation) in radians of the direction from `src` to `dst` (xyz positions)."""
    dx, dy, dz = (np.asarray(dst, float) - np.asarray(src, float)).tolist()
    return math.atan2(dx, dy) % (2 * math.pi), math.atan2(dz, math.hypot(dx, dy))


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def closest_view(heading: float, elevation: float) -> int:
    """Index of the view whose centre is angularly closest (great-circle) to the direction."""
    h, e = VIEW_HEADINGS, VIEW_ELEVATIONS
    cos_angle = np.sin(e) * math.sin(elevation) + np.cos(e) * math.cos(elevation) * np.cos(h - heading)
    return int(np.argmax(cos_angle))


def orientation_feature(rel_heading: np.ndarray, rel_elevation: np.ndarray) -> np.ndarray:
    """[..., 128] float32: [sin h, cos h, sin e, cos e] tiled 32 times."""
    h = np.asarray(rel_heading, np.float32)
    e = np.asarray(rel_elevation, np.float32)
    base = np.stack([np.sin(h), np.cos(h), np.sin(e), np.cos(e)], axis=-1)
    return np.tile(base, (1,) * h.ndim + (ORIENT_DIM // 4,)).astype(np.float32, copy=False)


def view_orientation(heading: float | np.ndarray, elevation: float | np.ndarray = 0.0) -> np.ndarray:
    """[..., 36, 128] orientation features of the 36 views relative to the agents' headings/elevations
    (scalars: [36, 128]; [B] arrays: [B, 36, 128])."""
    heading, elevation = np.broadcast_arrays(np.asarray(heading, float), np.asarray(elevation, float))
    return orientation_feature(VIEW_HEADINGS - heading[..., None], VIEW_ELEVATIONS - elevation[..., None])
