"""Procedural house layouts: floors, rooms, doors, stairs, objects, viewpoints and the navigation graph.

A house is one or two floors of rectangular rooms (binary space partition of a footprint), joined by
doors along shared walls (a random spanning tree plus a few loops); two-floor houses have a staircase
of viewpoints. Viewpoints sit on a jittered ~2 m grid inside each room and in every doorway, so
edges are about 2 m long and the mean degree is 3-5, like R2R. A few viewpoints are written with
`included: false`. Everything is drawn from one `numpy.random.Generator`, so a seed fixes a house.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .lexicon import (
    CATEGORIES,
    COLOURS,
    DEFAULT_FLOORS,
    OUTDOOR_REGIONS,
    REGION_FLOOR,
    REGION_WEIGHTS,
    SIZES,
    STYLES,
    categories_for,
)

FLOOR_HEIGHT = 3.0  # metres between floors
CAMERA_HEIGHT = 1.5
LEVEL_HEIGHT = (0.3, 1.0, 2.2)  # object centre height above the floor for LOW, MID, HIGH
DOOR_WIDTH = 1.0


@dataclass(frozen=True)
class LayoutConfig:
    """Sizes of one house; defaults give 40-120 viewpoints like R2R scans."""

    two_floor_prob: float = 0.35
    footprint_area: tuple[float, float] = (175.0, 275.0)  # m^2, one-floor house
    two_floor_area: tuple[float, float] = (110.0, 160.0)  # m^2 per floor
    room_area: tuple[float, float] = (11.0, 26.0)
    min_room_side: float = 3.0
    grid_spacing: float = 2.2
    jitter: float = 0.3
    link_radius: float = 3.3
    extra_door_prob: float = 0.25
    objects_per_10m2: float = 1.6
    excluded_per_house: tuple[int, int] = (1, 3)


@dataclass
class Room:
    idx: int
    floor: int
    x0: float
    y0: float
    x1: float
    y1: float
    region: str = "hallway"
    floor_type: str = "hardwood"

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    @property
    def z(self) -> float:
        return self.floor * FLOOR_HEIGHT

    def contains(self, x: float, y: float, eps: float = 1e-6) -> bool:
        return self.x0 - eps <= x <= self.x1 + eps and self.y0 - eps <= y <= self.y1 + eps


@dataclass
class Door:
    idx: int
    rooms: tuple[int, int]
    x: float
    y: float
    vertical: bool  # True: the wall is x = const (door spans y); False: y = const
    floor: int


@dataclass
class Obj:
    category: int
    colour: str
    material: str
    size: str
    style: str
    position: np.ndarray  # xyz
    room: int


@dataclass
class Viewpoint:
    idx: int
    position: np.ndarray  # xyz of the camera
    room: int  # the room it stands in (for a doorway: the first of the door's rooms)
    door: int = -1  # door index when it stands in a doorway
    stair: bool = False
    included: bool = True


@dataclass
class House:
    scan: str
    floors: int
    rooms: list[Room]
    doors: list[Door]
    objects: list[Obj] = field(default_factory=list)
    viewpoints: list[Viewpoint] = field(default_factory=list)
    edges: set[tuple[int, int]] = field(default_factory=set)
    stairs_room: int = -1

    def vp_rooms(self, v: Viewpoint) -> tuple[int, ...]:
        return self.doors[v.door].rooms if v.door >= 0 else (v.room,)

    def neighbors(self) -> list[list[int]]:
        nb: list[list[int]] = [[] for _ in self.viewpoints]
        for a, b in self.edges:
            nb[a].append(b)
            nb[b].append(a)
        return [sorted(x) for x in nb]


# ------------------------------------------------------------------ rooms
def _bsp(rect: tuple[float, float, float, float], rng: np.random.Generator, cfg: LayoutConfig,
         target: float) -> list[tuple[float, float, float, float]]:
    x0, y0, x1, y1 = rect
    w, h = x1 - x0, y1 - y0
    can_x, can_y = w >= 2 * cfg.min_room_side, h >= 2 * cfg.min_room_side
    if w * h <= target * rng.uniform(0.8, 1.5) or not (can_x or can_y):
        return [rect]
    split_x = can_x and (not can_y or (w > h) == (rng.random() < 0.85))
    if split_x:
        cut = x0 + rng.uniform(cfg.min_room_side, w - cfg.min_room_side)
        return _bsp((x0, y0, cut, y1), rng, cfg, target) + _bsp((cut, y0, x1, y1), rng, cfg, target)
    cut = y0 + rng.uniform(cfg.min_room_side, h - cfg.min_room_side)
    return _bsp((x0, y0, x1, cut), rng, cfg, target) + _bsp((x0, cut, x1, y1), rng, cfg, target)


def _shared_wall(a: Room, b: Room) -> tuple[bool, float, float, float] | None:
    """(vertical, wall coordinate, lo, hi) of the wall two rooms share, if at least 1.4 m long."""
    for vertical, (a_hi, b_lo, lo, hi) in (
            (True, (a.x1, b.x0, max(a.y0, b.y0), min(a.y1, b.y1))),
            (True, (b.x1, a.x0, max(a.y0, b.y0), min(a.y1, b.y1))),
            (False, (a.y1, b.y0, max(a.x0, b.x0), min(a.x1, b.x1))),
            (False, (b.y1, a.y0, max(a.x0, b.x0), min(a.x1, b.x1)))):
        if abs(a_hi - b_lo) < 1e-6 and hi - lo >= 1.4:
            return vertical, a_hi, lo, hi
    return None


def _make_doors(rooms: list[Room], rng: np.random.Generator, cfg: LayoutConfig) -> list[Door]:
    walls = {}
    for i, a in enumerate(rooms):
        for j in range(i + 1, len(rooms)):
            b = rooms[j]
            if a.floor == b.floor and (w := _shared_wall(a, b)) is not None:
                walls[(i, j)] = w
    parent = list(range(len(rooms)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    doors: list[Door] = []
    for k in rng.permutation(len(walls)):
        (i, j), (vertical, c, lo, hi) = list(walls.items())[k]
        ri, rj = find(i), find(j)
        if ri == rj and rng.random() > cfg.extra_door_prob:
            continue
        parent[ri] = rj
        t = rng.uniform(lo + 0.6, hi - 0.6)
        x, y = (c, t) if vertical else (t, c)
        doors.append(Door(len(doors), (i, j), x, y, vertical, rooms[i].floor))
    return doors


def _assign_regions(rooms: list[Room], rng: np.random.Generator) -> None:
    names = [r for r, w in REGION_WEIGHTS.items() if w > 0]
    p = np.array([REGION_WEIGHTS[r] for r in names], float)
    p /= p.sum()
    for floor in sorted({r.floor for r in rooms}):
        on_floor = [r for r in rooms if r.floor == floor]
        largest = max(on_floor, key=lambda r: r.area)
        for r in on_floor:
            if r is largest:
                r.region = "living room" if floor == 0 else "hallway"
            else:
                r.region = str(rng.choice(names, p=p))
            if floor > 0 and r.region in ("garage", "porch", "outdoor", "entryway"):
                r.region = "bedroom"
            if floor == 0 and r.region == "balcony":
                r.region = "porch"
    for r in rooms:
        r.floor_type = str(rng.choice(REGION_FLOOR.get(r.region, DEFAULT_FLOORS)))


# -------------------------------------------------------------- viewpoints
def _grid_points(r: Room, rng: np.random.Generator, cfg: LayoutConfig) -> list[tuple[float, float]]:
    w, h = r.x1 - r.x0, r.y1 - r.y0
    nx, ny = max(1, round(w / cfg.grid_spacing)), max(1, round(h / cfg.grid_spacing))
    pts = []
    for i in range(nx):
        for j in range(ny):
            x = r.x0 + w * (i + 0.5) / nx + rng.uniform(-cfg.jitter, cfg.jitter)
            y = r.y0 + h * (j + 0.5) / ny + rng.uniform(-cfg.jitter, cfg.jitter)
            pts.append((min(max(x, r.x0 + 0.4), r.x1 - 0.4), min(max(y, r.y0 + 0.4), r.y1 - 0.4)))
    return pts


def _connect_within(house: House, members: list[int], cfg: LayoutConfig) -> None:
    """Link viewpoints of one room closer than link_radius, then join components by shortest links."""
    pos = {i: house.viewpoints[i].position for i in members}
    for a_i, a in enumerate(members):
        for b in members[a_i + 1:]:
            if np.linalg.norm(pos[a] - pos[b]) <= cfg.link_radius:
                house.edges.add((min(a, b), max(a, b)))
    comp = {i: i for i in members}

    def find(x: int) -> int:
        while comp[x] != x:
            x = comp[x]
        return x

    for a, b in house.edges:
        if a in comp and b in comp:
            comp[find(a)] = find(b)
    pairs = sorted((float(np.linalg.norm(pos[a] - pos[b])), a, b) for i, a in enumerate(members)
                   for b in members[i + 1:])
    for _, a, b in pairs:
        if find(a) != find(b):
            comp[find(a)] = find(b)
            house.edges.add((min(a, b), max(a, b)))


def _nearest(house: House, src: int, members: list[int], k: int) -> list[int]:
    p = house.viewpoints[src].position
    return sorted(members, key=lambda m: float(np.linalg.norm(house.viewpoints[m].position - p)))[:k]


def build_house(scan: str, rng: np.random.Generator, cfg: LayoutConfig = LayoutConfig()) -> House:
    floors = 2 if rng.random() < cfg.two_floor_prob else 1
    area = rng.uniform(*(cfg.two_floor_area if floors == 2 else cfg.footprint_area))
    aspect = rng.uniform(1.1, 1.7)
    width, depth = math.sqrt(area * aspect), math.sqrt(area / aspect)
    target = rng.uniform(*cfg.room_area)
    rooms: list[Room] = []
    for f in range(floors):
        for rect in _bsp((0.0, 0.0, width, depth), rng, cfg, target):
            rooms.append(Room(len(rooms), f, *rect))
    doors = _make_doors(rooms, rng, cfg)
    _assign_regions(rooms, rng)
    house = House(scan, floors, rooms, doors)

    def add_vp(x: float, y: float, z: float, room: int, **kw: object) -> int:
        house.viewpoints.append(Viewpoint(len(house.viewpoints), np.array([x, y, z + CAMERA_HEIGHT]), room, **kw))
        return len(house.viewpoints) - 1

    # Staircase: a floor-0 room wide enough becomes "stairs"; four viewpoints climb to floor 1.
    stair_chain: list[int] = []
    if floors == 2:
        options = [r for r in rooms if r.floor == 0 and r.x1 - r.x0 >= 3.2 and r.region != "living room"]
        if not options:
            options = [r for r in rooms if r.floor == 0 and r.x1 - r.x0 >= 3.2]
        stairs = options[int(rng.integers(len(options)))]
        stairs.region, stairs.floor_type = "stairs", "hardwood"
        house.stairs_room = stairs.idx
        cx, cy = (stairs.x0 + stairs.x1) / 2, (stairs.y0 + stairs.y1) / 2
        top_room = next(r for r in rooms if r.floor == 1 and r.contains(cx + 1.2, cy))
        for k, dx in enumerate((-1.2, -0.4, 0.4)):
            stair_chain.append(add_vp(cx + dx, cy, k * FLOOR_HEIGHT / 3, stairs.idx, stair=k > 0))
        stair_chain.append(add_vp(cx + 1.2, cy, FLOOR_HEIGHT, top_room.idx, stair=True))
        for a, b in zip(stair_chain, stair_chain[1:]):
            house.edges.add((a, b))

    members: dict[int, list[int]] = {r.idx: [] for r in rooms}
    for r in rooms:
        if r.idx == house.stairs_room:
            members[r.idx].append(stair_chain[0])
            continue
        for x, y in _grid_points(r, rng, cfg):
            members[r.idx].append(add_vp(x, y, r.z, r.idx))
        _connect_within(house, members[r.idx], cfg)
    if stair_chain:
        top = stair_chain[-1]
        for m in _nearest(house, top, members[house.viewpoints[top].room], 2):
            house.edges.add((min(top, m), max(top, m)))
    for d in doors:
        v = add_vp(d.x, d.y, rooms[d.rooms[0]].z, d.rooms[0], door=d.idx)
        for r in d.rooms:
            for m in _nearest(house, v, members[r], 2 if len(members[r]) > 2 else 1):
                if np.linalg.norm(house.viewpoints[m].position - house.viewpoints[v].position) <= 4.0 or \
                        m == _nearest(house, v, members[r], 1)[0]:
                    house.edges.add((min(v, m), max(v, m)))
    # A few viewpoints the capture marked excluded (dropped from the graph by every reader).
    n_ex = int(rng.integers(cfg.excluded_per_house[0], cfg.excluded_per_house[1] + 1))
    for anchor in rng.choice(len(house.viewpoints), size=n_ex, replace=False):
        a = house.viewpoints[int(anchor)]
        if a.stair or a.door >= 0:
            continue
        r = rooms[a.room]
        x = min(max(a.position[0] + rng.uniform(-0.8, 0.8), r.x0 + 0.2), r.x1 - 0.2)
        y = min(max(a.position[1] + rng.uniform(-0.8, 0.8), r.y0 + 0.2), r.y1 - 0.2)
        v = add_vp(x, y, r.z, r.idx, included=False)
        house.edges.add((int(anchor), v))
    _place_objects(house, rng, cfg)
    return house


def _place_objects(house: House, rng: np.random.Generator, cfg: LayoutConfig) -> None:
    for r in house.rooms:
        if r.region == "stairs":
            cats = [c for c in CATEGORIES if c.name in ("railing", "painting", "potted plant", "window")]
        else:
            cats = categories_for(r.region)
        weights = np.array([1.0 if "*" in c.rooms else 3.0 for c in cats])
        n = int(np.clip(round(r.area / 10 * cfg.objects_per_10m2) + rng.integers(0, 2), 2, min(7, len(cats))))
        chosen = rng.choice(len(cats), size=n, replace=False, p=weights / weights.sum())
        for k in chosen:
            cat = cats[int(k)]
            if cat.name == "window" and r.region in OUTDOOR_REGIONS:
                continue
            x, y = rng.uniform(r.x0 + 0.3, r.x1 - 0.3), rng.uniform(r.y0 + 0.3, r.y1 - 0.3)
            house.objects.append(Obj(
                category=CATEGORIES.index(cat), colour=str(rng.choice(COLOURS)),
                material=str(rng.choice(cat.materials)), size=str(rng.choice(SIZES)), style=str(rng.choice(STYLES)),
                position=np.array([x, y, r.z + LEVEL_HEIGHT[cat.level]]), room=r.idx))
