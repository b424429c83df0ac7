"""Panoramic features of the procedural world: what each of the 36 views sees, encoded to D dims.

For every viewpoint and view, a semantic vector records what is visible in that direction: the
room(s) the view looks into (rays cast through doorways, stopped by walls), an open doorway, how near
the wall is, floor / ceiling / sky in the tilted rows, stairs, and the objects inside the view cone
(category, colour, material, size, style), weighted by distance. A fixed random non-linear encoder
(the same for every house, like a frozen CNN) maps it to D dims; per-house appearance (a channel
gain, a bias and a shift of the encoder's hidden layer: lighting, textures, decoration) and per-view
noise make unseen houses look different from seen ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rcm_core.conventions import NUM_VIEWS
from rcm_core.geometry import VIEW_ELEVATIONS, VIEW_HEADINGS, wrap_angle

from .layout import House
from .lexicon import CATEGORIES, COLOURS, FLOOR_TYPES, MATERIALS, OUTDOOR_REGIONS, REGION_TYPES, SIZES, STYLES

_BLOCKS = (("region", len(REGION_TYPES)), ("floor", len(FLOOR_TYPES)), ("scene", 5),
           ("category", len(CATEGORIES)), ("colour", len(COLOURS)), ("material", len(MATERIALS)),
           ("size", len(SIZES)), ("style", len(STYLES)))
OFFSET: dict[str, int] = {}
_o = 0
for _name, _n in _BLOCKS:
    OFFSET[_name] = _o
    _o += _n
SEMANTIC_DIM = _o
DOOR, WALL, CEILING, SKY, STAIRS = range(OFFSET["scene"], OFFSET["scene"] + 5)
HALF_FOV = math.radians(30)  # half of the 60 deg view


@dataclass(frozen=True)
class RenderConfig:
    feature_dim: int = 512
    hidden_dim: int = 384
    encoder_seed: int = 20190616  # fixed: every house and split is seen through the same encoder
    house_gain: float = 0.35  # per-house channel gain spread
    house_bias: float = 0.08
    house_shift: float = 0.45  # per-house shift of the hidden layer (the domain gap of unseen houses)
    view_noise: float = 0.06
    object_range: float = 3.5  # metres: e-folding distance of an object's weight
    max_rays_depth: int = 2  # rooms a ray may pass through doorways


class FeatureEncoder:
    """Fixed random two-layer encoder semantic [S] -> feature [D] (ReLU output, like pooled CNN features)."""

    def __init__(self, cfg: RenderConfig) -> None:
        rng = np.random.default_rng(cfg.encoder_seed)
        self.cfg = cfg
        self.w1 = rng.normal(0, 1.5 / math.sqrt(SEMANTIC_DIM), (SEMANTIC_DIM, cfg.hidden_dim)).astype(np.float32)
        self.b1 = rng.normal(0, 0.1, cfg.hidden_dim).astype(np.float32)
        self.w2 = rng.normal(0, 1.0 / math.sqrt(cfg.hidden_dim), (cfg.hidden_dim, cfg.feature_dim)).astype(np.float32)
        self.b2 = rng.normal(0, 0.05, cfg.feature_dim).astype(np.float32)

    def __call__(self, sem: np.ndarray, rng: np.random.Generator, house: dict[str, np.ndarray]) -> np.ndarray:
        x = sem * house["gain"] + house["bias"]
        x = x + rng.normal(0, self.cfg.view_noise, x.shape).astype(np.float32)
        hidden = np.tanh(x @ self.w1 + self.b1 + house["shift"])
        out = np.maximum(hidden @ self.w2 + self.b2, 0.0)
        return out.astype(np.float32)

    def house_style(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        c = self.cfg
        return {"gain": (1 + rng.normal(0, c.house_gain, SEMANTIC_DIM)).astype(np.float32),
                "bias": np.abs(rng.normal(0, c.house_bias, SEMANTIC_DIM)).astype(np.float32),
                "shift": rng.normal(0, c.house_shift, c.hidden_dim).astype(np.float32)}


def _ray(house: House, room: int, x: float, y: float, heading: float, depth: int) -> list[tuple[int, float, float]]:
    """Rooms a horizontal ray crosses: (room, entry distance, exit distance); doors let it through."""
    dx, dy = math.sin(heading), math.cos(heading)
    out: list[tuple[int, float, float]] = []
    travelled = 0.0
    for _ in range(depth):
        r = house.rooms[room]
        tx = ((r.x1 - x) / dx if dx > 1e-9 else (r.x0 - x) / dx if dx < -1e-9 else math.inf)
        ty = ((r.y1 - y) / dy if dy > 1e-9 else (r.y0 - y) / dy if dy < -1e-9 else math.inf)
        t = max(min(tx, ty), 0.0)
        out.append((room, travelled, travelled + t))
        ex, ey = x + t * dx, y + t * dy
        nxt = None
        for d in house.doors:
            if room not in d.rooms:
                continue
            on_wall = (d.vertical and tx <= ty and abs(ex - d.x) < 1e-6 and abs(ey - d.y) < 0.5) or \
                      (not d.vertical and ty < tx and abs(ey - d.y) < 1e-6 and abs(ex - d.x) < 0.5)
            if on_wall:
                nxt = d.rooms[1] if d.rooms[0] == room else d.rooms[0]
                break
        if nxt is None:
            break
        travelled += t
        x, y, room = ex + 1e-4 * dx, ey + 1e-4 * dy, nxt
    return out


def _segment_visible(house: House, a: np.ndarray, b: np.ndarray, vp_rooms: tuple[int, ...], obj_room: int) -> bool:
    """Line of sight from a viewpoint to an object: same room, or through a door of a neighbouring room."""
    if obj_room in vp_rooms:
        return True
    for d in house.doors:
        if obj_room not in d.rooms or not set(d.rooms) & set(vp_rooms):
            continue
        if d.vertical:
            if (a[0] - d.x) * (b[0] - d.x) >= 0:
                continue
            t = (d.x - a[0]) / (b[0] - a[0])
            if abs(a[1] + t * (b[1] - a[1]) - d.y) < 0.5:
                return True
        else:
            if (a[1] - d.y) * (b[1] - d.y) >= 0:
                continue
            t = (d.y - a[1]) / (b[1] - a[1])
            if abs(a[0] + t * (b[0] - a[0]) - d.x) < 0.5:
                return True
    return False


def _object_table(house: House) -> np.ndarray:
    """[M, S] semantic signature of each object."""
    table = np.zeros((len(house.objects), SEMANTIC_DIM), np.float32)
    for i, o in enumerate(house.objects):
        table[i, OFFSET["category"] + o.category] = 1.0
        table[i, OFFSET["colour"] + COLOURS.index(o.colour)] = 0.6
        table[i, OFFSET["material"] + MATERIALS.index(o.material)] = 0.6
        table[i, OFFSET["size"] + SIZES.index(o.size)] = 0.4
        table[i, OFFSET["style"] + STYLES.index(o.style)] = 0.4
    return table


def semantic_panorama(house: House, vp: int, obj_table: np.ndarray | None = None,
                      cfg: RenderConfig = RenderConfig()) -> np.ndarray:
    """[36, S] semantic vectors of the 36 views of one viewpoint."""
    v = house.viewpoints[vp]
    rooms = house.vp_rooms(v)
    sem = np.zeros((NUM_VIEWS, SEMANTIC_DIM), np.float32)
    x, y, z = v.position
    stand = house.rooms[v.room]
    outdoor = stand.region in OUTDOOR_REGIONS
    region_rows = np.zeros((12, SEMANTIC_DIM), np.float32)
    for k in range(12):
        for offset in (-0.26, 0.0, 0.26):  # three rays across the 60 deg view
            heading = VIEW_HEADINGS[k] + offset
            start = rooms[0]
            if len(rooms) > 1:  # standing in a doorway: look into the room on that side
                probe = (x + 0.3 * math.sin(heading), y + 0.3 * math.cos(heading))
                start = next((r for r in rooms if house.rooms[r].contains(*probe)), rooms[0])
            segs = _ray(house, start, x, y, heading, cfg.max_rays_depth)
            for room, t0, t1 in segs:
                weight = (t1 - t0) / max(t1, 1.0) * math.exp(-t0 / 6.0)
                region_rows[k, OFFSET["region"] + REGION_TYPES.index(house.rooms[room].region)] += weight / 3
            if len(segs) > 1:
                region_rows[k, DOOR] += math.exp(-segs[0][2] / 3.0) / 3
            region_rows[k, WALL] += math.exp(-segs[-1][2] / 3.0) / 3
    for row in range(3):
        scale = (0.5, 1.0, 0.5)[row]
        sem[row * 12:(row + 1) * 12] += scale * region_rows
    sem[:12, OFFSET["floor"] + FLOOR_TYPES.index(stand.floor_type)] += 1.0
    sem[24:, SKY if outdoor else CEILING] += 1.0
    if v.stair or stand.region == "stairs":
        sem[:12, STAIRS] += 1.0
        sem[24:, STAIRS] += 0.5
    if house.objects:
        if obj_table is None:
            obj_table = _object_table(house)
        pos = np.array([o.position for o in house.objects])
        delta = pos - v.position
        dist = np.linalg.norm(delta, axis=1) + 1e-6
        heading = np.arctan2(delta[:, 0], delta[:, 1])
        elev = np.arctan2(delta[:, 2], np.hypot(delta[:, 0], delta[:, 1]))
        visible = np.array([abs(delta[i, 2]) < 2.5 and _segment_visible(house, v.position, pos[i], rooms, o.room)
                            for i, o in enumerate(house.objects)], np.float32)
        dh = np.abs(wrap_angle(VIEW_HEADINGS[:, None] - heading[None, :]))  # [36, M]
        de = np.abs(VIEW_ELEVATIONS[:, None] - elev[None, :])
        cone = np.clip(1 - dh / (1.6 * HALF_FOV), 0, 1) * np.clip(1 - de / (1.6 * HALF_FOV), 0, 1)
        weight = cone * (np.exp(-dist / cfg.object_range) * visible)[None, :]
        sem += (weight @ obj_table).astype(np.float32)
    return sem


def render_house(house: House, encoder: FeatureEncoder, rng: np.random.Generator,
                 style: np.ndarray | None = None) -> np.ndarray:
    """[num_viewpoints, 36, D] features of every viewpoint (excluded ones too, like real TSVs).

    `style` replaces the house's own appearance (for controls); the house's draw is made either way,
    so the view noise stays the same."""
    own = encoder.house_style(rng)
    style = own if style is None else style
    table = _object_table(house)
    sem = np.stack([semantic_panorama(house, v.idx, table, encoder.cfg) for v in house.viewpoints])
    return encoder(sem.reshape(-1, SEMANTIC_DIM), rng, style).reshape(len(house.viewpoints), NUM_VIEWS, -1)
