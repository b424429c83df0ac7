"""The messages of the stack as plain Python types (no ROS), shared by the nodes and their tests.

Move actions use the environment's convention: 0 = STOP, k >= 1 = the k-th candidate; REFUSE (-1) and
REFUSE_UNKNOWN_WORDS (-2) are the navigator declining the episode (an instruction it cannot read),
which ends it as "refused".
Metric values that do not apply (free mode has no goal; a missing critic has no score) are NaN.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
from rcm_core.vocabulary import NO_READABLE_WORDS

MAX_CANDIDATES = 64
MAX_STEPS = 64  # bound on decisions in one trajectory message
MAX_ID_CHARS = 128
MAX_INSTRUCTION_CHARS = 4096
MAX_SCORE_BATCH = 64  # trajectories per scoring-service request
# move actions by which the navigator declines the episode (the simulator ends it as "refused"); the
# code carries the reason so that the result names it (the navigator's status line, with the word
# counts, comes on another topic, in no order with the result)
REFUSE = -1  # the instruction has no words the tokenizer reads
REFUSE_UNKNOWN_WORDS = -2  # too small a share of its words are in the navigator's vocabulary
REFUSALS = {REFUSE: NO_READABLE_WORDS,
            REFUSE_UNKNOWN_WORDS: "too few of its words are in the navigator's vocabulary"}
RESULT_METRICS = ("nav_error", "oracle_error", "success", "oracle_success", "path_length", "spl", "ndtw", "sdtw",
                  "cls", "steps", "critic_score")


class InstructionError(ValueError):
    pass


def normalize_instruction(text: str) -> str:
    """The one normal form every node uses: control characters become spaces, runs of white space
    collapse. Raises InstructionError for an empty or overlong instruction."""
    if len(text) > MAX_INSTRUCTION_CHARS * 4:
        raise InstructionError(f"instruction of {len(text)} characters exceeds {MAX_INSTRUCTION_CHARS}")
    clean = " ".join("".join(" " if (ord(c) < 32 or ord(c) == 127) else c for c in text).split())
    if not clean:
        raise InstructionError("instruction is empty or only white space / control characters")
    if len(clean) > MAX_INSTRUCTION_CHARS:
        raise InstructionError(f"instruction of {len(clean)} characters exceeds {MAX_INSTRUCTION_CHARS}")
    return clean


def instruction_key(text: str) -> str:
    """Short digest that ties an observation to the instruction its episode follows."""
    return hashlib.sha1(text.encode("utf-8", "replace")).hexdigest()[:16]


@dataclass
class EpisodeStart:
    """The simulator's announcement of the episode it serves (latched on `episode`): the one source of
    an episode's instruction for the navigator, so no other message can change what it follows."""

    episode: int  # the serial number its observations carry
    instr_id: str
    scan: str
    viewpoint: str  # start
    instruction: str
    max_steps: int
    free: bool  # a user's instruction (free mode), not a dataset episode

    @property
    def instruction_key(self) -> str:
        return instruction_key(self.instruction)


@dataclass
class Candidate:
    viewpoint: str
    heading: float  # absolute, radians
    elevation: float
    feature: np.ndarray  # [D + 128]: image feature of the closest view ; orientation relative to the agent


@dataclass
class Observation:
    episode: int  # serial number the simulator gives each episode
    step: int  # actions taken so far
    instr_id: str
    instruction_key: str
    scan: str
    viewpoint: str
    heading: float
    elevation: float
    panorama: np.ndarray  # [36, D] float32
    candidates: list[Candidate] = field(default_factory=list)  # navigable neighbours (STOP is implicit: 0)

    @property
    def feature_dim(self) -> int:
        return int(self.panorama.shape[1])


@dataclass
class MoveCommand:
    episode: int
    step: int  # the observation's step this answers
    action: int  # 0 = STOP, k = candidate k (1-based), REFUSALS = decline the episode


@dataclass
class EpisodeResult:
    episode: int
    instr_id: str
    status: str  # "stopped", "step_limit", "timeout", ...
    reason: str
    trajectory: list[str]  # viewpoint ids, start first
    metrics: dict[str, float]  # RESULT_METRICS; NaN where not applicable


@dataclass
class CompletedTrajectory:
    """What the matching critic needs: per decision the panorama with orientation and the action taken."""

    episode: int
    instr_id: str
    instruction: str
    viewpoints: list[str]
    panoramas: np.ndarray  # [T, 36, D + 128]
    actions: np.ndarray  # [T, D + 128] feature of the action taken (zeros for STOP)


@dataclass
class CriticScore:
    episode: int
    instr_id: str
    score: float  # R_intr in [0, 1]; NaN when the critic declines to score


@dataclass
class ObserverReport:
    observer: str  # who reports (node name @ pid: a restarted recorder is a new observer)
    matched: dict[str, int]  # topic -> publishers its subscription has matched


def unmatched(report: ObserverReport, publishers: dict[str, int]) -> list[str]:
    """The topics on which the observer has matched fewer publishers than `publishers` (topic -> the
    count the caller sees in the graph), as "topic (k of n)"; topics it does not record are skipped."""
    return [f"{t} ({report.matched[t]} of {n})" for t, n in publishers.items()
            if t in report.matched and report.matched[t] < n]
