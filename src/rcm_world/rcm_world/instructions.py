"""Instructions for a path through a procedural house, written the way R2R annotators write them.

The path is first turned into events: the initial turn (from the start heading to the first move),
rooms left and entered, doorways and stairs, landmarks passed, turns at intermediate viewpoints and
the stop location with its nearest landmark. Each of the three instructions of a path realises the
events with its own random choices (synonyms, attributes, which optional events to mention, in what
phrasing and in what order within a sentence: "turn left at the sofa" or "at the sofa, turn left",
"stop by the bed in the bedroom" or "in the bedroom, stop by the bed", a room entered and the turn
after it as one clause, "once you are in the kitchen, turn left"), then is lengthened or trimmed to
the R2R range of about 20-35 words. Like an annotator, one instruction keeps one name per room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rcm_core.geometry import direction, wrap_angle

from . import lexicon as lx
from .layout import House, Obj

MIN_WORDS, MAX_WORDS = 18, 36
LANDMARK_RADIUS = 2.6  # metres from a path viewpoint for an object to count as passed
FRONTED = 0.35  # how often a clause puts its landmark or room first ("at the sofa, turn left")
MERGED = 0.35  # how often a room entered and the turn after it become one clause
CLIMB = 0.5  # metres of height between two viewpoints that make a step up or down the stairs


@dataclass
class Event:
    kind: str  # start_turn, turn, exit, enter, door, stairs, pass, stop
    detail: str = ""  # left / right / around / straight, up / down
    room: int = -1
    obj: Obj | None = None
    optional: bool = False
    side: str = ""  # which side of the walker a landmark is on: left / right


def turn_word(delta: float) -> str:
    deg = math.degrees(float(wrap_angle(delta)))
    if abs(deg) < 40:
        return "straight"
    if abs(deg) > 140:
        return "around"
    return "right" if deg > 0 else "left"  # heading grows clockwise


def path_events(house: House, path: list[int], start_heading: float) -> list[Event]:
    vps = house.viewpoints
    headings = [direction(vps[a].position, vps[b].position)[0] for a, b in zip(path, path[1:])]
    used: set[int] = set()

    def side(o: Obj | None, node: int, heading: float) -> str:
        if o is None:
            return ""
        h, _ = direction(vps[node].position, o.position)
        return "right" if float(wrap_angle(h - heading)) > 0 else "left"

    def landmark(node: int, radius: float = LANDMARK_RADIUS) -> Obj | None:
        p = vps[node].position
        best, best_d = None, radius
        for i, o in enumerate(house.objects):
            if o.room in house.vp_rooms(vps[node]) and i not in used:
                d = float(np.linalg.norm(o.position[:2] - p[:2]))
                if d < best_d and abs(o.position[2] - p[2]) < 2.5:
                    best, best_d = o, d
        if best is not None:
            used.add(house.objects.index(best))
        return best

    events = [Event("start_turn", turn_word(headings[0] - start_heading), room=vps[path[0]].room)]
    room = vps[path[0]].room
    for i in range(1, len(path)):
        v = vps[path[i]]
        prev = vps[path[i - 1]]
        if v.position[2] - prev.position[2] > CLIMB and not any(e.kind == "stairs" for e in events):
            events.append(Event("stairs", "up"))
        elif prev.position[2] - v.position[2] > CLIMB and not any(e.kind == "stairs" for e in events):
            events.append(Event("stairs", "down"))
        if v.door >= 0:
            events.append(Event("door", optional=True))
            continue
        if v.room != room and not v.stair:
            events.append(Event("exit", room=room, optional=True))
            events.append(Event("enter", room=v.room))
            room = v.room
        if i < len(path) - 1:
            tw = turn_word(headings[i] - headings[i - 1])
            if tw in ("left", "right"):
                events.append(Event("turn", tw, obj=landmark(path[i])))
            elif (obj := landmark(path[i])) is not None:
                events.append(Event("pass", obj=obj, optional=True, side=side(obj, path[i], headings[i - 1])))
    stop_obj = landmark(path[-1], 3.2)
    final = vps[path[-1]]
    events.append(Event("stop", "door" if final.door >= 0 else "", room=final.room, obj=stop_obj))
    return events


class Writer:
    """Realises events as one instruction with its own random choices."""

    def __init__(self, house: House, rng: np.random.Generator) -> None:
        self.house, self.rng = house, rng
        self.detail = float(rng.uniform(0.2, 0.9))  # how many attributes this annotator gives
        self.names: dict[int, str] = {}  # the name this instruction gives each room, once chosen

    def pick(self, options: tuple[str, ...] | list[str]) -> str:
        return str(options[int(self.rng.integers(len(options)))])

    def room(self, idx: int) -> str:
        r = self.house.rooms[idx]
        if idx in self.names:  # a room mentioned again keeps its name, without the adjectives
            return "the " + self.names[idx]
        name = self.names[idx] = self.pick(lx.REGIONS[r.region])
        if self.rng.random() < 0.3 * self.detail:
            size = "small" if r.area < 12 else "large" if r.area > 22 else ""
            adjectives = lx.ROOM_SIZE_ADJ.get(size, ()) + lx.FLOOR_ADJ[r.floor_type]
            name = f"{self.pick(adjectives)} {name}"
        return "the " + name

    def fronted(self) -> bool:
        return bool(self.rng.random() < FRONTED)

    def obj(self, o: Obj, detail: float | None = None) -> str:
        detail = self.detail if detail is None else detail
        words = []
        attrs = [o.size, o.style, o.colour, o.material]  # English adjective order
        keep = [a for a in attrs if self.rng.random() < detail * 0.55]
        words += keep[:2]
        words.append(self.pick(lx.CATEGORIES[o.category].synonyms))
        art = self.pick(("the", "the", "the", "that"))
        return f"{art} {' '.join(words)}"

    def clause(self, e: Event) -> str:
        p = self.pick
        if e.kind == "opening":
            return f"{p(lx.OPENING)} {self.room(e.room)}"
        if e.kind == "start_turn":
            if e.detail == "straight":
                walk = p(("walk straight", "go forward", "head straight ahead", "move forward", "go straight"))
                if self.rng.random() < 0.4 and e.obj is None:
                    n = lx.COUNT[min(int(self.rng.integers(2, 6)), len(lx.COUNT) - 1)]
                    walk += " " + p(lx.DISTANCE).format(n=n)
                return walk
            if e.detail == "around":
                return p(lx.AROUND)
            return p((f"turn {e.detail}", f"turn to your {e.detail}", f"face {e.detail}",
                      f"make a {e.detail}", f"take a {e.detail}", f"go {e.detail}"))
        if e.kind == "turn":
            base = p((f"turn {e.detail}", f"take a {e.detail}", f"make a {e.detail} turn",
                      f"bear {e.detail}", f"go {e.detail}", f"hang a {e.detail}"))
            if e.obj is not None:
                if self.fronted():
                    return f"{p(('at', 'when you reach', 'once you reach', 'after', 'when you get to'))} " \
                           f"{self.obj(e.obj)}, {base}"
                return f"{base} {p(('at', 'by', 'near', 'when you reach', 'after'))} {self.obj(e.obj)}"
            return base
        if e.kind == "exit":
            return f"{p(lx.EXIT)} {self.room(e.room)}"
        if e.kind == "enter":
            return p((f"{p(lx.ENTER)} {self.room(e.room)}", f"{p(lx.WALK)} into {self.room(e.room)}",
                      f"go through the {p(lx.DOOR)} into {self.room(e.room)}"))
        if e.kind == "door":
            return f"{p(lx.WALK)} through the {p(lx.DOOR)}"
        if e.kind == "stairs":
            verbs = lx.UP if e.detail == "up" else lx.DOWN
            return f"{p(verbs)} the {p(lx.STAIRS_WORDS)}"
        if e.kind == "pass":
            side = f" {p(lx.SIDE[e.side])}" if e.side and self.rng.random() < 0.5 else ""
            if side and self.fronted():
                return f"with {self.obj(e.obj)}{side}, {p(lx.KEEP_GOING)}"
            if self.rng.random() < 0.3:
                return f"{p(lx.KEEP_GOING)} and {p(lx.SEE)} {self.obj(e.obj)}{side}"
            return f"{p(lx.PASS)} {self.obj(e.obj)}{side}"
        if e.kind == "stop":
            stop = p(lx.STOP_VERBS)
            if e.detail == "door":
                if stop == lx.STOP_SENTENCE:  # it cannot take "in the doorway of ..." after it
                    return f"the {p(lx.DOOR)} of {self.room(e.room)} is your destination"
                return f"{stop} in the {p(lx.DOOR)} of {self.room(e.room)}"
            if e.obj is not None:
                where = p(lx.STOP_NEAR)
                thing = self.obj(e.obj, max(self.detail, 0.6))
                if self.fronted():
                    return p((f"in {self.room(e.room)}, {stop} {where} {thing}",
                              f"your {p(('goal', 'destination', 'stopping point'))} is {where} {thing}"))
                tail = p(("", "", f" in {self.room(e.room)}"))
                return f"{stop} {where} {thing}{tail}"
            where = p(("in", "inside", "once you are in", "in the middle of") + lx.AT_END)
            return f"{stop} {where} {self.room(e.room)}"
        raise ValueError(e.kind)

    def join(self, clauses: list[str]) -> str:
        """Group clauses into sentences of one to three, joined by varied connectives."""
        sentences: list[list[str]] = []
        current: list[str] = []
        for c in clauses:
            if current and (len(current) >= 3 or self.rng.random() < 0.4):
                sentences.append(current)
                current = []
            current.append(c)
        sentences.append(current)
        texts = []
        for s in sentences:
            t = s[0]
            for c in s[1:]:
                t += self.pick((" and ", ", ", ", then ", " and then ", ", and ")) + c
            texts.append(t[0].upper() + t[1:] + ".")
        return " ".join(texts)

    def clauses(self, events: list[Event]) -> list[str]:
        """One clause per event, except that a room entered and the turn right after it may share one."""
        out: list[str] = []
        i = 0
        while i < len(events):
            e = events[i]
            nxt = events[i + 1] if i + 1 < len(events) else None
            if e.kind == "enter" and nxt is not None and nxt.kind == "turn" and self.rng.random() < MERGED:
                lead = self.pick(("once you are in", "when you get into", "as soon as you enter", "after entering",
                                  "inside"))
                out.append(f"{lead} {self.room(e.room)}, {self.clause(nxt)}")
                i += 2
                continue
            out.append(self.clause(e))
            i += 1
        return out

    def write(self, events: list[Event]) -> str:
        if self.rng.random() < 0.3:
            events = [Event("opening", room=events[0].room, optional=True)] + events
        keep = [e for e in events if not e.optional or self.rng.random() < 0.6]
        text = self.join(self.clauses(keep))
        for _ in range(6):  # fit the R2R length range by re-drawing with more or less detail
            n = len(text.split())
            if n < MIN_WORDS:
                self.detail = min(1.0, self.detail + 0.3)
                keep = events
            elif n > MAX_WORDS:
                self.detail = max(0.0, self.detail - 0.4)
                keep = [e for e in keep if not e.optional]
            else:
                break
            self.names.clear()  # a fresh draw names the rooms afresh
            text = self.join(self.clauses(keep))
        return text


def write_instructions(house: House, path: list[int], heading: float, rng: np.random.Generator,
                       count: int = 3) -> list[str]:
    events = path_events(house, path, heading)
    out: list[str] = []
    for _ in range(count * 3):  # three different instructions per path, like R2R's three annotators
        text = Writer(house, rng).write(events)
        if text not in out:
            out.append(text)
        if len(out) == count:
            break
    while len(out) < count:
        out.append(out[-1])
    return out
