"""Two classes of an instruction's words: the names of rooms and objects (the world's lexicon, e.g.
"master bedroom", "bedside table") and the turn words. The language-use check swaps the names and
mirrors the turns to ask which class a navigator reads; the supervised stage's `turn_dropout` removes
the turns so that the names must carry those episodes.
"""

from __future__ import annotations

import re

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
