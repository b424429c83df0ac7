"""Two classes of an instruction's words: the names of rooms and objects (the world's lexicon, e.g.
"master bedroom", "bedside table") and the turn words. The language-use check swaps the names and
mirrors the turns to ask which class a navigator reads; the supervised stage's `turn_dropout` removes
the turns so that the names must carry those episodes.
"""

from __future__ import annotations

import functools
import itertools
import re

import numpy as np
from rcm_world.lexicon import name_kinds

NAME_KINDS = name_kinds()
# longest first, so that "master bedroom" is one name and not "master" + "bedroom"
NAME = re.compile(r"\b(" + "|".join(re.escape(n) for n in sorted(NAME_KINDS, key=len, reverse=True)) + r")\b",
                  re.IGNORECASE)
TURN_WORDS = ("left", "right", "straight", "around")
TURN = re.compile(r"\b(" + "|".join(TURN_WORDS) + r")\b", re.IGNORECASE)
LEFT_RIGHT = re.compile(r"\b(left|right)\b", re.IGNORECASE)
_SPACES = re.compile(r"\s+")


def without_turns(text: str) -> str:
    """`text` with every turn word removed ("turn left at the sofa" -> "turn at the sofa")."""
    return _SPACES.sub(" ", TURN.sub("", text)).strip()


@functools.cache
def _replacements(meant: frozenset[tuple[str, str]]) -> tuple[str, ...]:
    """Names of the kind `meant` names (a room where it names a room) that name none of `meant`."""
    kind = sorted(meant)[-1][0]  # "room" sorts after "object": a name that is both is swapped as a room
    return tuple(sorted(n for n, k in NAME_KINDS.items() if not k & meant and any(x[0] == kind for x in k)))


def swap_names(text: str, rng: np.random.Generator, count: int = 0) -> str:
    """`text` with each room or object name replaced by a random name of the same kind (room / object)
    that names none of the things the original names; with `count` > 0 only that many of its names,
    drawn at random, the others kept."""
    picked = None
    if count > 0:
        found = len(NAME.findall(text))
        picked = set(rng.choice(found, min(count, found), replace=False).tolist()) if found else set()
    order = itertools.count()  # the match's index in the text

    def other(m: re.Match) -> str:
        if picked is not None and next(order) not in picked:
            return m.group(0)
        pool = _replacements(NAME_KINDS[m.group(0).lower()])
        return pool[int(rng.integers(len(pool)))]
    return NAME.sub(other, text)
